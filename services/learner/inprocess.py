"""``dextairity train --in-process``: an actor and the learner in one process, with the same
boundary the distributed run has (samples go in, versioned weight bytes come out).

Usage::

    summary = train_in_process(TrainConfig(method="dextairity", stage="blow",
                                           task="normal-rect", episodes=64, run="runs/blow"))

The run folder holds ``checkpoint/`` (see learner), ``metrics.jsonl`` (one line per episode:
coverage, eps, updates, losses, CPU time), ``curves.png`` and ``episodes/inprocess/N.mcap``
(every episode: its step views, transitions and end, as the distributed learner writes them;
``dextairity view`` shows them). Running again with the same
folder resumes where the last checkpoint stopped (episodes after it are collected again, from
the same seeds, so the result equals an uninterrupted run). Training seeds are
``seed, seed + 1, ...``, below the held-out test range.
"""

from __future__ import annotations

import json
import re
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from shared.envs.episode import MAX_STEPS, TEST_SEED0, run_episode
from shared.learning.learner import Learner, LearnerConfig, init_nets, load_weights
from shared.learning.schedule import BLOW_HORIZON, GRASP_HORIZON, epsilon
from shared.policies.learned import LearnedPolicy, make_nets
from shared.recording.episodes import EpisodeWriter
from shared.schema.messages import (
    Headers,
    decode_episode_end,
    encode_episode_end,
    encode_transition,
)
from shared.sim.catalog import ASSET_KINDS, CONTACT_AUTO, task_contact
from shared.validation import check_range


@dataclass(frozen=True)
class TrainConfig:
    method: str = "dextairity"
    stage: str = "both"
    task: str = "normal-rect"
    episodes: int = 64
    """Train until this many episodes have been collected (counting resumed ones)."""
    run: str = "runs/dextairity"
    seed: int = 0
    resolution: int = 40
    max_steps: int = MAX_STEPS
    checkpoint_every: int = 8
    """Episodes between checkpoints (and at the end)."""
    init: str | None = None
    """A checkpoint to take the networks' weights from (the paper's stage 3 starts from the
    grasp of stage 1 and the blow of stage 2): ``init`` for all, see ``init_blow``."""
    init_blow: str | None = None
    """A checkpoint to take the blow network from (overrides ``init`` for it)."""
    learner: LearnerConfig | None = None
    contact: str = CONTACT_AUTO
    """The simulator's self-collision model (SimConfig.contact); ``"auto"``: the task's
    (``task_contact``), stored resolved."""

    def __post_init__(self) -> None:
        if self.task not in ASSET_KINDS:
            raise ValueError(f"task = {self.task!r}: expected one of {list(ASSET_KINDS)}")
        check_range("episodes", self.episodes, lo=1, hi=10_000_000)
        check_range("seed", self.seed, lo=0)
        if self.seed + self.episodes > TEST_SEED0:
            raise ValueError(
                f"seed = {self.seed}: training seeds seed .. seed + episodes must stay below "
                f"the held-out test seeds ({TEST_SEED0})"
            )
        check_range("resolution", self.resolution, lo=16, hi=200)
        object.__setattr__(self, "contact", task_contact(self.task, self.contact))
        check_range("max_steps", self.max_steps, lo=1, hi=MAX_STEPS)
        check_range("checkpoint_every", self.checkpoint_every, lo=1)

    def learner_config(self) -> LearnerConfig:
        base = self.learner or LearnerConfig()
        return LearnerConfig(
            **{**base.__dict__, "method": self.method, "stage": self.stage, "seed": self.seed}
        )


def exploration(episodes: int) -> dict[str, float]:
    """eps per network after ``episodes`` collected episodes (the paper's schedules)."""
    g = epsilon(episodes, GRASP_HORIZON)
    return {"grasp": g, "fling": g, "pick": g, "blow": epsilon(episodes, BLOW_HORIZON)}


class InProcessActor:
    """The actor role: its own copy of the networks, refreshed from versioned weight bytes."""

    def __init__(self, cfg: TrainConfig) -> None:
        self.cfg = cfg
        lc = cfg.learner_config()
        self.nets = make_nets(cfg.method, lc.width, lc.blocks)
        self.version = -1

    def sync(self, version: int, blobs: dict[str, bytes]) -> None:
        if version != self.version:
            load_weights(self.nets, blobs)
            self.version = version

    def episode(self, index: int):
        cfg = self.cfg
        eps = exploration(index)
        policy = LearnedPolicy(cfg.method, self.nets, cfg.stage, eps)
        samples, steps = [], []
        res = run_episode(
            cfg.method,
            cfg.task,
            cfg.seed + index,
            cfg.resolution,
            cfg.max_steps,
            policy=policy,
            on_transition=lambda *t: samples.extend(policy.samples(*t)),
            on_step=steps.append,
            contact=cfg.contact,
        )
        return res, samples, {n: eps[n] for n in policy.active}, steps


SOURCE = "inprocess"


def record_episode(run: Path, cfg: TrainConfig, index: int, res, samples, steps, version: int):
    """The episode's MCAP file, as the distributed learner would write it."""
    from shared.viewing.views import encode_step

    hdr = Headers(re.sub(r"[^A-Za-z0-9_.\-]", "_", run.resolve().name)[:64] or "run", SOURCE)
    w = EpisodeWriter(run / "episodes", SOURCE, index, run_config=asdict(cfg.learner_config()))
    for i, s in enumerate(samples):
        w.transition(encode_transition(hdr.next(), s, index, i, max(version, 0)))
    for i, st in enumerate(steps):
        w.view(encode_step(hdr.next(), st, index, i, max(version, 0)))
    end = encode_episode_end(
        hdr.next(),
        episode=index,
        transitions=len(samples),
        views=len(steps),
        complete=True,
        **res.end_fields(),
    )
    w.finish(decode_episode_end(end), stored=index)


def _start(cfg: TrainConfig, run: Path) -> Learner:
    try:
        ck = Learner.find(run)
    except ValueError:
        learner = Learner(cfg.learner_config())
        if cfg.init:
            init_nets(learner.nets, cfg.learner_config().method, cfg.init)
        if cfg.init_blow:
            Learner.load_nets(learner.nets, cfg.init_blow, only=("blow",))
        return learner
    return Learner.load(ck, expect=cfg.learner_config())


def _trim_metrics(path: Path, episodes: int) -> None:
    """Drop metric lines of episodes the checkpoint does not hold (collected again)."""
    if not path.exists():
        return
    keep = [
        ln for ln in path.read_text().splitlines() if ln and json.loads(ln)["episode"] < episodes
    ]
    path.write_text("".join(ln + "\n" for ln in keep))


def train_in_process(cfg: TrainConfig, progress: bool = True) -> dict[str, object]:
    """Collect and train until ``cfg.episodes`` (one core: the simulator and torch each run
    one thread, so several runs or actors share a machine without oversubscribing it)."""
    import numba

    numba.set_num_threads(1)
    torch.set_num_threads(1)
    run = Path(cfg.run)
    run.mkdir(parents=True, exist_ok=True)
    learner = _start(cfg, run)
    actor = InProcessActor(cfg)
    metrics = run / "metrics.jsonl"
    _trim_metrics(metrics, learner.episodes)
    bar = tqdm(
        total=cfg.episodes, initial=learner.episodes, desc="train", unit="ep", disable=not progress
    )
    recent: list[float] = []
    t0 = time.time()
    with metrics.open("a") as log:
        while learner.episodes < cfg.episodes:
            if actor.version != learner.version:
                actor.sync(*learner.weights())
            index = learner.episodes
            res, samples, eps, steps = actor.episode(index)
            record_episode(run, cfg, index, res, samples, steps, actor.version)
            for s in samples:
                learner.insert(s)
            learner.end_episode()
            c0 = time.process_time()
            losses = learner.train_due()
            line = {
                "episode": index,
                "seed": res.seed,
                "coverage": res.coverage,
                "final": res.final,
                "delta": res.delta,
                "ended": res.ended,
                "eps": eps,
                "samples": len(samples),
                "updates": dict(learner.updates),
                "loss": {n: float(np.mean(v)) for n, v in losses.items() if v},
                "version": learner.version,
                "actor_cpu_s": res.cpu_s,
                "learner_cpu_s": time.process_time() - c0,
                "replay_sizes": {n: len(r) for n, r in learner.replays.items()},
                "time_ns": time.time_ns(),
            }
            log.write(json.dumps(line) + "\n")
            log.flush()
            recent = (recent + [res.final])[-32:]
            bar.set_postfix_str(
                " ".join(
                    [f"steps={sum(learner.updates.values())}"]
                    + [f"loss_{n}={v:.4f}" for n, v in learner.last_loss.items()]
                    + [f"eps_{n}={v:.2f}" for n, v in eps.items()]
                    + [f"cov={np.mean(recent):.2f}"]
                )
            )
            bar.update(1)
            if learner.episodes % cfg.checkpoint_every == 0 or learner.episodes >= cfg.episodes:
                learner.save(run / "checkpoint")
    bar.close()
    lines = [json.loads(ln) for ln in metrics.read_text().splitlines() if ln]
    from shared.viewing.curves import plot_curves

    plot_curves(lines, run / "curves.png", f"{cfg.method} ({cfg.stage}) on {cfg.task}")
    return {
        "run": str(run),
        "episodes": learner.episodes,
        "updates": dict(learner.updates),
        "version": learner.version,
        "last_loss": dict(learner.last_loss),
        "recent_final_coverage": float(np.mean(recent)) if recent else None,
        "wall_s": time.time() - t0,
    }

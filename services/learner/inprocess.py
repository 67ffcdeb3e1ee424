"""``dextairity train``: an actor and the learner in one process, with the same boundary the
distributed run has (samples go in, versioned weight bytes come out).

Usage::

    summary = train_in_process(TrainConfig(learner=LearnerConfig(stage="blow"),
                                           env=EnvConfig(task="normal-rect"), episodes=64,
                                           run="blow"))

The run folder (``RUNS_ROOT/RUN``, or the path given) holds ``checkpoint/`` (see the learner),
``metrics.jsonl`` (one line per episode: coverage, eps, updates, losses, CPU time),
``curves.png`` and ``episodes/inprocess/N.mcap`` (every episode: its step views, transitions
and end, as the distributed learner writes them; ``dextairity view`` shows them). Running
again with the same run resumes where the last checkpoint stopped (episodes after it are
collected again, from the same seeds, so the result equals an uninterrupted run). Episode i
uses cloth seed ``training_seed(slot, i)`` (shared.seeds).
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from shared.envs.config import MAX_STEPS, EnvConfig
from shared.envs.episode import run_episode
from shared.learning.learner import Learner, LearnerConfig, init_nets, load_weights
from shared.options import Command, nested, opt, quiet_flag
from shared.policies.learned import LearnedPolicy, make_nets
from shared.recording.episodes import EpisodeWriter
from shared.runs import DEFAULT_ROOT, resolve_run
from shared.schema.messages import (
    Headers,
    decode_episode_end,
    encode_episode_end,
    encode_transition,
)
from shared.seeds import MAX_SLOTS, SLOT_SEEDS, training_seed
from shared.validation import check_range


@dataclass(frozen=True)
class TrainConfig:
    learner: LearnerConfig = nested(LearnerConfig)
    env: EnvConfig = nested(EnvConfig)
    episodes: int = opt(64)
    """Train until this many episodes have been collected (counting resumed ones)."""
    run: str = opt("dextairity")
    """The run: an id (its folder is RUNS_ROOT/RUN) or a path to its folder; the same run
    again resumes."""
    runs_root: str = opt(DEFAULT_ROOT)
    """Where run ids live."""
    slot: int = opt(0)
    """The training seed range (shared.seeds): episode i uses training_seed(slot, i)."""
    max_steps: int = opt(MAX_STEPS)
    """Interaction steps per episode."""
    checkpoint_every: int = opt(8)
    """Episodes between checkpoints (and at the end)."""
    init: str | None = opt(None, metavar="CKPT")
    """A checkpoint (run, export) to take the networks' weights from (the paper's stage 3
    starts from the grasp of stage 1 and the blow of stage 2): ``init`` for all, see
    ``init_blow``."""
    init_blow: str | None = opt(None, metavar="CKPT")
    """A checkpoint to take the blow network from (overrides ``init`` for it)."""

    def __post_init__(self) -> None:
        resolve_run(self.run, self.runs_root)
        check_range("episodes", self.episodes, lo=1, hi=SLOT_SEEDS)
        check_range("slot", self.slot, lo=0, hi=MAX_SLOTS - 1)
        check_range("max_steps", self.max_steps, lo=1, hi=MAX_STEPS)
        check_range("checkpoint_every", self.checkpoint_every, lo=1)
        for name in ("init", "init_blow"):  # stored as the checkpoint folders they name
            if getattr(self, name) is not None:
                found = Learner.find(getattr(self, name), self.runs_root)
                object.__setattr__(self, name, str(found))

    @property
    def method(self) -> str:
        return self.learner.method

    @property
    def stage(self) -> str:
        return self.learner.stage

    def learner_config(self) -> LearnerConfig:
        return self.learner


class InProcessActor:
    """The actor role: its own copy of the networks, refreshed from versioned weight bytes."""

    def __init__(self, cfg: TrainConfig) -> None:
        from shared.envs.unfold import UnfoldEnv

        self.cfg = cfg
        lc = cfg.learner_config()
        self.nets = make_nets(cfg.method, lc.width, lc.blocks)
        self.version = -1
        self.env = UnfoldEnv(cfg.env)

    def sync(self, version: int, blobs: dict[str, bytes]) -> None:
        if version != self.version:
            load_weights(self.nets, blobs)
            self.version = version

    def episode(self, index: int, eps: dict[str, float]):
        cfg = self.cfg
        policy = LearnedPolicy(cfg.method, self.nets, cfg.stage, eps)
        samples, steps = [], []
        res = run_episode(
            self.env,
            cfg.method,
            policy,
            training_seed(cfg.slot, index),
            cfg.max_steps,
            on_transition=lambda *t: samples.extend(policy.samples(*t)),
            on_step=steps.append,
        )
        return res, samples, {n: eps[n] for n in policy.active}, steps

    def close(self) -> None:
        self.env.close()


SOURCE = "inprocess"


def record_episode(run: Path, cfg: TrainConfig, index: int, res, samples, steps, version: int):
    """The episode's MCAP file, as the distributed learner would write it."""
    from shared.viewing.views import encode_step

    hdr = Headers(resolve_run(cfg.run, cfg.runs_root).id, SOURCE)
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
        ck = Learner.find(run / "checkpoint")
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
    run = resolve_run(cfg.run, cfg.runs_root).dir
    run.mkdir(parents=True, exist_ok=True)
    from shared.options import config_dict
    from shared.provenance import provenance

    (run / "train.json").write_text(
        json.dumps({"config": config_dict(cfg), **provenance()}, indent=2)
    )
    learner = _start(cfg, run)
    actor = InProcessActor(cfg)
    try:
        return _train(cfg, run, learner, actor, progress)
    finally:
        actor.close()


def _train(cfg: TrainConfig, run: Path, learner: Learner, actor: InProcessActor, progress: bool):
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
            res, samples, eps, steps = actor.episode(index, learner.eps())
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
                "gains": res.blow_gains(),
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

    plot_curves(lines, run / "curves.png", f"{cfg.method} ({cfg.stage}) on {cfg.env.task}")
    return {
        "run": str(run),
        "episodes": learner.episodes,
        "updates": dict(learner.updates),
        "version": learner.version,
        "last_loss": dict(learner.last_loss),
        "recent_final_coverage": float(np.mean(recent)) if recent else None,
        "wall_s": time.time() - t0,
    }


def main(cfg: TrainConfig, args) -> int:
    summary = train_in_process(cfg, progress=not args.quiet)
    print(json.dumps(summary, indent=2))
    run = summary["run"]
    print(f"wrote {run}/checkpoint, {run}/metrics.jsonl, {run}/curves.png")
    return 0


def _train_flags(p) -> None:
    quiet_flag(p)
    p.add_argument(
        "--in-process",
        action="store_true",
        help="actor and learner in one process: what train always does (the flag is "
        "accepted for older command lines; the distributed run is `dextairity launch`)",
    )


COMMAND = Command(
    "train",
    "train a method's networks in one process (self-supervised, coverage as the label)",
    TrainConfig,
    main,
    description="Train the grasp and blow networks (or a baseline's) from episodes on a task, "
    "actor and learner in one process; checkpoints, metrics.jsonl and curves.png go in the run "
    "folder, and running again with the same run resumes.",
    extra=_train_flags,
)

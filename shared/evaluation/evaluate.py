"""``dextairity eval``: episodes of one or more methods in parallel worker processes, summarised
as the paper's Table I (final and delta coverage) and Fig. 7 (coverage vs steps).

Usage::

    report = run_eval(EvalConfig(methods=("dextairity-fixed", "flingbot-plus"),
                                 env=EnvConfig(task="xlarge-rect"), episodes=50, out="eval_out"))

Writes ``out/results.json`` (the config, and one entry per method: ``method``, ``task``,
``final_coverage`` and ``delta_coverage`` each with ``mean`` and the 95% interval ``ci95``
(mean +- 1.96 standard errors), the mean coverage after every interaction step and every blow
step, and every episode), ``out/coverage.png`` (coverage vs steps per method) and prints a
table. Episodes use the validation seeds ``seed, seed + 1, ...`` (default: the first, 1,000,000;
``shared.seeds``: training seeds are refused, the test seeds are the tables' command's); every
method sees the same cloths. Each row names its ``policy``: ``heuristic``, ``learned``
(``checkpoint``: the method it trained acts with its networks) or ``learned grasp``
(``grasp_checkpoint``: dextairity-fixed and flingbot-plus grasp with a trained grasp network,
as in the paper's Table I, and keep their fixed blow or fling).
"""

from __future__ import annotations

import json
import math
import multiprocessing as mp
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from shared.envs.config import MAX_STEPS, EnvConfig
from shared.envs.episode import METHODS, check_method
from shared.options import config_dict, nested, opt
from shared.provenance import provenance
from shared.seeds import VALIDATION, check_eval_seeds
from shared.validation import check_range
from shared.viewing.target import RerunTarget, parse_target


@dataclass(frozen=True)
class EvalConfig:
    methods: tuple[str, ...] = opt(("dextairity-fixed",), flag="--method", choices=METHODS)
    """The methods to run, each on the same cloths."""
    env: EnvConfig = nested(EnvConfig, task="xlarge-rect")
    episodes: int = opt(50)
    """Episodes per method."""
    seed: int = opt(VALIDATION.start)
    """The first cloth seed (validation seeds: shared.seeds)."""
    workers: int = opt(2)
    """Worker processes."""
    out: str = opt("eval_out")
    """Output folder."""
    checkpoint: str | None = opt(None, metavar="RUN")
    """A training run (or its checkpoint, or an export): the method it trained acts with its
    networks, greedily; the other methods keep their heuristic policies."""
    grasp_checkpoint: str | None = opt(None, metavar="RUN")
    """A run with a learned edge-coincident grasp network (dextairity at stage grasp or both,
    or flingbot-plus): dextairity-fixed and flingbot-plus grasp with it, greedily, instead of
    the heuristic grasp, and keep their own blow or fling (the paper's Table I rows)."""
    max_steps: int = opt(MAX_STEPS)
    """Interaction steps per episode."""
    stop: bool = opt(False)
    """Learned policies may end an episode when their network predicts the coverage after the
    next step below the current one (the paper's policy stops by choosing a pivot off the
    cloth); heuristic ones never stop."""
    rerun: RerunTarget | None = opt(None, nargs="+", parse=parse_target, metavar="MODE")
    """Stream every episode's views to Rerun (one tab per method): spawn (a native viewer),
    connect [ADDR] (default rerun+http://127.0.0.1:9876/proxy) or save FILE.rrd."""
    runs_root: str = opt("runs")
    """Where run ids (--checkpoint RUN) are looked up."""
    allow_test: bool = opt(False, cli=False)
    """Seeds from the test split (only the tables' command evaluates there)."""

    def learned_method(self) -> str | None:
        """The method the checkpoint trained (None without one)."""
        if self.checkpoint is None:
            return None
        from shared.learning.learner import Learner

        return Learner.read_state(self.checkpoint)[1]["config"]["method"]

    def __post_init__(self) -> None:
        for name in ("checkpoint", "grasp_checkpoint"):  # stored as the folders they name
            if getattr(self, name) is not None:
                from shared.learning.learner import Learner

                found = Learner.find(getattr(self, name), self.runs_root)
                object.__setattr__(self, name, str(found))
        if not self.methods:
            raise ValueError("methods is empty: expected at least one method")
        learned = self.learned_method()
        for m in self.methods:
            check_method(m, learned=m == learned)
        if learned is not None and learned not in self.methods:
            raise ValueError(
                f"checkpoint {self.checkpoint!r} trained {learned!r}, which is not among the "
                f"methods {list(self.methods)}"
            )
        check_range("workers", self.workers, lo=1, hi=256)
        check_range("max_steps", self.max_steps, lo=1, hi=MAX_STEPS)
        check_eval_seeds(self.seed, self.episodes, self.allow_test)
        if self.grasp_checkpoint is not None:
            from shared.learning.learner import GRASP_METHODS, grasp_source

            grasp_source(self.grasp_checkpoint)  # it holds a learned grasp
            takers = [m for m in self.methods if m in GRASP_METHODS and m != learned]
            if not takers:
                raise ValueError(
                    f"grasp_checkpoint is set but none of the methods {list(self.methods)} "
                    f"takes a learned grasp: expected one of {list(GRASP_METHODS)} (not the "
                    "checkpoint's own method)"
                )

    @property
    def task(self) -> str:
        return self.env.task

    def policy_of(self, method: str) -> str:
        """Who decides for ``method``: 'heuristic', 'learned' (the checkpoint's networks) or
        'learned grasp' (grasp_checkpoint's grasp network, the method's own follow-up)."""
        from shared.learning.learner import GRASP_METHODS

        if method == self.learned_method():
            return "learned"
        if self.grasp_checkpoint is not None and method in GRASP_METHODS:
            return "learned grasp"
        return "heuristic"


def _init_worker() -> None:
    import numba
    import torch

    numba.set_num_threads(1)
    torch.set_num_threads(1)


_WORKER: dict[object, object] = {}
"""Per worker process: its environment (one per EnvConfig) and policies, built once."""


def _policy(method: str, checkpoint: str | None, grasp_checkpoint: str | None, stop: bool):
    from shared.policies.heuristic import HeuristicPolicy

    if checkpoint is None and grasp_checkpoint is None:
        return HeuristicPolicy(method)
    from shared.learning.learner import load_grasp_policy, load_policy

    key = ("policy", checkpoint, grasp_checkpoint, method, stop)
    if key not in _WORKER:
        _WORKER[key] = (
            load_policy(checkpoint, method, stop)
            if checkpoint is not None
            else load_grasp_policy(grasp_checkpoint, method, stop)
        )
    return _WORKER[key]


def _env(cfg: EnvConfig):
    from shared.envs.unfold import UnfoldEnv

    key = ("env", cfg)
    if key not in _WORKER:
        _WORKER[key] = UnfoldEnv(cfg)
    return _WORKER[key]


def _job(
    method: str,
    env_cfg: EnvConfig,
    seed: int,
    max_steps: int,
    checkpoint: str | None = None,
    grasp_checkpoint: str | None = None,
    stop: bool = False,
    episode: int | None = None,
) -> dict[str, object]:
    """One episode; with ``episode`` (its number in the run), also its step views and end as
    message payloads (keys ``_views``, ``_end``) for a viewer. ``checkpoint``: the method acts
    with its networks; ``grasp_checkpoint``: it grasps with that run's grasp network."""
    from shared.envs.episode import run_episode

    policy = _policy(method, checkpoint, grasp_checkpoint, stop)
    steps: list = []
    res = run_episode(
        _env(env_cfg),
        method,
        policy,
        seed,
        max_steps,
        on_step=steps.append if episode is not None else None,
    )
    out = res.to_dict()
    if episode is not None:
        from shared.schema.messages import Headers, encode_episode_end
        from shared.viewing.views import encode_step

        hdr = Headers("eval", method)
        out["_views"] = [encode_step(hdr.next(), st, episode, i) for i, st in enumerate(steps)]
        out["_end"] = encode_episode_end(
            hdr.next(),
            episode=episode,
            views=len(steps),
            complete=True,
            **res.end_fields(),
        )
    return out


def mean_ci95(values: list[float]) -> dict[str, float]:
    """Mean, its 95% interval (mean +- 1.96 standard errors) and n."""
    a = np.asarray(values, np.float64)
    half = 1.96 * float(a.std(ddof=1)) / math.sqrt(len(a)) if len(a) > 1 else float("nan")
    m = float(a.mean())
    return {"mean": m, "ci95": [m - half, m + half], "n": len(a)}


def _padded(cov: list[float], n: int) -> list[float]:
    """Coverage after each of n steps; an episode that ended early keeps its last value."""
    return (cov + [cov[-1]] * n)[: n + 1]


def summarise(
    method: str, task: str, episodes: list[dict[str, object]], policy: str = "heuristic"
) -> dict[str, object]:
    eps = sorted(episodes, key=lambda e: e["seed"])
    steps = np.array([_padded(e["coverage"], MAX_STEPS) for e in eps])
    blows = [b for e in eps for b in e["blows"]]
    gains = [
        [b - a for a, b in zip([h, *bs[:-1]], bs, strict=True)]
        for e in eps
        for h, bs in zip(e.get("held", []), e["blows"], strict=False)
        if len(bs) == len(blows[0])
    ]
    return {
        "method": method,
        "task": task,
        "policy": policy,
        "episodes": len(eps),
        "final_coverage": mean_ci95([e["final"] for e in eps]),
        "delta_coverage": mean_ci95([e["delta"] for e in eps]),
        "coverage_per_step": steps.mean(axis=0).tolist(),
        "coverage_per_blow_step": np.mean(blows, axis=0).tolist() if blows else [],
        "gain_per_blow_step": _gain_stats(gains),
        "cpu_s_per_episode": float(np.mean([e["cpu_s"] for e in eps])),
        "robot_s_per_episode": float(np.mean([e["robot_s"] for e in eps])),
        "ended_early": sum(1 for e in eps if e["ended"] and not e.get("stopped")),
        "stopped": sum(1 for e in eps if e.get("stopped")),
        "per_episode": eps,
    }


def _gain_stats(gains: list[list[float]]) -> list[dict[str, float]]:
    """Mean coverage gain of each blow step (after it minus before it; before the first: the
    held cloth after its grasp) with its 95% interval, over every grasp of every episode."""
    if not gains:
        return []
    a = np.asarray(gains, np.float64)
    return [mean_ci95(a[:, k].tolist()) for k in range(a.shape[1])]


def format_gains(rows: list[dict[str, object]]) -> str:
    """The per-blow-step gain table (the paper's section V: +23.0, +13.3, +1.6, +0.3)."""
    rows = [r for r in rows if r.get("gain_per_blow_step")]
    if not rows:
        return ""
    k = len(rows[0]["gain_per_blow_step"])
    lines = [
        f"{'method':<18} {'policy':<14} "
        + " ".join(f"{'blow ' + str(i + 1):>20}" for i in range(k))
    ]
    for r in rows:
        cells = [
            f"{100 * g['mean']:+6.1f} [{100 * g['ci95'][0]:+5.1f}, {100 * g['ci95'][1]:+5.1f}]"
            for g in r["gain_per_blow_step"]
        ]
        lines.append(f"{r['method']:<18} {r.get('policy', 'heuristic'):<14} " + " ".join(cells))
    lines.append("(coverage gain of each blow step in points, mean [95% interval], every grasp)")
    return "\n".join(lines)


def format_table(rows: list[dict[str, object]]) -> str:
    lines = [
        f"{'method':<18} {'policy':<14} {'task':<12} {'n':>4} {'final coverage':>22} "
        f"{'delta coverage':>22}",
    ]
    for r in rows:
        f, d = r["final_coverage"], r["delta_coverage"]
        lines.append(
            f"{r['method']:<18} {r.get('policy', 'heuristic'):<14} {r['task']:<12} "
            f"{r['episodes']:>4} "
            f"{100 * f['mean']:>7.1f} [{100 * f['ci95'][0]:5.1f}, {100 * f['ci95'][1]:5.1f}] "
            f"{100 * d['mean']:>7.1f} [{100 * d['ci95'][0]:5.1f}, {100 * d['ci95'][1]:5.1f}]"
        )
    lines.append("(coverage in %, mean [95% interval: mean +- 1.96 standard errors])")
    return "\n".join(lines)


def plot(
    rows: list[dict[str, object]],
    path: Path,
    contact: str = "particle",
    grip: str = "patch",
    stop: bool = False,
) -> None:
    """The paper's Fig. 7: mean coverage after each interaction step, a line per row; the
    title names the simulator settings (and --stop) where they are not the defaults'."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4), dpi=120)
    for r in rows:
        y = 100 * np.asarray(r["coverage_per_step"])
        policy = r.get("policy", "heuristic")
        label = r["method"] if policy == "heuristic" else f"{r['method']} ({policy})"
        ax.plot(range(len(y)), y, marker="o", label=label)
    ax.set_xlabel("interaction step")
    ax.set_ylabel("coverage (%)")
    ax.set_ylim(0, 105)
    setting = [f"{rows[0]['episodes']} episodes", f"{contact} contact"]
    setting += [f"{grip} grip"] if grip != "patch" else []
    setting += ["policies may stop"] if stop else []
    ax.set_title(f"{rows[0]['task']}: coverage vs steps\n({', '.join(setting)})", fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def run_eval(
    cfg: EvalConfig, progress: bool = True, keep: list[dict[str, object]] | None = None
) -> list[dict[str, object]]:
    """Every method's episodes, each logged to OUT/episodes.jsonl as it ends; ``keep``:
    episodes already run with this config (an interrupted run's log), not run again (those of
    its methods and seeds; any other is ignored)."""
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    learned = cfg.learned_method()
    runs = {(m, cfg.seed + k) for m in cfg.methods for k in range(cfg.episodes)}
    kept = {(e["method"], e["seed"]): e for e in keep or [] if (e["method"], e["seed"]) in runs}
    jobs = [
        (
            m,
            cfg.env,
            cfg.seed + k,
            cfg.max_steps,
            cfg.checkpoint if m == learned else None,
            cfg.grasp_checkpoint if cfg.policy_of(m) == "learned grasp" else None,
            cfg.stop,
            k if cfg.rerun else None,
        )
        for m in cfg.methods
        for k in range(cfg.episodes)
        if (m, cfg.seed + k) not in kept
    ]
    live = None
    if cfg.rerun:
        from shared.viewing.live import LiveRerun

        run_id = f"eval-{out.resolve().name}"
        live = LiveRerun(cfg.rerun, run_id, list(cfg.methods), 4096, 0, training=False)
    done: dict[str, list[dict[str, object]]] = {m: [] for m in cfg.methods}
    bar = tqdm(total=len(jobs) + len(kept), initial=len(kept), desc="eval", unit="episode",
               disable=not progress)  # fmt: skip
    partial = out / "episodes.jsonl"
    with (
        partial.open("w") as log,
        ProcessPoolExecutor(
            cfg.workers, mp_context=mp.get_context("spawn"), initializer=_init_worker
        ) as pool,
    ):
        for (m, _seed), ep in kept.items():
            done[m].append(ep)
            log.write(json.dumps(ep) + "\n")
        log.flush()
        futures = {pool.submit(_job, *j): j for j in jobs}
        for fut in as_completed(futures):
            ep = fut.result()
            if live:
                for payload in ep.pop("_views"):
                    live.view(ep["method"], payload)
                live.episode(ep["method"], ep.pop("_end"))
            done[ep["method"]].append(ep)
            log.write(json.dumps(ep) + "\n")  # nothing lost if the run is cut short
            log.flush()
            bar.set_postfix_str(f"{ep['method']} {ep['final']:.2f}")
            bar.update(1)
    bar.close()
    if live:
        live.close(30.0)
    rows = [summarise(m, cfg.task, done[m], cfg.policy_of(m)) for m in cfg.methods]
    (out / "results.json").write_text(
        json.dumps({"config": config_dict(cfg), "results": rows, **provenance()}, indent=2)
    )
    plot(rows, out / "coverage.png", cfg.env.contact, cfg.env.grip, cfg.stop)
    return rows

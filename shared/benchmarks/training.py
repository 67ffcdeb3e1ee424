"""``dextairity bench training``: what a real training run makes per wall minute and per
CPU-hour, measured on the real path (``dextairity launch``: a learner and actors over Zenoh).

Usage::

    report = run_training_bench(TrainingBenchConfig(episodes=8, actors=2))
    report["ours"]["episodes_per_wall_min"], report["ours"]["episodes_per_cpu_h"]
    # side by side with another checkout of the code (e.g. `git worktree add ../old <commit>`):
    report = run_training_bench(TrainingBenchConfig(baseline="../old"))

Each run starts ``launch`` as a process in a fresh temporary run folder and waits for it.
Reported per run: wall seconds from start to exit, CPU seconds of the whole process tree
(``RUSAGE_CHILDREN``: launch, its learner and its actors), episodes per wall minute and per
CPU-hour over the whole run; and, over the steady stretch (from the first stored episode to
the last, by the episodes' end times), episodes per wall minute; the mean actor CPU seconds
per episode and the blow and grasp samples (transitions) per CPU-hour. With ``baseline``, the
same launch runs first from that code tree (``PYTHONPATH``), and ``ratio_vs_baseline`` is ours
over its rate, for each rate.
"""

from __future__ import annotations

import os
import resource
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

from shared.options import opt
from shared.sim.catalog import ASSET_KINDS
from shared.validation import check_range

GOAL_RATIO = 2.0
"""The simulator-speed issue's goal: twice today's episodes per minute."""


@dataclass(frozen=True)
class TrainingBenchConfig:
    episodes: int = opt(8)
    """Episodes each run stores before it stops."""
    actors: int = opt(2)
    """Actor processes of each run."""
    task: str = opt("normal-rect", choices=ASSET_KINDS)
    """The cloths."""
    stage: str = opt("both", choices=("grasp", "blow", "both"))
    """DextAIRity's stage (which networks act and learn)."""
    baseline: str | None = opt(None, metavar="DIR")
    """Another checkout of the code (a folder holding shared/ and services/) to run the same
    launch with first, side by side."""

    def __post_init__(self) -> None:
        check_range("episodes", self.episodes, lo=2, hi=10_000)
        check_range("actors", self.actors, lo=1, hi=64)
        if self.baseline is not None and not (Path(self.baseline) / "services").is_dir():
            raise ValueError(
                f"baseline = {self.baseline!r}: expected a checkout of the code (a folder with "
                "shared/ and services/ in it)"
            )


def _launch(cfg: TrainingBenchConfig, tree: str | None, root: Path) -> dict[str, float]:
    env = dict(os.environ)
    if tree is not None:
        env["PYTHONPATH"] = str(Path(tree).resolve())
    cmd = [
        sys.executable, "-m", "services.cli", "launch", "--actors", str(cfg.actors),
        "--task", cfg.task, "--method", "dextairity", "--stage", cfg.stage,
        "--episodes", str(cfg.episodes), "--run", "bench", "--runs-root", str(root), "--quiet",
    ]  # fmt: skip
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    res = subprocess.run(cmd, env=env, cwd=tree or None, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if res.returncode != 0:
        raise RuntimeError(f"launch failed (exit {res.returncode}): {res.stderr[-2000:]}")
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return {"wall_s": wall, "cpu_s": cpu, **_episodes(root / "bench")}


def _episodes(run: Path) -> dict[str, float]:
    """Counts and times from the run's stored episode files."""
    from shared.recording.episodes import read_episode_end

    ends = []
    for p in sorted(run.glob("episodes/*/*.mcap")):
        _meta, end = read_episode_end(p)
        if end is not None and end.complete:
            ends.append(end)
    ends.sort(key=lambda e: e.header.time_ns)
    span = (ends[-1].header.time_ns - ends[0].header.time_ns) / 1e9 if len(ends) > 1 else 0.0
    return {
        "episodes": len(ends),
        "steady_episodes_per_wall_min": 60.0 * (len(ends) - 1) / span if span > 0 else 0.0,
        "actor_cpu_s_per_episode": sum(e.cpu_s for e in ends) / max(1, len(ends)),
        "transitions": sum(e.transitions for e in ends),
        "blow_steps": sum(len(e.blow_coverage) for e in ends),
    }


def _rates(r: dict[str, float]) -> dict[str, float]:
    return r | {
        "episodes_per_wall_min": 60.0 * r["episodes"] / r["wall_s"],
        "episodes_per_cpu_h": 3600.0 * r["episodes"] / r["cpu_s"],
        "blow_samples_per_cpu_h": 3600.0 * r["blow_steps"] / r["cpu_s"],
        "transitions_per_cpu_h": 3600.0 * r["transitions"] / r["cpu_s"],
    }


def run_training_bench(cfg: TrainingBenchConfig | None = None) -> dict[str, object]:
    cfg = cfg or TrainingBenchConfig()
    report: dict[str, object] = {
        "episodes": cfg.episodes, "actors": cfg.actors, "task": cfg.task, "stage": cfg.stage,
        "cores": os.cpu_count(),
    }  # fmt: skip
    with tempfile.TemporaryDirectory() as tmp:
        if cfg.baseline is not None:
            report["baseline"] = _rates(_launch(cfg, cfg.baseline, Path(tmp) / "baseline"))
            report["baseline_tree"] = str(Path(cfg.baseline).resolve())
        report["ours"] = _rates(_launch(cfg, None, Path(tmp) / "ours"))
    if "baseline" in report:
        ours, base = report["ours"], report["baseline"]
        report["ratio_vs_baseline"] = {
            k: ours[k] / base[k]
            for k in (
                "episodes_per_wall_min", "episodes_per_cpu_h", "steady_episodes_per_wall_min",
                "blow_samples_per_cpu_h",
            )
            if base[k] > 0
        }  # fmt: skip
        report["goal_ratio"] = GOAL_RATIO
        report["met"] = report["ratio_vs_baseline"].get("episodes_per_wall_min", 0) >= GOAL_RATIO
    return report


def format_report(r: dict) -> str:
    lines = [
        f"training throughput: dextairity ({r['stage']}) on {r['task']}, {r['actors']} actors, "
        f"{r['episodes']} stored episodes per run, {r['cores']} cores"
    ]
    for name in ("baseline", "ours"):
        if name in r:
            x = r[name]
            lines.append(
                f"  {name:8s} {x['episodes_per_wall_min']:6.2f} episodes/wall-min (steady "
                f"{x['steady_episodes_per_wall_min']:.2f}), {x['episodes_per_cpu_h']:6.1f} "
                f"episodes/CPU-h, {x['blow_samples_per_cpu_h']:7.0f} blow samples/CPU-h; actor "
                f"{x['actor_cpu_s_per_episode']:.1f} CPU-s/episode; {x['wall_s']:.0f} s wall"
            )
    if "ratio_vs_baseline" in r:
        ratio = ", ".join(f"{k} {v:.2f}x" for k, v in r["ratio_vs_baseline"].items())
        lines.append(
            f"  ours / baseline: {ratio} (goal >= {r['goal_ratio']}x per wall minute: "
            f"{'met' if r['met'] else 'NOT met'})"
        )
    return "\n".join(lines)

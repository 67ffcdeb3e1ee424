"""``dextairity bench ab``: the blow scene timed in this code and in another checkout, in
alternating processes, so that both see the same machine.

Usage::

    report = run_ab_bench(AbBenchConfig(baseline="../old", contacts=("particle",), rounds=5))
    report["configs"]["40x40-particle"]["speedup_vs_baseline"]

On a shared machine the speed drifts by tens of percent over minutes; two benchmark runs one
after the other (``bench sim --baseline``) compare two moments as much as two codes. Here
each round starts one process per tree (ours first in even rounds, theirs first in odd
ones), each builds the blow scene of ``bench sim`` (a folded 0.9 m cloth held near one edge,
the jet on it, self-collision and air on, one thread), lets it run 50 frames and times the
next ``frames`` frames in CPU seconds. Reported per tree: the fastest round and the median
(ms per 10 ms frame, CPU-s per simulated second), and ours over theirs of both.
"""

from __future__ import annotations

import os
import statistics
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

from shared.options import opt
from shared.sim.config import CONTACT_MODELS
from shared.validation import check_range

SCENE = r"""
import sys, time, numba
numba.set_num_threads(1)
from shared.sim import scenes
from shared.sim.assets import rectangle
from shared.sim.cloth import ClothSim
from shared.sim.config import AirConfig, SimConfig
contact, res, frames = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
sim = ClothSim([rectangle(0.9, 0.9, resolution=res)], SimConfig(contact=contact), AirConfig(),
               seeds=[0])
scenes.fold_in_half(sim, 0, settle_frames=0)
scenes.hold_near_edge(sim, 0, height=0.10, width=0.82)
scenes.aim_blower(sim, 0)
sim.step(50)
c = time.process_time()
sim.step(frames)
print("AB_MS_PER_FRAME", 1e3 * (time.process_time() - c) / frames)
"""
"""The scene, in the API both trees share (``shared.sim``'s ClothSim, scenes and assets)."""


@dataclass(frozen=True)
class AbBenchConfig:
    baseline: str = opt(metavar="DIR")
    """Another checkout of the code (a folder holding shared/), e.g. `git worktree add
    ../old COMMIT`."""
    contacts: tuple[str, ...] = opt(
        ("particle", "triangle"), flag="--contact", choices=tuple(CONTACT_MODELS)
    )
    """Self-collision models to time."""
    resolution: int = opt(40)
    """Particles per edge of the cloth."""
    frames: int = opt(150)
    """Frames (10 ms each) timed per process."""
    rounds: int = opt(5)
    """Processes per tree and contact model, alternating."""

    def __post_init__(self) -> None:
        if not (Path(self.baseline) / "shared" / "sim").is_dir():
            raise ValueError(
                f"baseline = {self.baseline!r}: expected a checkout of the code (a folder "
                "with shared/sim/ in it)"
            )
        check_range("resolution", self.resolution, lo=8, hi=128)
        check_range("frames", self.frames, lo=10, hi=10_000)
        check_range("rounds", self.rounds, lo=1, hi=100)


def _time(tree: Path, contact: str, res: int, frames: int) -> float:
    env = dict(os.environ, PYTHONPATH=str(tree))
    out = subprocess.run(
        [sys.executable, "-c", SCENE, contact, str(res), str(frames)],
        cwd=tree, env=env, capture_output=True, text=True,
    )  # fmt: skip
    for line in out.stdout.splitlines():
        if line.startswith("AB_MS_PER_FRAME"):
            return float(line.split()[1])
    raise RuntimeError(f"the blow scene failed in {tree} (exit {out.returncode}): "
                       f"{out.stderr[-2000:]}")  # fmt: skip


def _summary(ms: list[float]) -> dict[str, object]:
    return {
        "ms_per_step": min(ms),
        "ms_per_step_median": statistics.median(ms),
        "cpu_s_per_sim_s": min(ms) / 10.0,
        "cpu_s_per_sim_s_median": statistics.median(ms) / 10.0,
        "rounds_ms": ms,
    }


def run_ab_bench(cfg: AbBenchConfig, progress: bool = True) -> dict[str, object]:
    from tqdm import tqdm

    ours_tree = Path(__file__).resolve().parents[2]
    theirs_tree = Path(cfg.baseline).resolve()
    report: dict[str, object] = {
        "resolution": cfg.resolution, "frames": cfg.frames, "rounds": cfg.rounds,
        "baseline_tree": str(theirs_tree), "configs": {},
    }  # fmt: skip
    bar = tqdm(total=2 * cfg.rounds * len(cfg.contacts), desc="bench ab", unit="run",
               disable=not progress)  # fmt: skip
    for contact in cfg.contacts:
        ms: dict[str, list[float]] = {"ours": [], "baseline": []}
        for r in range(cfg.rounds):
            order = ("ours", "baseline") if r % 2 == 0 else ("baseline", "ours")
            for who in order:
                tree = ours_tree if who == "ours" else theirs_tree
                ms[who].append(_time(tree, contact, cfg.resolution, cfg.frames))
                bar.update()
        ours, base = _summary(ms["ours"]), _summary(ms["baseline"])
        key = f"{cfg.resolution}x{cfg.resolution}-{contact}"
        report["configs"][key] = {  # type: ignore[index]
            "contact": contact,
            "ours": ours,
            "baseline": base,
            "speedup_vs_baseline": base["ms_per_step"] / ours["ms_per_step"],
            "speedup_vs_baseline_median": base["ms_per_step_median"] / ours["ms_per_step_median"],
        }
    bar.close()
    return report


def format_report(r: dict) -> str:
    lines = [
        f"blow scene {r['resolution']}x{r['resolution']}, {r['frames']} frames, one thread, "
        f"{r['rounds']} alternating processes per tree (baseline: {r['baseline_tree']})",
        "    config                ours ms/step (median)   baseline ms/step (median)   speedup",
    ]
    for key, c in r["configs"].items():
        o, b = c["ours"], c["baseline"]
        lines.append(
            f"    {key:20s} {o['ms_per_step']:8.2f} ({o['ms_per_step_median']:6.2f})      "
            f"{b['ms_per_step']:8.2f} ({b['ms_per_step_median']:6.2f})          "
            f"{c['speedup_vs_baseline']:.2f}x ({c['speedup_vs_baseline_median']:.2f}x)"
        )
    return "\n".join(lines)

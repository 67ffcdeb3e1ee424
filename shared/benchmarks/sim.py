"""``dextairity bench sim``: the simulator's speed, next to PyBullet's cloth in the same run.

Usage::

    report = run_sim_bench(BenchConfig())        # dict, as printed by `dextairity bench sim --json`
    print(format_report(report))

Measured, for 40 x 40 and 64 x 64 cloths (0.9 m square, 0.2 kg/m^2) with self-collision and the
air on: a half-folded cloth held at its near edge 10 cm above the table and blown at with the
paper's pose (the scene of DextAIRity's blow step). Reported: CPU ms per physics step (one
frame of 10 ms), CPU seconds per simulated second on one thread (the goal: <= 0.25 at 40 x 40),
and the batch rate (cloth-seconds simulated per wall second) for a batch of 4 on one and on both
cores. Side by side, the same drop-and-settle scene (flat cloth released 10 cm above the
table) in our simulator and in PyBullet's soft body at equal resolution, and the ratio (goal:
>= 10x). And the kernels' compile time: first compile into an empty cache, and a second process
starting from that cache. The blow scene runs once per self-collision model
(``BenchConfig.contacts``: the default triangle model, keyed ``40x40``, and the particle model,
keyed ``40x40-particle`` with its ``speedup_vs_triangle``); the goal is checked for each.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass

import numba
import numpy as np
from tqdm import tqdm

from shared.options import opt
from shared.sim import scenes
from shared.sim.assets import rectangle
from shared.sim.cloth import ClothSim
from shared.sim.config import CONTACT_MODELS, AirConfig, SimConfig

GOAL_CPU_S_PER_SIM_S = {"triangle": 0.3, "particle": 0.1}
"""The simulator-speed issue's goals for the blow scene at 40 x 40, per contact model (set
against 0.76 and 0.22 measured on the machine of the time: on another machine compare the
ratio to the old code, ``--baseline``)."""
GOAL_SPEEDUP = 10.0


@dataclass(frozen=True)
class BenchConfig:
    """What to measure."""

    resolutions: tuple[int, ...] = opt((40, 64), flag="--resolution")
    """Particles per edge of the measured cloths."""
    blow_frames: int = opt(150)
    """Frames (10 ms each) timed in the blow scene."""
    batch: int = opt(4)
    """Cloths in the batch for the one-core / both-cores rate."""
    drop_seconds: float = opt(0.25)
    """Simulated seconds of the drop-and-settle comparison (the cloth lands at ~0.14 s)."""
    pybullet: bool = opt(True)
    """Run the PyBullet reference."""
    compile_times: bool = opt(True)
    """Measure the kernels' compile time in fresh processes."""
    quick: bool = opt(False)
    """Shorter runs and no compile timing: noisier numbers, for smoke tests."""
    repeats: int = opt(3)
    """Times each blow scene is replayed from the start (the same frames each time): its
    figures are the fastest replay's (``*_median``: the median's). On a shared machine the
    spread between replays reaches 30%."""
    contacts: tuple[str, ...] = opt(
        ("triangle", "particle"), flag="--contact", choices=tuple(CONTACT_MODELS)
    )
    """Self-collision models timed in the blow scene, side by side (the first is the one the
    drop-and-settle comparison and the goal use)."""


def _blow_scene(res: int, n: int = 1, contact: str = "triangle") -> ClothSim:
    sim = ClothSim(
        [rectangle(0.9, 0.9, resolution=res) for _ in range(n)],
        SimConfig(contact=contact),
        AirConfig(),
        seeds=list(range(n)),
    )
    for c in range(n):
        scenes.fold_in_half(sim, c, settle_frames=0)
        scenes.hold_near_edge(sim, c, height=0.10, width=0.82)
        scenes.aim_blower(sim, c)
    sim.step(50)  # the jet reaches the cloth
    return sim


def _time_frames(sim: ClothSim, frames: int) -> tuple[float, float]:
    """(CPU s, wall s) for ``frames`` frames."""
    c0, w0 = time.process_time(), time.perf_counter()
    sim.step(frames)
    return time.process_time() - c0, time.perf_counter() - w0


def _ours_drop(res: int, sim_seconds: float) -> dict[str, float]:
    sim = ClothSim([rectangle(0.9, 0.9, resolution=res)])
    x = sim.positions(0).copy()
    x[:, 2] += 0.10
    sim.set_positions(0, x)
    frames = max(1, round(sim_seconds / sim.config.dt))
    cpu, _ = _time_frames(sim, frames)
    return {
        "cpu_s_per_sim_s": cpu / (frames * sim.config.dt),
        "ms_per_step": 1e3 * cpu / frames,
        "final_max_height": float(sim.positions(0)[:, 2].max()),
    }


def _compile_times() -> dict[str, float]:
    code = (
        "import time; t=time.perf_counter(); from shared.sim.assets import rectangle; "
        "from shared.sim.cloth import ClothSim; s=ClothSim([rectangle(0.5,0.5,resolution=16)]); "
        "s.set_blower(0,on=True,position=(0,-0.3,0.03),pitch=-0.17,snap=True); s.step(2); "
        "print(time.perf_counter()-t)"
    )
    out: dict[str, float] = {}
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        for key in ("first_compile_s", "cached_start_s"):
            res = subprocess.run(
                [sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True
            )
            out[key] = float(res.stdout.strip().splitlines()[-1])
    return out


def _blow_entry(
    res: int, contact: str, frames: int, n_batch: int, threads: int, bar, repeats: int = 1
) -> dict:
    numba.set_num_threads(1)
    cpus = []
    for _ in range(repeats):
        sim = _blow_scene(res, contact=contact)
        sim.stats[:] = 0
        cpus.append(_time_frames(sim, frames)[0])
    cpu, median = min(cpus), float(np.median(cpus))
    entry: dict[str, object] = {
        "contact": contact,
        "particles": int(sim.positions(0).shape[0]),
        "collision_distance_m": float(sim.thickness[0]),
        "repeats": repeats,
        "ms_per_step": 1e3 * cpu / frames,
        "cpu_s_per_sim_s": cpu / (frames * sim.config.dt),
        "cpu_s_per_sim_s_median": median / (frames * sim.config.dt),
        "collision_rebuilds_per_step": float(sim.stats[0, 0]) / frames,
        "collision_pairs": int(sim.stats[0, 1]),
        "air_particles": int(sim.stats[0, 3]),
    }
    bar.update(1)
    batch = _blow_scene(res, n_batch, contact)
    rates = {}
    for n_threads in sorted({1, min(2, threads)}):
        numba.set_num_threads(n_threads)
        _, wall = _time_frames(batch, frames)
        rates[n_threads] = n_batch * frames * batch.config.dt / wall
    entry["batch_cloth_sim_s_per_wall_s_1_core"] = rates[1]
    entry[f"batch_cloth_sim_s_per_wall_s_{max(rates)}_cores"] = rates[max(rates)]
    entry["batch_parallel_speedup"] = rates[max(rates)] / rates[1]
    bar.update(1)
    return entry


def run_sim_bench(cfg: BenchConfig | None = None, progress: bool = True) -> dict[str, object]:
    """Run the benchmark; returns the report (see the module docstring)."""
    cfg = cfg or BenchConfig()
    frames = 50 if cfg.quick else cfg.blow_frames
    threads = numba.get_num_threads()
    jobs = len(cfg.resolutions) * (2 * len(cfg.contacts) + (2 if cfg.pybullet else 1)) + (
        0 if cfg.quick or not cfg.compile_times else 1
    )
    bar = tqdm(total=jobs, desc="bench sim", unit="job", disable=not progress, leave=False)
    report: dict[str, object] = {"threads_available": threads, "configs": {}, "drop_settle": {}}
    try:
        for res in cfg.resolutions:
            name = f"{res}x{res}"
            for contact in cfg.contacts:
                key = name if contact == cfg.contacts[0] else f"{name}-{contact}"
                report["configs"][key] = _blow_entry(  # type: ignore[index]
                    res, contact, frames, cfg.batch, threads, bar, 1 if cfg.quick else cfg.repeats
                )
            numba.set_num_threads(1)
            # Long enough to land: PyBullet's contact costs ~20x its free fall.
            drop_s = min(cfg.drop_seconds, 0.2) if cfg.quick else cfg.drop_seconds
            ours = _ours_drop(res, drop_s)
            row: dict[str, float] = {
                "sim_seconds": drop_s,
                "ours_cpu_s_per_sim_s": ours["cpu_s_per_sim_s"],
                "ours_ms_per_step": ours["ms_per_step"],
            }
            if cfg.pybullet:
                from shared.sim.pybullet_ref import pybullet_drop_and_settle

                pb = pybullet_drop_and_settle(res, sim_seconds=drop_s)
                row["pybullet_cpu_s_per_sim_s"] = pb.cpu_s_per_sim_s
                row["pybullet_ms_per_frame_240hz"] = pb.ms_per_frame
                row["speedup_vs_pybullet"] = pb.cpu_s_per_sim_s / ours["cpu_s_per_sim_s"]
                bar.update(1)
            report["drop_settle"][name] = row  # type: ignore[index]
            bar.update(1)
        if not cfg.quick and cfg.compile_times:
            report["compile"] = _compile_times()
            bar.update(1)
    finally:
        numba.set_num_threads(threads)
        bar.close()
    drops = report["drop_settle"]
    if cfg.pybullet and drops:
        report["speedup_vs_pybullet"] = min(r["speedup_vs_pybullet"] for r in drops.values())  # type: ignore[union-attr]
    configs = report["configs"]
    first = configs.get("40x40")  # type: ignore[union-attr]
    goal0 = GOAL_CPU_S_PER_SIM_S[cfg.contacts[0]]
    report["goals"] = {
        "cpu_s_per_sim_s_40x40": goal0,
        "cpu_s_per_sim_s_40x40_by_contact": dict(GOAL_CPU_S_PER_SIM_S),
        "met_cpu_s_per_sim_s_40x40": bool(first and first["cpu_s_per_sim_s"] <= goal0),
        "speedup_vs_pybullet": GOAL_SPEEDUP,
        "met_speedup": bool(report.get("speedup_vs_pybullet", 0.0) >= GOAL_SPEEDUP),
    }
    for contact in cfg.contacts[1:]:
        other = configs.get(f"40x40-{contact}")  # type: ignore[union-attr]
        report["goals"][f"met_cpu_s_per_sim_s_40x40_{contact}"] = bool(  # type: ignore[index]
            other and other["cpu_s_per_sim_s"] <= GOAL_CPU_S_PER_SIM_S[contact]
        )
        for res in cfg.resolutions:
            base, alt = configs.get(f"{res}x{res}"), configs.get(f"{res}x{res}-{contact}")  # type: ignore[union-attr]
            if base and alt:
                alt["speedup_vs_" + cfg.contacts[0]] = (
                    base["cpu_s_per_sim_s"] / alt["cpu_s_per_sim_s"]
                )
    return report


def format_report(report: dict[str, object]) -> str:
    """A table for people (the JSON has the same numbers)."""
    lines = ["blow scene (self-collision + air), one thread:"]
    lines.append(
        f"  {'cloth':>7} {'contact':>8} {'layers mm':>9} {'ms/step':>8} {'CPU-s/sim-s':>11} "
        f"{'rebuilds/step':>13} {'batch 1 core':>12} {'batch cores':>11}"
    )
    for name, e in report["configs"].items():  # type: ignore[union-attr]
        multi = [k for k in e if k.startswith("batch_cloth") and not k.endswith("1_core")]
        ratio = [v for k, v in e.items() if k.startswith("speedup_vs_")]
        lines.append(
            f"  {name.split('-')[0]:>7} {e['contact']:>8} {1e3 * e['collision_distance_m']:>9.1f} "
            f"{e['ms_per_step']:>8.2f} {e['cpu_s_per_sim_s']:>11.3f} "
            f"{e['collision_rebuilds_per_step']:>13.2f} "
            f"{e['batch_cloth_sim_s_per_wall_s_1_core']:>12.2f} {e[multi[0]]:>11.2f}"
            + (f"  {ratio[0]:.1f}x faster" if ratio else "")
        )
    lines.append("  (batch: cloth-seconds simulated per wall second, batch of 4)")
    lines.append("drop and settle, CPU-s per simulated second:")
    for name, r in report["drop_settle"].items():  # type: ignore[union-attr]
        pb = (
            f"  PyBullet {r['pybullet_cpu_s_per_sim_s']:.2f}  ratio {r['speedup_vs_pybullet']:.0f}x"
            if "pybullet_cpu_s_per_sim_s" in r
            else ""
        )
        lines.append(f"  {name:>7} ours {r['ours_cpu_s_per_sim_s']:.3f}{pb}")
    if "compile" in report:
        c = report["compile"]
        lines.append(
            f"compile: first {c['first_compile_s']:.1f} s, cached start {c['cached_start_s']:.1f} s"
        )
    g = report["goals"]
    configs = report["configs"]
    if "40x40" in configs:  # type: ignore[operator]
        others = "".join(
            f", {k.rsplit('_', 1)[1]} contact {'met' if v else 'NOT met'}"
            for k, v in g.items()  # type: ignore[union-attr]
            if k.startswith("met_cpu_s_per_sim_s_40x40_")
        )
        speed = (
            f"{'met' if g['met_cpu_s_per_sim_s_40x40'] else 'NOT met'} "
            f"({configs['40x40']['contact']} contact{others})"  # type: ignore[index]
        )
    else:
        speed = "not measured (no 40x40 run)"
    if "speedup_vs_pybullet" in report:
        versus = "met" if g["met_speedup"] else "NOT met"
    else:
        versus = "not measured (--no-pybullet)"
    lines.append(
        "goals: CPU-s/sim-s at 40x40 <= "
        + ", ".join(f"{v} {k}" for k, v in g["cpu_s_per_sim_s_40x40_by_contact"].items())
        + f": {speed}; "
        f">= {g['speedup_vs_pybullet']:.0f}x PyBullet: {versus}"
    )
    return "\n".join(lines)


if __name__ == "__main__":
    print(json.dumps(run_sim_bench(BenchConfig(quick=True)), indent=2, default=float))

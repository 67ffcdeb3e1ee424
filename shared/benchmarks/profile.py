"""``dextairity bench profile``: where one episode's physics time goes, section by section of the
compiled frame (the air, the drag, the rebuild test, the broad phase, predict, the distance
constraints, the contacts, the table and velocity pass).

Usage::

    report = run_profile_bench(ProfileBenchConfig(task="xlarge-rect"))
    report["sections"]["constraints"]["cpu_s"]       # CPU-s of the distance constraints

A profiler cannot see inside numba's compiled code, so the kernels carry their own section
clock: ``kernels.PROFILE`` is a compile-time constant, False in the simulator (the clock code
is folded away, nothing is measured or paid). This benchmark compiles a copy of kernels.py
with it True (cached on disk by the source's hash, like the simulator's own kernels), points
the simulator at that copy for one episode, and reads each section's time-stamp-counter ticks
from the per-cloth statistics. Ticks are turned into seconds by the counter's rate over the
episode's wall time; the sections' sum is compared with the physics CPU-s measured around the
simulator's calls (``coverage_of_physics``: close to 1 when the sections account for it).
"""

from __future__ import annotations

import hashlib
import importlib.util
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from shared.options import opt
from shared.seeds import VALIDATION
from shared.sim.config import CONTACT_MODELS

FLAG = "PROFILE = False"
"""The line of kernels.py the profiled copy turns True (exactly one must exist)."""


@dataclass(frozen=True)
class ProfileBenchConfig:
    task: str = opt("xlarge-rect")
    """The cloth family."""
    contact: str = opt("auto", choices=("auto", *CONTACT_MODELS))
    """Self-collision model (auto: the task's default)."""
    method: str = opt("dextairity-fixed", choices=("dextairity-fixed", "flingbot-plus"))
    """The heuristic method the episode runs."""
    max_steps: int | None = opt(None)
    """Interaction steps of the episode (default: the task's)."""
    spacing: float | None = opt(None, metavar="M")
    """As every simulating command's --spacing: the rectangle's particle spacing in m."""
    bending: float | None = opt(None, metavar="N_M")
    """As every simulating command's --bending: the fabric's bending rigidity in N m."""

    def env(self):
        """The episode's EnvConfig (its checks name a bad value)."""
        from shared.envs.config import EnvConfig

        return EnvConfig(task=self.task, contact=self.contact, spacing=self.spacing,
                         bending=self.bending)  # fmt: skip

    def __post_init__(self) -> None:
        self.env()


def profiled_source(source: str) -> str:
    """kernels.py's source with the section clock on; ValueError naming the flag when the
    source does not hold the flag line exactly once."""
    if source.count(FLAG) != 1:
        raise ValueError(
            f"kernels.py holds {source.count(FLAG)} lines {FLAG!r}: expected exactly one (the "
            "compile-time switch of the section clock this benchmark turns on)"
        )
    # One episode runs one cloth on one thread: without numba's parallel lowering the copy
    # compiles in a fraction of the time, and nothing it times changes.
    return source.replace(FLAG, "PROFILE = True").replace(
        "@nb.njit(cache=True, parallel=True)", "@nb.njit(cache=True)"
    )


def load_profiled_kernels():
    """The profiled copy of shared/sim/kernels.py as a module (compiled once per source)."""
    from shared.sim import kernels

    src = profiled_source(Path(kernels.__file__).read_text())
    digest = hashlib.sha256(src.encode()).hexdigest()[:16]
    folder = Path.home() / ".cache" / "dextairity" / "profiled_kernels"
    folder.mkdir(parents=True, exist_ok=True)
    name = f"dextairity_kernels_profiled_{digest}"
    path = folder / f"{name}.py"
    if not path.exists():
        path.write_text(src)
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


def run_profile_bench(cfg: ProfileBenchConfig | None = None) -> dict[str, object]:
    import numba
    import numpy as np

    from shared.envs.episode import MAX_STEPS, run_episode
    from shared.envs.unfold import UnfoldEnv
    from shared.policies.heuristic import HeuristicPolicy
    from shared.sim import cloth

    cfg = cfg or ProfileBenchConfig()
    numba.set_num_threads(1)
    kp = load_profiled_kernels()
    names = kp.PROFILE_SECTIONS
    first = kp.ST_PROFILE
    totals = np.zeros(len(names), np.int64)
    physics = [0.0, 0, 0]  # CPU-s in the simulator's calls, frames, candidate-list rebuilds
    original_k, original_run = cloth.K, cloth.ClothSim._run

    def timed_run(sim, frames, moving, stop_speed):
        sim.stats[:, first : first + len(names)] = 0
        rebuilds = int(sim.stats[0, kp.ST_REBUILDS])
        c0 = time.process_time()
        original_run(sim, frames, moving, stop_speed)
        physics[0] += time.process_time() - c0
        physics[1] += int(sim.stats[0, kp.ST_FRAMES])
        physics[2] += int(sim.stats[0, kp.ST_REBUILDS]) - rebuilds
        totals[:] += sim.stats[0, first : first + len(names)]

    policy = HeuristicPolicy(cfg.method)
    cloth.K = kp
    try:
        with UnfoldEnv(cfg.env()) as env:
            # Warm up (compiles the profiled kernels on a first run), then the timed episode.
            run_episode(env, cfg.method, policy, VALIDATION.start, max_steps=1)
            cloth.ClothSim._run = timed_run
            w0, t0 = time.perf_counter(), kp.clock()
            c0 = time.process_time()
            steps = cfg.max_steps or MAX_STEPS
            ep = run_episode(env, cfg.method, policy, VALIDATION.start + 1, max_steps=steps)
            cpu = time.process_time() - c0
            ticks_per_s = (kp.clock() - t0) / (time.perf_counter() - w0)
            contact = env.sim.config.contact
    finally:
        cloth.K, cloth.ClothSim._run = original_k, original_run
    secs = totals / ticks_per_s
    total = float(secs.sum())
    frames = max(1, physics[1])
    return {
        "task": cfg.task,
        "method": cfg.method,
        "contact": contact,
        "spacing": cfg.spacing,
        "bending": cfg.bending,
        "seed": VALIDATION.start + 1,
        "interaction_steps": len(ep.coverage) - 1,
        "cpu_s_per_episode": cpu,
        "physics_cpu_s": physics[0],
        "frames": physics[1],
        "rebuilds": physics[2],
        "rebuilds_per_frame": physics[2] / frames,
        "sections_cpu_s": total,
        "coverage_of_physics": total / physics[0] if physics[0] else 0.0,
        "ticks_per_s": ticks_per_s,
        "sections": {
            n: {
                "cpu_s": float(s),
                "share": float(s) / total if total else 0.0,
                "us_per_frame": 1e6 * float(s) / frames,
            }
            for n, s in zip(names, secs, strict=True)
        },
    }


def format_report(r: dict[str, object]) -> str:
    lines = [
        f"one {r['interaction_steps']}-step {r['method']} episode on {r['task']}"
        + (f" at {100 * r['spacing']:g} cm spacing" if r.get("spacing") else "")
        + (f", bending {r['bending']:g} N m" if r.get("bending") else "")
        + f", {r['contact']} contact, one core: {r['cpu_s_per_episode']:.1f} CPU-s, physics "
        f"{r['physics_cpu_s']:.1f} over {r['frames']} frames; the sections account for "
        f"{100 * r['coverage_of_physics']:.0f}% of the physics; {r['rebuilds']} candidate-list "
        f"rebuilds ({r['rebuilds_per_frame']:.2f} a frame)"
    ]
    for name, s in sorted(r["sections"].items(), key=lambda kv: -kv[1]["cpu_s"]):
        lines.append(
            f"  {name:22s} {s['cpu_s']:6.2f} CPU-s  {100 * s['share']:5.1f}%  "
            f"{s['us_per_frame']:7.1f} us per frame"
        )
    return "\n".join(lines)

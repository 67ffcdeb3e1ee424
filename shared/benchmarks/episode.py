"""``dextairity bench episode``: what one whole episode costs, split into physics, rendering and
kinematics, for each self-collision model side by side.

Usage::

    report = run_episode_bench(EpisodeBenchConfig())       # as `bench episode --json` prints
    report["cpu_s_per_episode"]                           # the first (headline) model's

One 5-step ``dextairity-fixed`` episode on ``xlarge-rect`` (heuristic grasp, fixed blow) on
validation seed 1,000,001 after a warm-up episode, one thread, profiled: CPU seconds in all and
in the simulator's step, the cameras and the arms' kinematic checks. The first model of
``contacts`` (``particle``, the rectangles' default) keeps its fields at the top level; each
other one sits under its name with ``cpu_ratio_vs_<first>``.
"""

from __future__ import annotations

import cProfile
import pstats
import time
from dataclasses import dataclass

from shared.envs.config import EnvConfig
from shared.options import opt
from shared.seeds import VALIDATION
from shared.sim.config import CONTACT_MODELS

GOAL_CPU_S_PER_EPISODE = {"particle": 5.0, "triangle": 12.0}
"""The simulator-speed issue's goals per episode (particle: xlarge-rect; triangle: a T-shirt),
set against 10.1 and 23.2 measured on the machine of the time: on another machine compare the
ratio to the old code (``--baseline``)."""


@dataclass(frozen=True)
class EpisodeBenchConfig:
    contacts: tuple[str, ...] = opt(
        ("particle", "triangle"), flag="--contact", choices=tuple(CONTACT_MODELS)
    )
    """Self-collision models to measure, side by side (the first is the headline)."""
    task: str = opt("xlarge-rect")
    """The cloth family."""
    repeats: int = opt(1)
    """Times the timed episode is replayed (the same seed, the same work): its figures are
    the fastest replay's, ``cpu_s_median`` the median's (a shared machine's spread reaches
    30%)."""


def _one(task: str, contact: str, repeats: int = 1) -> dict[str, object]:
    from shared.envs.episode import run_episode
    from shared.envs.unfold import UnfoldEnv
    from shared.policies.heuristic import HeuristicPolicy

    policy = HeuristicPolicy("dextairity-fixed")
    with UnfoldEnv(EnvConfig(task=task, contact=contact)) as env:
        run_episode(env, "dextairity-fixed", policy, VALIDATION.start, max_steps=1)  # warm up
        runs = []
        for _ in range(repeats):
            prof = cProfile.Profile(time.process_time)
            c0 = time.process_time()
            prof.enable()
            ep = run_episode(env, "dextairity-fixed", policy, VALIDATION.start + 1)
            prof.disable()
            runs.append((time.process_time() - c0, prof))
    cpus = sorted(r[0] for r in runs)
    cpu, prof = min(runs, key=lambda r: r[0])
    stats = pstats.Stats(prof)
    split = {"physics": 0.0, "rendering": 0.0, "kinematics": 0.0}
    for (file, _line, func), (_cc, _nc, _tt, ct, _callers) in stats.stats.items():
        if func == "_run" and file.endswith("cloth.py"):
            split["physics"] += ct
        elif func in ("top", "front", "table") and file.endswith("render.py"):
            split["rendering"] += ct
        elif func == "reach" and file.endswith("ur5.py"):
            split["kinematics"] += ct
    return {
        "method": "dextairity-fixed",
        "task": task,
        "contact": contact,
        "interaction_steps": len(ep.coverage) - 1,
        "cpu_s_per_episode": cpu,
        "cpu_s_median": cpus[len(cpus) // 2],
        "repeats": repeats,
        "split_cpu_s": split,
        "other_cpu_s": cpu - sum(split.values()),
        "robot_s_per_episode": ep.robot_s,
        "coverage": ep.coverage,
        "goal_cpu_s_per_episode": GOAL_CPU_S_PER_EPISODE[contact],
        "met": cpu <= GOAL_CPU_S_PER_EPISODE[contact],
    }


def run_episode_bench(cfg: EpisodeBenchConfig | None = None) -> dict[str, object]:
    import numba

    cfg = cfg or EpisodeBenchConfig()
    numba.set_num_threads(1)
    runs = [_one(cfg.task, c, cfg.repeats) for c in cfg.contacts]
    r = dict(runs[0])
    for other in runs[1:]:
        r[other["contact"]] = other
        # How many times the headline model's CPU this one takes.
        other["cpu_ratio_vs_" + runs[0]["contact"]] = (
            other["cpu_s_per_episode"] / runs[0]["cpu_s_per_episode"]
        )
    return r


def format_report(r: dict[str, object]) -> str:
    runs = [r] + [v for v in r.values() if isinstance(v, dict) and "split_cpu_s" in v]
    lines = []
    for e in runs:
        s = e["split_cpu_s"]
        lines.append(
            f"one {e['interaction_steps']}-step dextairity-fixed episode on {e['task']}, "
            f"{e['contact']} contact, one core: {e['cpu_s_per_episode']:.1f} CPU-s (physics "
            f"{s['physics']:.1f}, rendering {s['rendering']:.1f}, kinematics "
            f"{s['kinematics']:.1f}, other {e['other_cpu_s']:.1f}); robot time "
            f"{e['robot_s_per_episode']:.1f} s; final coverage {e['coverage'][-1]:.2f}; goal "
            f"<= {e['goal_cpu_s_per_episode']:.0f} CPU-s: {'met' if e['met'] else 'NOT met'}"
            + "".join(
                f"; {v:.2f}x the {k.rsplit('_', 1)[1]} model's CPU"
                for k, v in e.items()
                if k.startswith("cpu_ratio_vs_")
            )
        )
    return "\n".join(lines)

"""Crumpled starts, as in the paper: pin a random point, lift, hold until still, drop, settle.

Usage::

    sim = ClothSim([rectangle(0.9, 0.9), tshirt(seed=1)])
    reports = crumple(sim, seeds=[11, 12], progress=True)   # every cloth of the batch at once

Each cloth is laid flat at the workspace centre with a random in-plane rotation, a random
particle is pinned and lifted to U(0.5, 1.5) m above the workspace centre, held until its
particles move slower than ``still_speed`` (or ``max_hold_s``), released, and left to settle.
A start with any particle above ``max_height`` (0.4 m) is rejected and drawn again. Everything
random comes from the cloth's own seed, and a cloth that has finished is frozen while the rest
of the batch goes on, so a cloth's start depends only on its seed and asset.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from tqdm import tqdm

from shared.sim.cloth import ClothSim

CRUMPLE_GRIPPER = 0


@dataclass(frozen=True)
class CrumpleReport:
    """What happened to one cloth."""

    seed: int
    lift_height: float
    """Height the pinned point was lifted to, in m (of the accepted attempt)."""
    attempts: int
    """Attempts made (rejected ones redraw everything)."""
    sim_seconds: float
    """Simulated time spent on this cloth, all attempts."""
    max_height: float
    """Highest particle of the accepted start, in m."""


def _lay_flat(sim: ClothSim, c: int, yaw: float) -> None:
    cs, sn = math.cos(yaw), math.sin(yaw)
    p = sim.flat_layout(c)
    x = np.stack([cs * p[:, 0] - sn * p[:, 1], sn * p[:, 0] + cs * p[:, 1], p[:, 2]], axis=1)
    for g in range(3):
        sim.release(c, g)
    sim.set_positions(c, x)


def crumple(
    sim: ClothSim,
    seeds: Sequence[int],
    lift_range: tuple[float, float] = (0.5, 1.5),
    lift_speed: float = 1.0,
    still_speed: float = 0.05,
    max_hold_s: float = 2.0,
    settle_speed: float = 0.02,
    max_settle_s: float = 3.0,
    max_height: float = 0.4,
    max_attempts: int = 10,
    progress: bool = False,
) -> list[CrumpleReport]:
    """Crumple every cloth of ``sim`` (one seed per cloth); see the module docstring."""
    n = sim.num_cloths
    if len(seeds) != n:
        raise ValueError(f"seeds has {len(seeds)} entries: expected one per cloth ({n})")
    dt = sim.config.dt
    rngs = [np.random.default_rng(int(s)) for s in seeds]
    phase = np.zeros(n, np.int64)  # 0 start, 1 lift, 2 hold, 3 settle, 4 done
    timer = np.zeros(n)
    attempts = np.zeros(n, np.int64)
    spent = np.zeros(n)
    goal = np.zeros((n, 3))
    heights = np.zeros(n)
    was_active = sim.active.copy()
    bar = tqdm(total=n, desc="crumple", unit="cloth", disable=not progress, leave=False)
    try:
        while (phase < 4).any():
            for c in np.nonzero(phase == 0)[0]:
                if attempts[c] >= max_attempts:
                    raise RuntimeError(
                        f"crumple: cloth {c} (seed {seeds[c]}) still above {max_height} m after "
                        f"{max_attempts} attempts: raise max_attempts or max_height"
                    )
                attempts[c] += 1
                rng = rngs[c]
                _lay_flat(sim, int(c), float(rng.uniform(0.0, 2.0 * math.pi)))
                i = int(rng.integers(sim.assets[c].mesh.num_particles))
                sim.grasp(int(c), CRUMPLE_GRIPPER, sim.positions(int(c))[i], radius=1e-4)
                heights[c] = rng.uniform(*lift_range)
                goal[c] = (0.0, 0.0, heights[c])
                phase[c], timer[c] = 1, 0.0
                sim.set_active(int(c), True)
            for c in np.nonzero(phase == 1)[0]:
                p = sim.gripper_position(int(c), CRUMPLE_GRIPPER)
                d = goal[c] - p
                dist = float(np.linalg.norm(d))
                step = lift_speed * dt
                sim.move_gripper(
                    int(c), CRUMPLE_GRIPPER, goal[c] if dist <= step else p + d * step / dist
                )
                if dist <= step:
                    phase[c], timer[c] = 2, 0.0
            sim.step()
            timer[sim.active] += dt
            spent[sim.active] += dt
            for c in range(n):
                if phase[c] == 2 and (sim.kinetic_speed(c) < still_speed or timer[c] >= max_hold_s):
                    sim.release(c, CRUMPLE_GRIPPER)
                    phase[c], timer[c] = 3, 0.0
                elif (
                    phase[c] == 3
                    and timer[c] > 0.2
                    and (sim.kinetic_speed(c) < settle_speed or timer[c] >= max_settle_s)
                ):
                    if float(sim.positions(c)[:, 2].max()) > max_height:
                        phase[c] = 0  # rejected: draw again
                    else:
                        phase[c] = 4
                        sim.set_active(c, False)  # frozen: unaffected by the rest of the batch
                        bar.update(1)
    finally:
        bar.close()
        sim.active[:] = was_active
    for c in range(n):
        sim.v[sim.p_range[c, 0] : sim.p_range[c, 1]] = 0.0
    return [
        CrumpleReport(
            seed=int(seeds[c]),
            lift_height=float(heights[c]),
            attempts=int(attempts[c]),
            sim_seconds=float(spent[c]),
            max_height=float(sim.positions(c)[:, 2].max()),
        )
        for c in range(n)
    ]

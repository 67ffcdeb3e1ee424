"""Standard set-ups of the cell for tests, benchmarks and the demo.

Usage::

    sim = ClothSim([rectangle(0.9, 0.9)])
    fold_in_half(sim, 0)                     # far half folded back over the near half
    hold_near_edge(sim, 0, height=0.10, width=0.82)
    aim_blower(sim, 0)                       # the paper's pose: 3 cm up, 5 cm behind, -10 deg
    sim.step(250)
    before, after = blow_half_folded(ClothSim([rectangle(0.9, 0.9)]), 0)   # the jet's test

The cell's frame: grippers hold the cloth's near edge (toward -y) on the grippers' line, the
blower stands 5 cm behind that line (further toward -y) blowing forward (+y) across the table.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import numpy.typing as npt

from shared.sim.cloth import ClothSim

NOZZLE_HEIGHT = 0.03
"""The paper: the nozzle is 3 cm above the table."""
NOZZLE_BEHIND = 0.05
"""The paper: 5 cm from the grippers' holding position."""
NOZZLE_PITCH = math.radians(-10.0)
"""The paper: -10 deg pitch."""
FOLD_OPENS = 0.12
"""``blow_half_folded`` toward the fold: the coverage it must gain (the physics tests')."""
AWAY_CHANGES = 0.03
"""``blow_half_folded`` aimed away: the most the coverage may change."""


def fold_in_half(
    sim: ClothSim, c: int, under: bool = False, gap: float | None = None, settle_frames: int = 50
) -> None:
    """Lay cloth c flat, its far half (pattern y > 0) folded back over (or ``under``) the near half.

    The top layer lies ``gap`` (default 1.25 x the collision thickness) above the bottom one;
    the fold is a half-cylinder; the configuration is relaxed (constraints solved without
    gaining speed), then the cloth settles for ``settle_frames``.
    """
    mesh = sim.assets[c].mesh
    h = 1.25 * float(sim.thickness[c]) if gap is None else gap
    r = 0.5 * h
    px, py = mesh.pattern[:, 0], mesh.pattern[:, 1]
    base = sim.config.table_offset + mesh.rest[:, 2]
    theta = np.clip(py / r, 0.0, math.pi)
    arc = py < math.pi * r
    y = np.where(py <= 0, py, np.where(arc, r * np.sin(theta), -(py - math.pi * r)))
    z = np.where(py <= 0, 0.0, np.where(arc, r * (1 - np.cos(theta)), h))
    if under:
        z = h - z
    sim.set_positions(c, np.stack([px, y, base + z], axis=1))
    sim.relax(c, 20)
    sim.step(settle_frames)


def near_corners(sim: ClothSim, c: int) -> npt.NDArray[np.int64]:
    """Indices (2,) of the particles at the near-left and near-right corners (pattern frame)."""
    p = sim.assets[c].mesh.pattern
    left = int(np.argmin(p[:, 1] * 10.0 + p[:, 0]))
    right = int(np.argmin(p[:, 1] * 10.0 - p[:, 0]))
    return np.array([left, right])


def move_grippers(
    sim: ClothSim,
    c: int,
    targets: dict[int, npt.ArrayLike],
    speed: float,
    on_frame: Callable[[], None] | None = None,
) -> int:
    """Move grippers of cloth c in straight lines to ``targets`` ({gripper: xyz}) together,
    the farthest at ``speed`` m/s; steps the simulation. Returns the frames taken."""
    start = {g: sim.gripper_position(c, g) for g in targets}
    goal = {g: np.asarray(t, np.float64) for g, t in targets.items()}
    dist = max(float(np.linalg.norm(goal[g] - start[g])) for g in targets)
    frames = max(1, int(math.ceil(dist / (speed * sim.config.dt))))
    if on_frame is None:  # the whole move in one compiled call
        sim.move_grippers_linear(c, goal, frames)
        return frames
    for f in range(1, frames + 1):
        for g in targets:
            sim.move_gripper(c, g, start[g] + (f / frames) * (goal[g] - start[g]))
        sim.step()
        if on_frame is not None:
            on_frame()
    return frames


def hold_near_edge(
    sim: ClothSim,
    c: int,
    height: float = 0.10,
    width: float | None = None,
    speed: float = 0.5,
    radius: float = 0.02,
) -> float:
    """Grasp the near corners of cloth c and lift them to ``height``, ``width`` apart.

    The grippers move at ``speed`` m/s, symmetric about x = 0, staying on the line y of the
    near edge. Returns that line's y (the grippers' line).
    """
    x = sim.positions(c)
    for g, i in enumerate(near_corners(sim, c)):
        sim.grasp(c, g, x[i], radius=radius)
    start = [sim.gripper_position(c, g) for g in range(2)]
    y_line = float(np.mean([p[1] for p in start]))
    half = 0.5 * (width if width is not None else abs(start[1][0] - start[0][0]))
    move_grippers(sim, c, {0: (-half, y_line, height), 1: (half, y_line, height)}, speed)
    return y_line


def aim_blower(sim: ClothSim, c: int, x: float = 0.0, yaw: float = 0.0, on: bool = True) -> None:
    """Put the nozzle at the paper's pose behind the grippers' line of cloth c and switch it."""
    y_line = float(np.mean([sim.gripper_position(c, g)[1] for g in range(2)]))
    sim.set_blower(
        c,
        on=on,
        position=(x, y_line - NOZZLE_BEHIND, NOZZLE_HEIGHT),
        yaw=yaw,
        pitch=NOZZLE_PITCH,
        snap=True,
    )


def blow_half_folded(sim: ClothSim, c: int, yaw: float = 0.0) -> tuple[float, float]:
    """The jet's behaviour scene (the physics tests', and ``bench crumple --jet``): cloth c
    folded in half, its bottom layer's near corners held 0.82 m apart at 0.10 m, blown 2.5 s
    from the paper's pose turned by ``yaw`` (0: into the fold, pi: away from the cloth), then
    laid down 5 cm forward, released and left 1.5 s. Its coverage (``CoverageMeter``) before
    and after: a fold the jet opens gains more than FOLD_OPENS; blowing away changes less than
    AWAY_CHANGES."""
    from shared.sim.coverage import CoverageMeter

    meter = CoverageMeter()

    def coverage() -> float:
        return meter.coverage(sim.positions(c), sim.triangles(c), sim.assets[c].flat_area)

    fold_in_half(sim, c)
    # The bottom layer's near corners only: the top layer's free corners lie 1-2 cm from them
    # (folded back over the fold's half-cylinder), and a 2 cm grasp also took those of a
    # looser fold, which the jet then could not turn over.
    hold_near_edge(sim, c, height=0.10, width=0.82, radius=0.01)
    before = coverage()
    aim_blower(sim, c, yaw=yaw)
    sim.step(250)
    sim.set_blower(c, on=False)
    y = sim.gripper_position(c, 0)[1]
    move_grippers(sim, c, {0: (-0.41, y + 0.05, 0.02), 1: (0.41, y + 0.05, 0.02)}, 0.5)
    for g in range(2):
        sim.release(c, g)
    sim.step(150)
    return before, coverage()

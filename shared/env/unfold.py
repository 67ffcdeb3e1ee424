"""The cloth-unfolding environment: a crumpled cloth in the cell, and the primitives of
DextAIRity (grasp, lift and stretch, blow, place) as functions any policy can call.

Usage::

    env = UnfoldEnv("xlarge-rect", seed=1000)
    obs = env.reset()                                   # crumpled; obs.rgb (256, 256, 3) ...
    res = env.grasp(pixel=(128, 120), angle=0.3)        # edge-coincident grasp, lift, stretch
    if res.ok:
        for _ in range(4):
            obs = env.blow(px=0.0, rz=0.0)              # 1.5 s of air, a new observation
        obs = env.place()
    print(env.coverage_log)                             # coverage after every primitive

An unreachable or impossible action is rejected with the reason and nothing moves; an action
outside its bounds (or NaN) raises ValueError naming the value. ``robot_seconds`` adds up how
long the primitives would take on the real arms (tool speed <= 1 m/s, blow steps 1.5 s).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from shared.env.cell import GRIPPER_LINE_Y, Cell
from shared.env.grasp import edge_coincident_grasp
from shared.env.sensing import top_edge_sag
from shared.sim import scenes
from shared.sim.catalog import ASSET_KINDS, named_asset
from shared.sim.cloth import ClothSim
from shared.sim.config import AirConfig, SimConfig
from shared.sim.coverage import CoverageMeter
from shared.sim.crumple import crumple
from shared.sim.render import Cameras
from shared.validation import check_finite

LIFT_HEIGHT = 0.30
HOLD_HEIGHT = 0.10
MAX_WIDTH = 1.0
"""Widest stretch before blowing (the original code's cap)."""
ARM_SPEED = 0.5
"""Tool speed of lifts and carries, m/s (the original: 0.5; a UR5 allows ~1)."""
BLOW_FRAMES = 150
"""One blow step: 150 physics steps of 10 ms (the paper)."""
BLOW_PX = 0.1
BLOW_RZ = math.radians(30.0)
GRASP_RADIUS = 0.03


@dataclass(frozen=True)
class Observation:
    """What the cameras see after a primitive."""

    rgb: npt.NDArray[np.uint8]
    """(H, W, 3) top-down colour image."""
    depth: npt.NDArray[np.float64]
    """(H, W) distance from the top camera, m."""
    mask: npt.NDArray[np.bool_]
    """(H, W) cloth pixels."""
    coverage: float
    """Top-down cloth area / flat area."""


def grasp_action(
    cams: Cameras, points: tuple[npt.ArrayLike, npt.ArrayLike]
) -> tuple[tuple[float, float], float]:
    """The (pixel, angle) of the line through two world points, centred between them: how a
    point-pair policy (the paper's heuristic) drives the edge-coincident grasp."""
    uv = cams.world_to_top_pixel(np.array([np.asarray(p, np.float64)[:2] for p in points]))
    c, d = uv.mean(axis=0), uv[1] - uv[0]
    return (float(c[0]), float(c[1])), float(math.atan2(d[1], d[0]))


@dataclass(frozen=True)
class GraspResult:
    ok: bool
    reason: str = ""
    points: tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]] | None = None
    width: float = 0.0
    """Distance between the grippers after stretching, m."""


@dataclass
class UnfoldEnv:
    """One cloth of a task, reproducible by seed (see the module docstring)."""

    task: str
    seed: int
    resolution: int = 40
    sim_config: SimConfig | None = None
    air: AirConfig | None = None
    cell: Cell | None = None
    coverage_log: list[tuple[str, float]] = field(default_factory=list)
    robot_seconds: float = 0.0

    def __post_init__(self) -> None:
        if self.task not in ASSET_KINDS:
            raise ValueError(f"task = {self.task!r}: expected one of {list(ASSET_KINDS)}")
        self.asset = named_asset(self.task, self.seed, self.resolution)
        self.sim = ClothSim(
            [self.asset], self.sim_config or SimConfig(), self.air or AirConfig(), [self.seed]
        )
        self.cams = Cameras()
        self.meter = CoverageMeter()
        self.cell = self.cell or Cell()
        self.holding = False
        self.half_width = 0.0
        self._sides = (0, 1)

    # ---------------------------------------------------------------- observing
    def observe(self) -> Observation:
        x, tri = self.sim.positions(0), self.sim.triangles(0)
        view = self.cams.top(x, tri, self.asset.color)
        cov = self.meter.coverage(x, tri, self.asset.flat_area)
        return Observation(view.rgb, view.depth, view.mask, cov)

    def _log(self, name: str) -> Observation:
        obs = self.observe()
        self.coverage_log.append((name, obs.coverage))
        return obs

    def reset(self) -> Observation:
        """Crumple the cloth as the paper does (seeded); returns the first observation."""
        crumple(self.sim, [self.seed])
        self.coverage_log.clear()
        self.robot_seconds = 0.0
        self.holding = False
        return self._log("start")

    # ---------------------------------------------------------------- primitives
    def _move(self, targets: dict[int, tuple[float, float, float]], speed: float) -> None:
        frames = scenes.move_grippers(self.sim, 0, targets, speed)
        self.robot_seconds += frames * self.sim.config.dt

    def _hold_at(self, half: float, y: float, z: float, speed: float = ARM_SPEED) -> None:
        left, right = self._sides
        self._move({left: (-half, y, z), right: (half, y, z)}, speed)

    def grasp(
        self, pixel: tuple[float, float], angle: float, max_width: float = MAX_WIDTH
    ) -> GraspResult:
        """Edge-coincident dual-arm grasp at (pixel, angle), lift to 0.3 m onto the grippers'
        line, stretch with the front camera up to ``max_width``, hold 10 cm above the table."""
        if self.holding:
            raise RuntimeError("grasp: the cloth is already held; place it first")
        obs = self.observe()
        g = edge_coincident_grasp(obs.mask, obs.depth, self.cams, pixel, angle)
        if not g.ok:
            return GraspResult(False, g.reason)
        left_pt, right_pt = g.points
        why = self.cell.check_grasp(left_pt, right_pt)
        if why:
            return GraspResult(False, why)
        held = [self.sim.grasp(0, k, p, radius=GRASP_RADIUS) for k, p in enumerate(g.points)]
        if min(held) == 0:
            for k in range(2):
                self.sim.release(0, k)
            return GraspResult(False, "a gripper closed on no cloth")
        self.holding = True
        self._sides = (0, 1)
        # Straight up to the lift height, then onto the grippers' line, symmetric about x = 0.
        up = {k: (*g.points[k][:2], LIFT_HEIGHT) for k in range(2)}
        self._move(up, ARM_SPEED)
        half = 0.5 * min(g.width, max_width)
        self._hold_at(half, GRIPPER_LINE_Y, LIFT_HEIGHT)
        while half < 0.5 * max_width and top_edge_sag(self.cams, self.sim) > 0.015:
            half = min(half + 0.01, 0.5 * max_width)
            self._hold_at(half, GRIPPER_LINE_Y, LIFT_HEIGHT, 0.2)
        self.sim.step(20)
        self._hold_at(half, GRIPPER_LINE_Y, HOLD_HEIGHT)
        self.half_width = half
        self._log("grasp")
        return GraspResult(True, points=g.points, width=2 * half)

    def blow(self, px: float, rz: float) -> Observation:
        """One blow step: nozzle at the paper's pose offset by ``px`` (m, [-0.1, 0.1]) and
        turned by ``rz`` (rad, [-30, 30] deg), air on for 1.5 s; the nozzle moves smoothly
        from where it was and the blower stays on until ``place``."""
        check_finite("blow px", px)
        check_finite("blow rz", rz)
        if abs(px) > BLOW_PX + 1e-12:
            raise ValueError(f"blow px = {px}: expected within [-{BLOW_PX}, {BLOW_PX}] m")
        if abs(rz) > BLOW_RZ + 1e-12:
            raise ValueError(
                f"blow rz = {rz} rad ({math.degrees(rz):.1f} deg): expected within [-30, 30] deg"
            )
        if not self.holding:
            raise RuntimeError("blow: no cloth is held; grasp first")
        why = self.cell.check_blower(px, rz)
        if why:
            raise RuntimeError(why)
        y_line = GRIPPER_LINE_Y
        first = not bool(self.sim.blower_on[0])
        self.sim.set_blower(
            0,
            on=True,
            position=(px, y_line - scenes.NOZZLE_BEHIND, scenes.NOZZLE_HEIGHT),
            yaw=rz,
            pitch=scenes.NOZZLE_PITCH,
            snap=first,
        )
        self.sim.step(BLOW_FRAMES)
        self.robot_seconds += BLOW_FRAMES * self.sim.config.dt
        return self._log("blow")

    def place(self) -> Observation:
        """Blower off; lower to 2 cm while moving 5 cm forward; release; settle."""
        if not self.holding:
            raise RuntimeError("place: no cloth is held")
        self.sim.set_blower(0, on=False)
        self._hold_at(self.half_width, GRIPPER_LINE_Y + 0.05, 0.02)
        for k in range(2):
            self.sim.release(0, k)
        self.holding = False
        for _ in range(300):
            self.sim.step()
            if self.sim.kinetic_speed(0) < 0.01:
                break
        return self._log("place")

"""The cloth-unfolding environment: a crumpled cloth in the cell, and the primitives of
DextAIRity (grasp, lift and stretch, blow, place) as functions any policy can call.

Usage::

    env = UnfoldEnv("xlarge-rect", seed=1000)
    # DextAIRity:
    obs = env.reset()                                   # crumpled; obs.rgb (256, 256, 3) ...
    res = env.grasp(pixel=(128, 120), angle=0.3)        # edge-coincident grasp, lift, stretch
    if res.ok:
        for _ in range(4):
            obs = env.blow(px=0.0, rz=0.0)              # 1.5 s of air, a new observation
        obs = env.place()
    env.fling(pixel=(128, 120), angle=0.3)              # FlingBot+ (width=...: FlingBot)
    env.check_grasp((128, 120), 0.3)                    # "" or why grasp / fling would refuse
    env.pick_place(pick=(100, 90), place=(60, 90))      # quasi-static, one arm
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

from shared.envs.cell import GRIPPER_LINE_Y, Cell
from shared.envs.grasp import edge_coincident_grasp
from shared.envs.sensing import top_edge_sag
from shared.sim import scenes
from shared.sim.catalog import ASSET_KINDS, named_asset, task_contact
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
FLING_MAX_WIDTH = 0.7
"""Widest stretch before a fling (the original code's cap)."""
FLING_SPEED = 0.6
"""FlingBot's fling speed, m/s (a UR5 allows ~1)."""
FLING_STROKE = 0.2
"""The fling's forward stroke, m (FlingBot)."""
FLING_LINE_Y = -0.1
"""The line the grippers hold the cloth on before a fling, m: the stroke ends 0.1 m either
side of the arms' bases (y = 0), where they lift highest."""
FLING_RELEASE_Z = 0.04
"""The grippers' height when they let go after a fling, m (FlingBot)."""
FLING_LAY_BACK = 0.05
"""How much farther the lay-down moves back than it lowers, m. Lowering a hanging cloth
faster than pulling it back piles the hanging part under the grippers: the original's
0.4 m back from up to 0.7 m high did, and flat large-rect cloths flung from their near edge
kept 0.59-0.74 of their area (0.92-1.0 laid back this far)."""
FLING_END_Y = -0.5
"""The lay-down ends no farther back than this, m: the cloth's near edge, which slides on a
few cm after the grippers stop, stays in the top camera's view (|y| <= 0.55 m)."""
PICK_SPEED = 0.3
"""Quasi-static pick-and-place tool speed, m/s."""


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
    """The (pixel, angle) of the line through two cloth points, anchored at the first: how a
    point-pair policy (the paper's heuristic) drives the edge-coincident grasp. (Anchoring at
    the midpoint would fall off a folded or L-shaped cloth and end the episode.)"""
    uv = cams.world_to_top_pixel(np.array([np.asarray(p, np.float64)[:2] for p in points]))
    d = uv[1] - uv[0]
    return (float(uv[0, 0]), float(uv[0, 1])), float(math.atan2(d[1], d[0]))


def width_grasp_points(cams: Cameras, obs: Observation, centre, angle: float, width: float):
    """FlingBot's grasp: the two points ``width`` m apart through the pixel ``centre`` at image
    ``angle``, read from the observation; (points, "") or (None, why not)."""
    c = cams.top_pixel_to_world(np.floor(np.asarray(centre, np.float64)))
    d = np.array([math.cos(angle), -math.sin(angle)])  # image v grows toward -y
    r = cams.config.resolution
    points = []
    for s in (-0.5, 0.5):
        xy = c + s * width * d
        uv = np.floor(cams.world_to_top_pixel(xy)).astype(int)
        if not (0 <= uv[0] < r and 0 <= uv[1] < r) or not obs.mask[uv[1], uv[0]]:
            return None, f"grasp point ({xy[0]:.3f}, {xy[1]:.3f}) is not on the cloth"
        points.append(cams.top_pixel_to_point(uv[0], uv[1], obs.depth))
    return tuple(points), ""


def blower_pose(px: float, rz: float, ahead: float = 0.3) -> npt.NDArray[np.float64]:
    """(2, 3): the nozzle's position for blow (px, rz), and the point ``ahead`` m along its jet
    (yaw turns the jet about z from +y toward -x; pitch tilts it down)."""
    nozzle = np.array([px, GRIPPER_LINE_Y - scenes.NOZZLE_BEHIND, scenes.NOZZLE_HEIGHT])
    p = scenes.NOZZLE_PITCH
    d = np.array([-math.sin(rz) * math.cos(p), math.cos(rz) * math.cos(p), math.sin(p)])
    return np.stack([nozzle, nozzle + ahead * d])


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
            [self.asset],
            self.sim_config or SimConfig(contact=task_contact(self.task)),
            self.air or AirConfig(),
            [self.seed],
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
        points, why = self.grasp_targets(pixel, angle)
        if points is None:
            return GraspResult(False, why)
        why = self._grasp_points(points)
        if why:
            return GraspResult(False, why)
        # Straight up to the lift height, then onto the grippers' line, symmetric about x = 0.
        up = {k: (*points[k][:2], LIFT_HEIGHT) for k in range(2)}
        self._move(up, ARM_SPEED)
        half = 0.5 * min(float(np.linalg.norm(points[1][:2] - points[0][:2])), max_width)
        self._hold_at(half, GRIPPER_LINE_Y, LIFT_HEIGHT)
        while half < 0.5 * max_width and top_edge_sag(self.cams, self.sim) > 0.015:
            half = min(half + 0.01, 0.5 * max_width)
            self._hold_at(half, GRIPPER_LINE_Y, LIFT_HEIGHT, 0.2)
        self.sim.step(20)
        self._hold_at(half, GRIPPER_LINE_Y, HOLD_HEIGHT)
        self.half_width = half
        self._log("grasp")
        return GraspResult(True, points=points, width=2 * half)

    def grasp_targets(
        self,
        pixel: tuple[float, float],
        angle: float,
        width: float | None = None,
        obs: Observation | None = None,
    ) -> tuple[tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]] | None, str]:
        """The two world points ``grasp(pixel, angle)`` (``width`` None: edge-coincident) or
        ``fling(pixel, angle, width)`` would close the grippers on, read from ``obs`` (default:
        a fresh observation); (points, "") or (None, why there are none). Nothing moves."""
        obs = self.observe() if obs is None else obs
        if width is None:
            g = edge_coincident_grasp(obs.mask, obs.depth, self.cams, pixel, angle)
            return (g.points, "") if g.ok else (None, g.reason)
        check_finite("fling width", width)
        if not 0.1 <= width <= 1.2:
            raise ValueError(f"fling width = {width} m: expected within [0.1, 1.2]")
        check_finite("pixel", pixel)
        check_finite("angle", angle)
        return width_grasp_points(self.cams, obs, pixel, angle, width)

    def check_grasp(
        self,
        pixel: tuple[float, float],
        angle: float,
        width: float | None = None,
        obs: Observation | None = None,
    ) -> str:
        """Why ``grasp(pixel, angle)`` / ``fling(pixel, angle, width)`` would be refused before
        anything moves (no grasp points, or one the arms cannot reach: the checks those
        primitives run); "" if the grippers would close. Nothing moves."""
        points, why = self.grasp_targets(pixel, angle, width, obs)
        return why if points is None else self._reach(points)

    @staticmethod
    def _left_right(points):
        """The grasp points as (left arm's, right arm's): the left arm takes the smaller x."""
        return tuple(sorted(points, key=lambda p: float(p[0])))

    def _reach(self, points: tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]) -> str:
        """The cell's reach check of a dual-arm grasp; "" or why not."""
        return self.cell.check_grasp(*self._left_right(points))

    def _grasp_points(self, points: tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]) -> str:
        """Close both grippers on these points (left = smaller x); "" or why not."""
        why = self._reach(points)
        if why:
            return why
        a, b = self._left_right(points)
        held = [self.sim.grasp(0, k, p, radius=GRASP_RADIUS) for k, p in enumerate((a, b))]
        if min(held) == 0:
            for k in range(2):
                self.sim.release(0, k)
            return "a gripper closed on no cloth"
        self.holding = True
        self._sides = (0, 1)
        return ""

    def fling(
        self, pixel: tuple[float, float], angle: float, width: float | None = None
    ) -> GraspResult:
        """FlingBot's primitive: a dual-arm grasp with an explicit ``width`` (m, FlingBot's
        center / angle / width) or edge-coincident when ``width`` is None (FlingBot+); lift to
        0.3 m, stretch up to 0.7 m, lift until the cloth clears the table (or as high as the
        arms reach), fling 0.2 m forward at 0.6 m/s, lay down: back and down to 4 cm at
        0.6 m/s, moving back 5 cm more than it lowers; release."""
        if self.holding:
            raise RuntimeError("fling: the cloth is already held; place it first")
        points, why = self.grasp_targets(pixel, angle, width)
        if points is None:
            return GraspResult(False, why)
        why = self._grasp_points(points)
        if why:
            return GraspResult(False, why)
        gp = [self.sim.gripper_position(0, k) for k in range(2)]
        self._move({k: (*gp[k][:2], LIFT_HEIGHT) for k in range(2)}, ARM_SPEED)
        span = float(np.linalg.norm(gp[1][:2] - gp[0][:2]))
        half = 0.5 * min(span, FLING_MAX_WIDTH)
        self._hold_at(half, FLING_LINE_Y, LIFT_HEIGHT)
        while half < 0.5 * FLING_MAX_WIDTH and top_edge_sag(self.cams, self.sim) > 0.015:
            half = min(half + 0.01, 0.5 * FLING_MAX_WIDTH)
            self._hold_at(half, FLING_LINE_Y, LIFT_HEIGHT, 0.2)
        # Lift until the lowest point clears the table (as high as the arms reach).
        z = LIFT_HEIGHT
        while float(self.sim.positions(0)[:, 2].min()) < 0.02 and z < 0.7:
            if self.cell.check_hold(half, z + 0.05, FLING_LINE_Y + FLING_STROKE):
                break
            z += 0.05
            self._hold_at(half, FLING_LINE_Y, z)
        y_front = FLING_LINE_Y + FLING_STROKE
        self._hold_at(half, y_front, z, FLING_SPEED)
        # Lay down: back farther than down, so the hanging part is laid out in front of the
        # grippers as they pull its edge back (as far as the arms reach; at least FlingBot's 0.4 m).
        y_end = max(y_front - (z - FLING_RELEASE_Z) - FLING_LAY_BACK, FLING_END_Y)
        while y_end < FLING_LINE_Y - FLING_STROKE and self.cell.check_hold(
            half, FLING_RELEASE_Z, y_end
        ):
            y_end += 0.05
        self._hold_at(half, y_end, FLING_RELEASE_Z, FLING_SPEED)
        for k in range(2):
            self.sim.release(0, k)
        self.holding = False
        self._settle()
        self._log("fling")
        return GraspResult(True, points=points, width=2 * half)

    def pick_place(self, pick: tuple[float, float], place: tuple[float, float]) -> GraspResult:
        """Quasi-static single-arm pick and place between two top-down pixels: pick, lift
        10 cm, carry, lower to 2 cm, release, settle."""
        if self.holding:
            raise RuntimeError("pick_place: the cloth is already held; place it first")
        check_finite("pick pixel", pick)
        check_finite("place pixel", place)
        obs = self.observe()
        r = self.cams.config.resolution
        u, v = (int(math.floor(a)) for a in pick)
        pu, pv = (int(math.floor(a)) for a in place)
        for name, (a, b) in (("pick", (u, v)), ("place", (pu, pv))):
            if not (0 <= a < r and 0 <= b < r):
                raise ValueError(f"{name} pixel = ({a}, {b}): expected inside the {r} x {r} image")
        if not obs.mask[v, u]:
            return GraspResult(False, f"pick pixel ({u}, {v}) is not on the cloth")
        p_from = self.cams.top_pixel_to_point(u, v, obs.depth)
        to = self.cams.top_pixel_to_world([pu, pv])
        p_to = np.array([to[0], to[1], 0.02])
        xy, z = p_from[:2], p_from[2]
        why = self.cell.check_pick(p_from) or self.cell.check_pick(p_to)
        if why:
            return GraspResult(False, why)
        if self.sim.grasp(0, 0, p_from, radius=GRASP_RADIUS) == 0:
            self.sim.release(0, 0)
            return GraspResult(False, "the gripper closed on no cloth")
        lift = max(z + 0.1, 0.1)
        self._move({0: (xy[0], xy[1], lift)}, PICK_SPEED)
        self._move({0: (to[0], to[1], lift)}, PICK_SPEED)
        self._move({0: (to[0], to[1], 0.02)}, PICK_SPEED)
        self.sim.release(0, 0)
        self._settle()
        self._log("pick-place")
        return GraspResult(True, points=(p_from, p_to))

    def _settle(self, max_frames: int = 300) -> None:
        for _ in range(max_frames):
            self.sim.step()
            if self.sim.kinetic_speed(0) < 0.01:
                break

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
        first = not bool(self.sim.blower_on[0])
        self.sim.set_blower(
            0,
            on=True,
            position=tuple(blower_pose(px, rz)[0]),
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
        self._settle()
        return self._log("place")

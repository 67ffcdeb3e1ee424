"""The simulated cloth-unfolding cell: a crumpled cloth, the three arms, and DextAIRity's
primitives (grasp, lift and stretch, blow, place; FlingBot's fling; pick-and-place) behind the
environment contract (``shared.envs.contract``).

Usage::

    with UnfoldEnv(EnvConfig(task="xlarge-rect")) as env:
        obs = env.reset(seed=1_000_000)                 # crumpled; obs.rgb (256, 256, 3) ...
        out = env.step(Grasp(pixel=(128, 120), angle=0.3))   # edge-coincident grasp, lift, stretch
        if out.ok:
            for _ in range(4):
                out = env.step(Blow(px=0.0, rz=0.0))    # 1.5 s of air, a new observation
            out = env.step(Place())
        env.check(Fling((128, 120), 0.3))               # None, or why it would be refused
        print(env.coverage_log)                         # coverage after every primitive

One environment serves many episodes: ``reset(seed)`` draws the cloth (size, fabric, colour)
and its crumpling from the seed, so an episode is reproducible from its seed; the arms'
kinematic models are built once. An unreachable or impossible action is refused with the
reason and nothing moves; an action outside its bounds (or NaN) raises ValueError naming the
value. ``StepResult.seconds`` is how long the primitive would take on the real arms (tool
speed <= 1 m/s, blow steps 1.5 s). ``on_frame`` (a viewer's hook, e.g. the demo's film) is
called after every physics frame.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import replace

import numpy as np
import numpy.typing as npt

from shared.envs.cell import GRIPPER_LINE_Y, Cell
from shared.envs.config import EnvConfig
from shared.envs.contract import (
    Action,
    ActionSpec,
    ArraySpec,
    Blow,
    Environment,
    Fling,
    Grasp,
    Observation,
    ObservationSpec,
    PickPlace,
    Place,
    StepResult,
    kind_of,
)
from shared.envs.grasp import edge_coincident_grasp
from shared.envs.sensing import STRAIGHT, top_edge_sag
from shared.sim import scenes
from shared.sim.catalog import named_asset
from shared.sim.cloth import ClothAsset, ClothSim
from shared.sim.config import AirConfig, CoverageConfig, SimConfig
from shared.sim.coverage import CoverageMeter, coverage_from_mask
from shared.sim.crumple import crumple
from shared.sim.render import Cameras
from shared.validation import ConfigError

LIFT_HEIGHT = 0.30
HOLD_HEIGHT = 0.10
MAX_WIDTH = 1.0
"""Widest stretch before blowing (the original code's cap)."""
ARM_SPEED = 0.5
"""Tool speed of lifts and carries, m/s (the original: 0.5; a UR5 allows ~1)."""
BLOW_FRAMES = 150
"""One blow step: 150 physics steps of 10 ms (the paper)."""
BLOW_PX = 0.1
"""The blow's |p_x| bound, m (the paper)."""
BLOW_RZ = math.radians(30.0)
"""The blow's |r_z| bound, rad (the paper)."""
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
SETTLED = 0.01
"""A released cloth is at rest when its fastest particle is slower than this, m/s."""
SETTLE_FRAMES = 300
"""The most frames a released cloth is given to come to rest (``dextairity bench settle``
counts how many settles run that long)."""
MESH_CHECK = CoverageConfig(cell=0.002)
"""The grid of ``mesh_coverage``, the check of the image-based coverage."""

Points = tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]


def grasp_action(cams: Cameras, points: tuple[npt.ArrayLike, npt.ArrayLike]) -> Grasp:
    """The grasp through two cloth points, anchored at the first: how a point-pair policy (the
    paper's heuristic) drives the edge-coincident grasp. (Anchoring at the midpoint would fall
    off a folded or L-shaped cloth and end the episode.)"""
    uv = cams.world_to_top_pixel(np.array([np.asarray(p, np.float64)[:2] for p in points]))
    d = uv[1] - uv[0]
    return Grasp((float(uv[0, 0]), float(uv[0, 1])), float(math.atan2(d[1], d[0])))


def _width_grasp_ends(
    cams: Cameras, c: npt.NDArray[np.float64], angle: float, width: float
) -> list[tuple[npt.NDArray[np.float64], npt.NDArray[np.int_]]]:
    """The two ends ``width`` m apart through the world centres ``c`` ((..., 2)) at image
    ``angle``: [(world xy, top pixel uv)] for each end; the one arithmetic of FlingBot's grasp."""
    d = np.array([math.cos(angle), -math.sin(angle)])  # image v grows toward -y
    ends = []
    for s in (-0.5, 0.5):
        xy = c + s * width * d
        ends.append((xy, np.floor(cams.world_to_top_pixel(xy)).astype(int)))
    return ends


def width_grasp_points(
    cams: Cameras, obs: Observation, centre, angle: float, width: float
) -> tuple[Points | None, str]:
    """FlingBot's grasp: the two points ``width`` m apart through the pixel ``centre`` at image
    ``angle``, read from the observation; (points, "") or (None, why not)."""
    c = cams.top_pixel_to_world(np.floor(np.asarray(centre, np.float64)))
    r = cams.config.resolution
    points = []
    for xy, uv in _width_grasp_ends(cams, c, angle, width):
        if not (0 <= uv[0] < r and 0 <= uv[1] < r) or not obs.mask[uv[1], uv[0]]:
            return None, f"grasp point ({xy[0]:.3f}, {xy[1]:.3f}) is not on the cloth"
        points.append(cams.top_pixel_to_point(uv[0], uv[1], obs.depth))
    return (points[0], points[1]), ""


def width_grasps_on_cloth(
    cams: Cameras,
    mask: npt.NDArray[np.bool_],
    centres: npt.NDArray[np.float64],
    angles: npt.ArrayLike,
    widths: tuple[float, ...],
) -> npt.NDArray[np.bool_]:
    """(R, S, ...) whether ``width_grasp_points`` finds both points on the cloth ``mask`` for
    every angle, width and centre (``centres``: (..., 2) pixels), with its own arithmetic
    (``_width_grasp_ends``), so exactly where it would (a decoder can skip what would fail)."""
    c = cams.top_pixel_to_world(np.floor(np.asarray(centres, np.float64)))
    r = cams.config.resolution
    out = np.ones((len(angles), len(widths), *c.shape[:-1]), bool)
    for k, a in enumerate(angles):
        for j, w in enumerate(widths):
            for _, uv in _width_grasp_ends(cams, c, float(a), w):
                u, v = uv[..., 0], uv[..., 1]
                inside = (u >= 0) & (u < r) & (v >= 0) & (v < r)
                out[k, j] &= inside & mask[np.clip(v, 0, r - 1), np.clip(u, 0, r - 1)]
    return out


def blower_pose(px: float, rz: float, ahead: float = 0.3) -> npt.NDArray[np.float64]:
    """(2, 3): the nozzle's position for blow (px, rz), and the point ``ahead`` m along its jet
    (yaw turns the jet about z from +y toward -x; pitch tilts it down)."""
    nozzle = np.array([px, GRIPPER_LINE_Y - scenes.NOZZLE_BEHIND, scenes.NOZZLE_HEIGHT])
    p = scenes.NOZZLE_PITCH
    d = np.array([-math.sin(rz) * math.cos(p), math.cos(rz) * math.cos(p), math.sin(p)])
    return np.stack([nozzle, nozzle + ahead * d])


class UnfoldEnv(Environment):
    """The simulated cell (see the module docstring)."""

    def __init__(
        self,
        config: EnvConfig | None = None,
        cell: Cell | None = None,
        on_frame: Callable[[], None] | None = None,
    ) -> None:
        self.config = config or EnvConfig()
        if self.config.is_bag:
            raise ConfigError(
                f"task = {self.config.task!r} is a bag: the unfolding cell has cloths (bags: "
                "`dextairity eval --task bag-...`, `dextairity launch --task bag-... --stage bag`)"
            )
        self.cams = Cameras()
        self.cell = cell or Cell()
        self.on_frame = on_frame
        self.sim: ClothSim | None = None
        self.asset: ClothAsset | None = None
        self.seed: int | None = None
        self.coverage_log: list[tuple[str, float]] = []
        self.robot_seconds = 0.0
        self._holding = False
        self.half_width = 0.0
        self._obs: tuple[int, Observation] | None = None
        self._closed = False
        r = self.cams.config.resolution
        self._obs_spec = ObservationSpec(
            ArraySpec((r, r, 3), np.uint8), ArraySpec((r, r), np.float32), ArraySpec((r, r), bool)
        )
        self._act_spec = ActionSpec((r, r), BLOW_PX, BLOW_RZ)

    # ---------------------------------------------------------------- the contract
    @property
    def task(self) -> str:
        return self.config.task

    @property
    def camera(self) -> Cameras:
        return self.cams

    @property
    def holding(self) -> bool:
        return self._holding

    def observation_spec(self) -> ObservationSpec:
        return self._obs_spec

    def action_spec(self) -> ActionSpec:
        return self._act_spec

    def reset(self, seed: int, crumpled: bool = True) -> Observation:
        """A new cloth drawn from ``seed``, crumpled as the paper does (seeded); with
        ``crumpled`` False it lies flat as built (for set-ups of the simulator's own: tests
        move it with ``sim.set_positions``)."""
        if self._closed:
            raise RuntimeError("reset: the environment is closed")
        cfg = self.config
        self.seed = int(seed)
        self.asset = named_asset(cfg.task, self.seed, cfg.resolution, cfg.spacing)
        air = AirConfig() if cfg.thrust is None else AirConfig(thrust_n=cfg.thrust)
        sim_cfg = SimConfig(contact=cfg.contact, grip=cfg.grip)
        if cfg.bending is not None:
            sim_cfg = replace(sim_cfg, bending_rigidity=cfg.bending)
        self.sim = ClothSim([self.asset], sim_cfg, air, [self.seed])
        self._obs = None
        if crumpled:
            crumple(self.sim, [self.seed])
        self.coverage_log.clear()
        self.robot_seconds = 0.0
        self._holding = False
        self.half_width = 0.0
        return self._log("start")

    def observe(self) -> Observation:
        """The top camera now (rendered once per state)."""
        sim = self._sim()
        frame = sim.revision
        if self._obs is not None and self._obs[0] == frame:
            return self._obs[1]
        x, tri = sim.positions(0), sim.triangles(0)
        view = self.cams.top(x, tri, self.asset.color)
        cov = coverage_from_mask(self.cams.table(x, tri), self.cams.table_cell**2, self.flat_area)
        obs = Observation(view.rgb, view.depth, view.mask, cov)
        self._obs = (frame, obs)
        return obs

    @property
    def flat_area(self) -> float:
        return self.asset.flat_area if self.asset is not None else 0.0

    def mesh_coverage(self) -> float:
        """The coverage measured from the mesh on a 2 mm grid: a check of the camera's."""
        sim = self._sim()
        return CoverageMeter(MESH_CHECK).coverage(
            sim.positions(0), sim.triangles(0), self.flat_area
        )

    def check(self, action: Action) -> str | None:
        self._act_spec.validate(action)
        self._sim()
        why = self._refusal(action)
        return why or None

    def step(self, action: Action) -> StepResult:
        self._act_spec.validate(action)
        self._sim()
        before = self.robot_seconds
        why = self._refusal(action)
        if why:
            return StepResult(self.observe(), refused=why, flat_area=self.flat_area)
        kind = kind_of(action)
        executed: dict = {}
        if isinstance(action, Grasp):
            executed = self._grasp(action)
        elif isinstance(action, Fling):
            executed = self._fling(action)
        elif isinstance(action, Blow):
            executed = self._blow(action)
        elif isinstance(action, Place):
            self._place()
        else:
            executed = self._pick_place(action)
        if "missed" in executed:  # the grippers opened again: nothing moved
            return StepResult(self.observe(), refused=executed["missed"], flat_area=self.flat_area)
        obs = self._log(kind)
        return StepResult(
            obs,
            executed=executed,
            coverage=obs.coverage,
            flat_area=self.flat_area,
            seconds=self.robot_seconds - before,
        )

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self.cell.close()
            self.sim = None

    # ---------------------------------------------------------------- checks
    def _sim(self) -> ClothSim:
        if self.sim is None:
            raise RuntimeError(
                "the environment is closed" if self._closed else "no cloth yet: call reset(seed)"
            )
        return self.sim

    def _refusal(self, action: Action) -> str:
        """Why ``action`` cannot be executed now ("" if it can)."""
        if isinstance(action, Grasp | Fling | PickPlace) and self._holding:
            return f"{kind_of(action)}: the cloth is already held; place it first"
        if isinstance(action, Blow | Place) and not self._holding:
            return f"{kind_of(action)}: no cloth is held; grasp first"
        if isinstance(action, Grasp | Fling):
            width = action.width if isinstance(action, Fling) else None
            points, why = self.grasp_targets(action.pixel, action.angle, width)
            return why if points is None else self._reach(points)
        if isinstance(action, Blow):
            return self.cell.check_blower(action.px, action.rz)
        if isinstance(action, PickPlace):
            pts, why = self._pick_points(action)
            if pts is None:
                return why
            return self.cell.check_pick(pts[0]) or self.cell.check_pick(pts[1])
        return ""

    def grasp_targets(
        self, pixel: tuple[float, float], angle: float, width: float | None = None
    ) -> tuple[Points | None, str]:
        """The two world points a grasp (``width`` None: edge-coincident) or FlingBot's fling
        (``width`` m apart) at (pixel, angle) would close the grippers on, read from the top
        camera now; (points, "") or (None, why there are none). Nothing moves."""
        obs = self.observe()
        if width is None:
            g = edge_coincident_grasp(obs.mask, obs.depth, self.cams, pixel, angle)
            return (g.points, "") if g.ok else (None, g.reason)
        return width_grasp_points(self.cams, obs, pixel, angle, width)

    def _pick_points(self, action: PickPlace) -> tuple[Points | None, str]:
        obs = self.observe()
        u, v = (int(math.floor(a)) for a in action.pick)
        pu, pv = (int(math.floor(a)) for a in action.place)
        if not obs.mask[v, u]:
            return None, f"pick pixel ({u}, {v}) is not on the cloth"
        p_from = self.cams.top_pixel_to_point(u, v, obs.depth)
        to = self.cams.top_pixel_to_world([pu, pv])
        return (p_from, np.array([to[0], to[1], 0.02])), ""

    @staticmethod
    def _left_right(points: Points) -> Points:
        """The grasp points as (left arm's, right arm's): the left arm takes the smaller x."""
        a, b = sorted(points, key=lambda p: float(p[0]))
        return a, b

    def _reach(self, points: Points) -> str:
        """The cell's reach check of a dual-arm grasp; "" or why not."""
        return self.cell.check_grasp(*self._left_right(points))

    # ---------------------------------------------------------------- motion
    def _frames(self, n: int) -> None:
        if self.on_frame is None:
            self.sim.step(n)
            return
        for _ in range(n):
            self.sim.step()
            self.on_frame()

    def _move(self, targets: dict[int, tuple[float, float, float]], speed: float) -> None:
        frames = scenes.move_grippers(self.sim, 0, targets, speed, self.on_frame)
        self.robot_seconds += frames * self.sim.config.dt

    def _hold_at(self, half: float, y: float, z: float, speed: float = ARM_SPEED) -> None:
        self._move({0: (-half, y, z), 1: (half, y, z)}, speed)

    def _sag(self) -> float:
        sim = self.sim
        front = self.cams.front(sim.positions(0), sim.triangles(0), self.asset.color)
        grips = [sim.gripper_position(0, g) for g in range(2)]
        return top_edge_sag(front.mask, grips, self.cams.config.side_extent)

    def _close_grippers(self, points: Points) -> str:
        """Close both grippers on these points (left = smaller x); "" or why not."""
        a, b = self._left_right(points)
        held = [self.sim.grasp(0, k, p, radius=GRASP_RADIUS) for k, p in enumerate((a, b))]
        if min(held) == 0:
            for k in range(2):
                self.sim.release(0, k)
            return "a gripper closed on no cloth"
        return ""

    def _stretch(self, half: float, y: float, max_width: float) -> float:
        """Widen 1 cm a side at a time until the front camera sees the top edge straight."""
        while half < 0.5 * max_width and self._sag() > STRAIGHT:
            half = min(half + 0.01, 0.5 * max_width)
            self._hold_at(half, y, LIFT_HEIGHT, 0.2)
        return half

    def _grasp(self, action: Grasp) -> dict:
        """Edge-coincident dual-arm grasp, lift to 0.3 m onto the grippers' line, stretch with
        the front camera up to MAX_WIDTH, hold 10 cm above the table."""
        points, _ = self.grasp_targets(action.pixel, action.angle)
        why = self._close_grippers(points)
        if why:
            return {"missed": why}
        # Straight up to the lift height, then onto the grippers' line, symmetric about x = 0.
        self._move({k: (*points[k][:2], LIFT_HEIGHT) for k in range(2)}, ARM_SPEED)
        half = 0.5 * min(float(np.linalg.norm(points[1][:2] - points[0][:2])), MAX_WIDTH)
        self._hold_at(half, GRIPPER_LINE_Y, LIFT_HEIGHT)
        half = self._stretch(half, GRIPPER_LINE_Y, MAX_WIDTH)
        self._frames(20)
        self._hold_at(half, GRIPPER_LINE_Y, HOLD_HEIGHT)
        self.half_width = half
        self._holding = True
        return {"points": points, "width": 2 * half}

    def _fling(self, action: Fling) -> dict:
        """FlingBot's primitive: a dual-arm grasp (edge-coincident, or FlingBot's with an
        explicit width); lift to 0.3 m, stretch up to 0.7 m, lift until the cloth clears the
        table (or as high as the arms reach), fling 0.2 m forward at 0.6 m/s, lay down: back
        and down to 4 cm at 0.6 m/s, moving back 5 cm more than it lowers; release."""
        points, _ = self.grasp_targets(action.pixel, action.angle, action.width)
        why = self._close_grippers(points)
        if why:
            return {"missed": why}
        gp = [self.sim.gripper_position(0, k) for k in range(2)]
        self._move({k: (*gp[k][:2], LIFT_HEIGHT) for k in range(2)}, ARM_SPEED)
        span = float(np.linalg.norm(gp[1][:2] - gp[0][:2]))
        half = 0.5 * min(span, FLING_MAX_WIDTH)
        self._hold_at(half, FLING_LINE_Y, LIFT_HEIGHT)
        half = self._stretch(half, FLING_LINE_Y, FLING_MAX_WIDTH)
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
        self._settle()
        return {"points": points, "width": 2 * half}

    def _pick_place(self, action: PickPlace) -> dict:
        """Quasi-static single-arm pick and place: pick, lift 10 cm, carry, lower to 2 cm,
        release, settle."""
        (p_from, p_to), _ = self._pick_points(action)
        xy, z = p_from[:2], p_from[2]
        if self.sim.grasp(0, 0, p_from, radius=GRASP_RADIUS) == 0:
            self.sim.release(0, 0)
            return {"missed": "the gripper closed on no cloth"}
        lift = max(z + 0.1, 0.1)
        self._move({0: (xy[0], xy[1], lift)}, PICK_SPEED)
        self._move({0: (p_to[0], p_to[1], lift)}, PICK_SPEED)
        self._move({0: (p_to[0], p_to[1], 0.02)}, PICK_SPEED)
        self.sim.release(0, 0)
        self._settle()
        return {"points": (p_from, p_to)}

    def _settle(self, max_frames: int = SETTLE_FRAMES) -> None:
        """Let the released cloth come to rest: until its fastest particle is slower than
        SETTLED m/s, at most ``max_frames``."""
        if self.on_frame is None:
            self.sim.settle(max_frames, SETTLED)
            return
        for _ in range(max_frames):
            self._frames(1)
            if self.sim.kinetic_speed(0) < SETTLED:
                break

    def _blow(self, action: Blow) -> dict:
        """One blow step: nozzle at the paper's pose offset by ``px`` and turned by ``rz``, air
        on for 1.5 s; the nozzle moves smoothly from where it was and the blower stays on until
        ``Place``."""
        first = not bool(self.sim.blower_on[0])
        pose = blower_pose(action.px, action.rz)
        self.sim.set_blower(
            0,
            on=True,
            position=tuple(pose[0]),
            yaw=action.rz,
            pitch=scenes.NOZZLE_PITCH,
            snap=first,
        )
        self._frames(BLOW_FRAMES)
        self.robot_seconds += BLOW_FRAMES * self.sim.config.dt
        return {"pose": pose}

    def _place(self) -> None:
        """Blower off; lower to 2 cm while moving 5 cm forward; release; settle."""
        self.sim.set_blower(0, on=False)
        self._hold_at(self.half_width, GRIPPER_LINE_Y + 0.05, 0.02)
        for k in range(2):
            self.sim.release(0, k)
        self._holding = False
        self._settle()

    def _log(self, name: str) -> Observation:
        obs = self.observe()
        self.coverage_log.append((name, obs.coverage))
        return obs

"""The real cell's bag task behind the environment contract: the same actions as the
simulator's ``shared.envs.bag.BagEnv`` (``BagBlow``, ``Shake``), the same observation (the
top depth camera's height map of the bag on the simulator's grid) and the same reward (the
side camera's bag area over the bag's open threshold), so the bag network pre-trained in
simulation runs here unchanged and the bridge's episodes fine-tune it.

Usage::

    env = RobotBagCell(cell, supervisor, top_camera, side_camera, "bag-train",
                       operator=ask_at_the_terminal)
    env.capture_background()
    obs = env.reset(seed)             # the arms take the seed's grip; the operator hangs the bag
    out = env.step(BagBlow(-0.35, 0.85, -0.7)); out.executed["area"], env.threshold

The bag frame (``shared.sim.bag``'s, its origin at the cell file's ``[bag] origin``, the
cell's axes): the mouth's corners on a line along x, the blower on the -y side.

- reset: the pump off and the blower home; the grippers open (a bag still held drops) and go
  to the seed's grip (``GraspPose.draw``, as the simulator draws it: the mouth's centre in the
  0.2 x 0.14 m box, the spacing in [l - 0.05, l], the tilt 0-30 deg), each tool pointing
  along x at its mouth corner, tilted with the mouth. With no bag hung the top camera's depth
  and the side camera's image are kept as the backgrounds (the arms at the grip drop out of
  both; a bag still held from the last episode is let go first and the operator asked to
  take it away); the operator hangs the closed bag between the open fingers (Enter); the
  grippers close; after ``[bag] hang_s`` the side camera's area is the start area. A grip
  the arms cannot reach stops the run naming ``[bag] origin`` (the cell file's geometry
  does not hold the paper's grasp box).
- BagBlow (p_y, p_z, r_x): the nozzle to (0, p_y, p_z) of the bag frame pitched by r_x (the
  pump off while it moves), the pump on, ``BLOW_ON_S`` of air, then still blowing the side
  camera's area at ``FPS`` for ``MEASURE_S`` (every frame kept in the camera log, labelled
  ``measure``); their mean is the blow's area; the pump off and the blower home (out of the
  top camera's view, as the simulator's unrendered nozzle is). A pose the blower cannot reach
  (the supervisor's limits, or no joint solution for the nozzle's position and pitch) is
  refused before anything moves; the bag policy then takes its next best candidate
  (``shared.policies.bag``).
- Shake: the paper's baseline, as the simulator does it: both grippers rock the bag along y by
  +-``SHAKE_AMPLITUDE`` for ``SHAKE_S * SHAKE_HZ`` cycles (blocking moves: slower than the
  simulator's 1 Hz at the cell's move speed), the side camera read after every swing; the
  largest area counts.

Recovery, homing, operator records, camera logs and interruptions are the cloth cell's
(``env.RobotCell``).
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict
from typing import Any

import numpy as np
import numpy.typing as npt

from services.robot_bridge.devices import Camera, OutOfLimits
from services.robot_bridge.env import Attend, Operator, RobotCell
from services.robot_bridge.vision import BagTopView, SideView
from shared.envs.bag import (
    BLOW_ON_S,
    FPS,
    MEASURE_S,
    SHAKE_AMPLITUDE,
    SHAKE_HZ,
    SHAKE_S,
    TOP_VIEW,
    bag_action_spec,
)
from shared.envs.cell import nozzle_rotation
from shared.envs.contract import (
    Action,
    ArraySpec,
    BagBlow,
    Observation,
    ObservationSpec,
    kind_of,
)
from shared.sim.bag import BAGS, BLOW_BOX, GraspPose, bag_spec
from shared.validation import ConfigError


def grip_rotations(tilt: float) -> dict[str, npt.NDArray[np.float64]]:
    """Each gripper's tool axes (3 x 3, cell frame) at a bag grip: the left one's z (its
    approach) along +x, the right one's along -x, their y along the cell's y (the fingers
    close across the two panels), turned about x by the mouth's ``tilt`` as the simulator
    turns the bag (``shared.sim.bag.BagScene._hang``)."""
    c, s = math.cos(tilt), math.sin(tilt)
    tilt_m = np.array([[1.0, 0.0, 0.0], [0.0, c, s], [0.0, -s, c]])
    left = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])
    right = np.array([[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]])
    return {"left": tilt_m @ left, "right": tilt_m @ right}


class RobotBagCell(RobotCell):
    def __init__(
        self,
        cell,
        supervisor,
        top: Camera,
        side: Camera,
        bag: str,
        operator: Operator,
        sleep=time.sleep,
        attend: Attend | None = None,
        cameras: dict[str, Camera] | None = None,
        record_to=None,
        colour_threshold: float = 40.0,
    ) -> None:
        if bag not in BAGS:
            raise ConfigError(f"bag = {bag!r}: expected one of {list(BAGS)} (its simulated twin "
                              "gives the size its grips are drawn for)")  # fmt: skip
        if bag not in cell.bags:
            raise ConfigError(f"bag = {bag!r}: the cell file {cell.path} lists bags "
                              f"{sorted(cell.bags)} ([bags] NAME = its open threshold, m^2 "
                              "of side-camera area)")  # fmt: skip
        for name in ("top", "side"):
            if name not in cell.cameras:
                raise ConfigError(f"cell file {cell.path}: cameras.{name}: missing: the bag "
                                  "task reads the top camera's depth and the side camera's "
                                  "bag area")  # fmt: skip
        self._base_init(cell, supervisor, top, operator, sleep, attend,
                        {**(cameras or {}), "side": side}, record_to)  # fmt: skip
        self.spec = bag_spec(bag)
        self.side = side
        self.origin = np.asarray(cell.bag.origin, np.float64)
        self.top_view = BagTopView(cell.cameras["top"], self.origin)
        self.side_view = SideView(cell.cameras["side"], self.origin, colour_threshold)
        self._check_blow_zone()
        self.pose: GraspPose | None = None
        self._last_side: npt.NDArray[np.uint8] | None = None
        self.area = 0.0
        """The side camera's last measured bag area, m^2."""
        r = TOP_VIEW.resolution
        self._obs_spec = ObservationSpec(
            ArraySpec((r, r, 3), np.uint8), ArraySpec((r, r), np.float32),
            ArraySpec((r, r), np.bool_), coverage=(0.0, 4.0),
        )  # fmt: skip
        self._act_spec = bag_action_spec()

    def _check_blow_zone(self) -> None:
        """The pump's blow zone must hold every nozzle position of the bag's blow box."""
        (y0, y1), (z0, z1), _ = BLOW_BOX
        lo = self.origin + (0.0, y0, z0)
        hi = self.origin + (0.0, y1, z1)
        z_lo, z_hi = np.asarray(self.cell.pump.zone_min), np.asarray(self.cell.pump.zone_max)
        if np.any(lo < z_lo) or np.any(hi > z_hi):
            raise ConfigError(f"cell file {self.cell.path}: pump.zone_min / zone_max = "
                              f"{list(z_lo)} / {list(z_hi)}: expected a blow zone holding the "
                              f"bag's blow box, {lo.round(3).tolist()} to "
                              f"{hi.round(3).tolist()} (the bag frame's p_y, p_z at "
                              f"[bag] origin {self.origin.tolist()})")  # fmt: skip

    # ---------------------------------------------------------------- the contract
    @property
    def task(self) -> str:
        return self.spec.name

    @property
    def camera(self):
        return self.top_view.cams

    @property
    def threshold(self) -> float:
        """The bag's open threshold, m^2 of side-camera area (the cell file's [bags])."""
        return self.cell.bags[self.spec.name]

    @property
    def grip(self) -> dict[str, float]:
        if self.pose is None:
            raise RuntimeError("RobotBagCell: reset(seed) first")
        return asdict(self.pose)

    def capture_background(self) -> None:
        """Every arm home (the backgrounds are taken at each episode's grip, before the bag
        is hung)."""
        self._home(["blower", "left", "right"])

    def reset(self, seed: int) -> Observation:
        """The seed's grip, the backgrounds, the operator hangs the closed bag (see the module
        docstring)."""
        self._live()
        recovered = self._recover() if self.fault else ""
        if self._blowing or self.sup.pump_running():
            self.sup.set_pump(False)
            self._blowing = False
        self._home(["blower"])
        held = self._holding
        for g in ("left", "right"):
            self.sup.gripper(g, "open")
        self._holding = False
        if held:  # the last bag, let go: out of the cameras' view before the backgrounds
            self.attend("the bag is let go: take it out of the cell, then confirm")
        self.pose = GraspPose.draw(self.spec, np.random.default_rng(int(seed)))
        try:
            self._to_grip(self.pose)
        except OutOfLimits as e:
            raise ConfigError(f"the grip of seed {seed} ({self.pose}) is out of this cell's "
                              f"reach: {e}; move [bag] origin (or the arms' bases) so the "
                              "grasp box is reachable") from e  # fmt: skip
        top = self.top.frame()
        self.top_view.set_background(top.rgb, top.depth)
        self.side_view.set_background(self.side.frame().rgb)
        self._ask_operator(seed, recovered)
        for g in ("left", "right"):
            self.sup.gripper(g, "close")
        self._holding = True
        self._sleep(self.cell.bag.hang_s)
        self.area = self._side_area("reset")
        return self._read("reset")

    def _home_axes(self, name: str):
        """The grippers wait at home with their tools along x, as they hold a bag (a UR's
        linear move turning the wrist from down to level and back is where its inverse
        kinematics fails)."""
        return grip_rotations(0.0)[name] if name in ("left", "right") else super()._home_axes(name)

    def _to_grip(self, pose: GraspPose) -> None:
        half = 0.5 * pose.spacing
        rots = grip_rotations(pose.tilt)
        targets = {n: [self.origin + (sx * half, pose.y, pose.z)]
                   for n, sx in (("left", -1.0), ("right", 1.0))}  # fmt: skip
        self.sup.move_together(targets, *self._motion, orientations=rots)

    def observe(self) -> Observation:
        return self._read("observe")

    def _read(self, label: str) -> Observation:
        """The top camera's height map; every camera but the side one (its frames are kept as
        they are measured) into the camera log."""
        top = self.top.frame()
        if self.camera_log is not None:
            t = time.time_ns()
            for name, cam in self.cameras.items():
                if name == "side":
                    continue
                fr = top if name == "top" else cam.frame()
                self.camera_log.frame(name, fr.rgb, fr.depth, t, label)
        return self.top_view.observe(top.rgb, top.depth, self.area / self.threshold)

    def side_image(self) -> npt.NDArray[np.uint8]:
        """The side camera's last frame on the simulator's side grid (the viewers' image)."""
        if self._last_side is None:
            raise RuntimeError("RobotBagCell: reset(seed) first")
        return self.side_view.image(self._last_side)

    def _side_area(self, label: str) -> float:
        fr = self.side.frame()
        self._last_side = fr.rgb
        if self.camera_log is not None:
            self.camera_log.frame("side", fr.rgb, fr.depth, time.time_ns(), label)
        return self.side_view.area(fr.rgb)

    def notes(self) -> dict[str, str]:
        return super().notes() | {"grip": ",".join(f"{k}={v:.4f}" for k, v in self.grip.items())}

    def observation_spec(self) -> ObservationSpec:
        return self._obs_spec

    def check(self, action: Action) -> str | None:
        self._act_spec.validate(action)
        self._live()
        return self._refusal(action) or None

    def _refusal(self, action: Action, obs: Observation | None = None) -> str:
        if not self._holding:
            return f"{kind_of(action)}: no bag is held; reset first"
        try:
            if isinstance(action, BagBlow):
                tip, rot = self._nozzle(action)
                self.sup.check_move("blower", [tip], *self._motion, orientation=rot)
            else:
                rots = grip_rotations(self.pose.tilt if self.pose else 0.0)
                for g, p in self._shake_paths().items():
                    self.sup.check_move(g, p, *self._motion, orientation=rots[g])
        except OutOfLimits as e:
            return str(e)
        return ""

    def _nozzle(self, action: BagBlow) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
        """The nozzle's tip (cell frame) and axes for a blow."""
        return self.origin + (0.0, action.p_y, action.p_z), nozzle_rotation(0.0, action.r_x)

    @property
    def flat_area(self) -> float:
        """What a step's coverage is normalised by: the open threshold (as ``BagEnv``'s)."""
        return self.threshold

    def _execute(self, action: Action, obs: Observation) -> dict[str, Any]:
        if isinstance(action, BagBlow):
            areas = self._blow(action)
            self.area = float(np.mean(areas))
            return {"pose": action.as_tuple(), "areas": areas, "area": self.area}
        areas = self._shake()
        self.area = max(areas)
        return {"areas": areas, "area": self.area}

    def _outcome(self) -> str:
        return f", side area {self.area * 1e4:.0f} cm^2 (open at {self.threshold * 1e4:.0f})"

    def _blow(self, action: BagBlow) -> list[float]:
        tip, rot = self._nozzle(action)
        self.sup.move_linear("blower", [tip], *self._motion, orientation=rot)
        self.sup.set_pump(True)
        self._blowing = True
        self._wait(BLOW_ON_S, "blowing")
        areas = []
        for _ in range(int(round(MEASURE_S * FPS))):
            next_t = time.monotonic() + 1.0 / FPS
            areas.append(self._side_area("measure"))
            self._wait(max(0.0, next_t - time.monotonic()), "measuring")
        self.sup.set_pump(False)
        self._blowing = False
        self._home(["blower"])  # out of the top camera's view: it sees the bag alone
        return areas

    def _wait(self, seconds: float, doing: str) -> None:
        """Hold still for ``seconds``, the supervisor ticking (the pump's on-time) and a stop
        seen within 50 ms."""
        end = time.monotonic() + seconds
        while True:
            self.sup.tick()
            self.sup.raise_if_stopped(doing)
            left = end - time.monotonic()
            if left <= 0:
                return
            self._sleep(min(0.05, left))

    def _shake_paths(self) -> dict[str, list]:
        """Both grippers' swings along y about where they hold the bag."""
        out = {}
        for g in ("left", "right"):
            at = self.sup.tcp(g).copy()
            swing = []
            for _ in range(int(round(SHAKE_S * SHAKE_HZ))):
                swing += [at + (0.0, SHAKE_AMPLITUDE, 0.0), at - (0.0, SHAKE_AMPLITUDE, 0.0)]
            swing.append(at)
            out[g] = swing
        return out

    def _shake(self) -> list[float]:
        rots = grip_rotations(self.pose.tilt if self.pose else 0.0)
        paths = self._shake_paths()
        areas = [self._side_area("shake")]
        for k in range(len(paths["left"])):
            self.sup.move_together({g: [p[k]] for g, p in paths.items()}, *self._motion,
                                   orientations=rots)  # fmt: skip
            areas.append(self._side_area("shake"))
        return areas

    def _let_go(self) -> None:
        """What closing does with a held bag: lets it go."""
        for g in ("left", "right"):
            self.sup.gripper(g, "open")
        self._holding = False

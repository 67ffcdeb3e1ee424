"""The real cell behind the environment contract (``shared.envs.contract``): the same
primitives as the simulator's ``UnfoldEnv`` (grasp, lift, hold; blow steps; place), carried
out by the three arms through the safety supervisor, observed by the calibrated top camera.

Usage::

    env = RobotCell(cell, supervisor, top_camera, TopView(cell.cameras["top"]), cloth="towel",
                    operator=ask_at_the_terminal)
    env.capture_background()          # the empty table, before the first episode
    obs = env.reset(seed)             # the operator lays a crumpled cloth down
    out = env.step(Grasp((128, 120), 0.3)); out = env.step(Blow(0.0, 0.0)); env.step(Place())

What each primitive does (the simulator's numbers, ``shared.envs.unfold``):

- Grasp: the edge-coincident grasp points from the top image (``edge_coincident_grasp``, the
  simulator's function), each arm above its point, both down to ``close_z`` (1 cm into the
  cloth's height where a depth camera measured it, at least GRASP_Z), grippers closed, up
  to LIFT_HEIGHT, onto the grippers' line (x = -+half the grasp points' distance, at most
  MAX_WIDTH), stretched by the front camera (with a ``front`` view: 1 cm wider a side at a
  time until it sees the top edge straight, ``sensing.top_edge_sag`` as in the simulator, at
  most MAX_WIDTH), down to HOLD_HEIGHT; both arms move together. Without a front camera the
  cloth is held at its grasp width.
- Blow: the nozzle to the blow pose (``unfold.blower_pose``: p_x along x, r_z about z, the
  paper's pitch), the pump on, BLOW_S of air (the supervisor ticks meanwhile); it stays on for
  the next blow step, the nozzle moving inside the blow zone.
- Place: pump off, the blower home (its nozzle ahead: the blower arm never points down, so
  it never turns its wrist far in a linear move); both grippers lower to 2 cm 5 cm forward,
  open, lift clear and go home; SETTLE_S for the cloth to come to rest.

A protective stop, an emergency stop, a stopped program, a lost controller, or a limit met in
the middle of a primitive (a later move of it that the check before it did not cover) halts
everything (the supervisor: every arm stopped, the pump off, the grippers
stopped) and raises ``EpisodeInterrupted``: the episode is reported incomplete. The next
``reset`` recovers the cell before the operator lays a cloth down: it tells the operator what
stopped (``attend``: wait until they have cleared the cause), unlocks and restarts the arms'
programs (the supervisor's ``recover``; the controller refuses an unlock for a few seconds
after the stop, so it retries for ``UNLOCK_WAIT`` s, then asks again), opens the grippers (the
cloth drops), sends every arm home, and keeps what happened in the episode's notes
(``recovered``). An emergency stop or a lost controller is not recovered from here: reset
raises naming what a person must do.

The top camera is read with every arm out of its view (at home) when the cloth lies on the
table; while the cloth is held the grippers are in view, as on the real robot.
``StepResult.seconds`` is the primitive's wall-clock time. An action the cell cannot execute
is refused with the reason (the supervisor's limits, a grasp not on the cloth) and nothing
moves. ``dry_run`` (the supervisor's): every command is checked, none is sent, and the
observation stays the camera's.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from services.robot_bridge.cell_file import CellFile
from services.robot_bridge.devices import (
    Camera,
    DeviceError,
    DeviceTimeout,
    EmergencyStop,
    NotConnected,
    OutOfLimits,
    ProgramStopped,
    ProtectiveStop,
)
from services.robot_bridge.safety import Supervisor
from services.robot_bridge.vision import FrontView, TopView
from shared.envs.cell import GRIPPER_LINE_Y, nozzle_rotation
from shared.envs.contract import (
    Action,
    ActionSpec,
    ArraySpec,
    Blow,
    Environment,
    EpisodeInterrupted,
    Grasp,
    Observation,
    ObservationSpec,
    Place,
    StepResult,
    kind_of,
)
from shared.envs.grasp import edge_coincident_grasp
from shared.envs.sensing import STRAIGHT
from shared.envs.unfold import BLOW_PX, BLOW_RZ, HOLD_HEIGHT, LIFT_HEIGHT, MAX_WIDTH, blower_pose
from shared.recording.cameras import CameraLog, CameraModel
from shared.validation import ConfigError

GRASP_Z = 0.01
"""The lowest height the fingertips close at, m (a colour-only top camera cannot see the
cloth's height: they close there)."""
GRASP_DEPTH = 0.01
"""How far below the cloth's top surface the fingertips close, m."""


def close_z(point) -> float:
    """The fingertips' height for a grasp point (x, y, z: z the cloth's height measured by
    the top camera's depth, 0 without one)."""
    return max(GRASP_Z, float(point[2]) - GRASP_DEPTH)


APPROACH_Z = 0.10
"""Height above a grasp point to come down from, m."""
BLOW_S = 1.5
"""One blow step, s (the paper)."""
SETTLE_S = 1.0
"""Wait after a place before the camera reads the cloth, s."""

UNLOCK_WAIT = 8.0
"""How long recovery keeps trying to unlock a protective stop before asking the operator
again, s (a UR controller refuses the unlock for 5 s after the stop)."""
RECOVER_ASKS = 3
"""How many times recovery asks the operator before reset gives up (raising)."""
STOPS = (ProtectiveStop, EmergencyStop, ProgramStopped, NotConnected, DeviceTimeout)
"""What interrupts an episode: the arms cannot go on."""

Operator = Callable[[int], dict[str, str]]
"""Asked before each episode to lay a crumpled cloth down; returns who did it (``who``) and
anything worth keeping; ``RobotCell`` adds when."""
Attend = Callable[[str], None]
"""Told what stopped the cell (and what to do); returns once the operator has cleared the
cause (at the terminal: Enter)."""


class RobotCell(Environment):
    def __init__(
        self,
        cell: CellFile,
        supervisor: Supervisor,
        top: Camera,
        view: TopView,
        cloth: str,
        operator: Operator,
        sleep: Callable[[float], None] = time.sleep,
        attend: Attend | None = None,
        cameras: dict[str, Camera] | None = None,
        record_to: str | Path | None = None,
        front: tuple[Camera, FrontView] | None = None,
    ) -> None:
        if cloth not in cell.cloths:
            raise ConfigError(
                f"cloth = {cloth!r}: the cell file {cell.path} lists cloths "
                f"{sorted(cell.cloths)} ([cloths] NAME = [width, length], m)"
            )
        self._base_init(cell, supervisor, top, operator, sleep, attend, cameras, record_to)
        self.view, self.cloth = view, cloth
        self.front = front
        """The front camera and its view onto the simulator's front grid (the stretch)."""
        self.stretches = 0
        """1 cm widenings of the last grasp's stretch."""
        w, h = cell.cloths[cloth]
        self.flat_area = w * h
        self.cams = view.cams
        r = self.cams.config.resolution
        self._obs_spec = ObservationSpec(
            ArraySpec((r, r, 3), np.uint8), ArraySpec((r, r), np.float32), ArraySpec((r, r), bool)
        )
        self._act_spec = ActionSpec((r, r), BLOW_PX, BLOW_RZ, kinds=("grasp", "blow", "place"))
        self.half_width = 0.0

    def _base_init(self, cell, supervisor, top, operator, sleep, attend, cameras,
                   record_to) -> None:  # fmt: skip
        """What every task's cell keeps: devices, recovery, the camera log."""
        self.cell, self.sup, self.top = cell, supervisor, top
        self._motion = (cell.limits.move_tcp_speed, cell.limits.move_tcp_acc)
        """Speed and acceleration of every ordinary move (the cell file's limits)."""
        self.operator, self._sleep = operator, sleep
        self.attend: Attend = attend or (lambda message: None)
        self.fault = ""
        """What interrupted the last episode ("" when nothing did): the next reset recovers."""
        self.recoveries: list[dict[str, str]] = []
        """Every recovery: what stopped, which arms were recovered, when."""
        self.cameras = {"top": top, **{n: c for n, c in (cameras or {}).items() if n != "top"}}
        """Every camera the cell reads (the top one's frames also feed the policy)."""
        self.record_to = None if record_to is None else Path(record_to)
        self.camera_log: CameraLog | None = None
        """The current episode's camera streams (``record_to``/SEED.mcap), or None."""
        self.camera_logs: list[Path] = []
        self._holding = False
        self._blowing = False
        self.reset_record: dict[str, str] = {}
        """Who laid the current episode's cloth down (hung its bag), and when (UTC)."""
        self._closed = False

    # ---------------------------------------------------------------- the contract
    @property
    def task(self) -> str:
        return self.cloth

    @property
    def camera(self):
        return self.cams

    @property
    def holding(self) -> bool:
        return self._holding

    def observation_spec(self) -> ObservationSpec:
        return self._obs_spec

    def action_spec(self) -> ActionSpec:
        return self._act_spec

    def capture_background(self) -> None:
        """The empty table (every arm home, no cloth): what the cloth is told apart from."""
        self._home(["left", "right", "blower"])
        self.view.set_background(self.top.frame().rgb)
        if self.front is not None:
            self.front[1].set_background(self.front[0].frame().rgb)

    def reset(self, seed: int) -> Observation:
        """The operator lays a crumpled cloth down (``seed`` is recorded, not used: a person
        crumples it); the arms wait at home."""
        self._live()
        recovered = self._recover() if self.fault else ""
        if self._holding:
            self.step(Place())
        self._home(["left", "right", "blower"])
        self._ask_operator(seed, recovered)
        return self._read("reset")

    def _ask_operator(self, seed: int, recovered: str) -> None:
        """The operator resets the cell; who, when and any recovery kept for the episode's
        notes, and its camera log opened."""
        record = dict(self.operator(int(seed)))
        if recovered:
            record["recovered"] = recovered
        record["when"] = datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ")
        record["seed"] = str(int(seed))
        self.reset_record = record
        self._finish_log()
        if self.record_to is not None:
            models = {n: CameraModel(spec.intrinsics, spec.distortion, spec.extrinsics)
                      for n, spec in self.cell.cameras.items() if n in self.cameras}  # fmt: skip
            self.camera_log = CameraLog(self.record_to, seed, models, record)

    def observe(self) -> Observation:
        return self._read("observe")

    def _read(self, label: str) -> Observation:
        """The top camera's observation; every camera's frame into the camera log."""
        top = self.top.frame()
        if self.camera_log is not None:
            t = time.time_ns()
            for name, cam in self.cameras.items():
                fr = top if name == "top" else cam.frame()
                self.camera_log.frame(name, fr.rgb, fr.depth, t, label)
        return self.view.observe(top.rgb, self.flat_area, top.depth)

    def _event(self, message: str) -> None:
        if self.camera_log is not None:
            self.camera_log.event(message, time.time_ns())

    def _finish_log(self) -> None:
        if self.camera_log is not None:
            self.camera_logs.append(self.camera_log.finish())
            self.camera_log = None

    def notes(self) -> dict[str, str]:
        """Who laid this episode's cloth down and when (kept in its EpisodeEnd), and whether
        it was a dry run."""
        return self.reset_record | {"dry_run": str(self.sup.dry_run).lower()}

    def check(self, action: Action) -> str | None:
        self._act_spec.validate(action)
        self._live()
        return self._refusal(action, self.observe()) or None

    def step(self, action: Action) -> StepResult:
        self._act_spec.validate(action)
        self._live()
        kind = kind_of(action)
        obs = self._read(f"before {kind}")
        why = self._refusal(action, obs)
        if why:
            self._event(f"{kind}: refused: {why}")
            return StepResult(obs, refused=why, flat_area=self.flat_area)
        t0 = time.monotonic()
        executed: dict[str, Any] = {}
        try:
            executed = self._execute(action, obs)
        except (*STOPS, OutOfLimits) as e:  # a stop, or a limit met mid-primitive
            self._event(f"{kind}: interrupted: {e}")
            self._interrupt(f"{kind}: {e}")
        self._event(f"{kind}: executed in {time.monotonic() - t0:.2f} s{self._outcome()}")
        after = self._read(f"after {kind}")
        return StepResult(after, executed=executed, coverage=after.coverage,
                          flat_area=self.flat_area, seconds=time.monotonic() - t0)  # fmt: skip

    def _execute(self, action: Action, obs: Observation) -> dict[str, Any]:
        """Carry out an action the checks accepted; what it did."""
        if isinstance(action, Grasp):
            return self._grasp(action, obs)
        if isinstance(action, Blow):
            return self._blow(action)
        self._place()
        return {}

    def _outcome(self) -> str:
        """What the camera log's event of an executed action adds to its time ("")."""
        return ""

    def _interrupt(self, why: str) -> None:
        """Everything halted (the supervisor did it for a failed move: again for a failed
        gripper or pump command), the fault kept for the next reset, the episode ended."""
        self.sup.halt(f"episode interrupted: {why}")
        self.fault = why
        self._blowing = False
        raise EpisodeInterrupted(f"{why}; every arm stopped and the pump off: the next episode "
                                 "recovers the cell first")  # fmt: skip

    def _recover(self) -> str:
        """Bring the cell back after an interrupted episode (see the module docstring);
        returns what happened, for the next episode's notes."""
        arms: list[str] = []
        for _ask in range(RECOVER_ASKS):
            need = self.sup.needs_recovery()
            what = ", ".join(f"arm {n}: {w}" for n, w in need.items()) or "nothing reported now"
            self.attend(f"the cell stopped ({self.fault}); now: {what}. Clear the cause (nothing "
                        "in the arms' way, the cloth free), then confirm")  # fmt: skip
            deadline = time.monotonic() + UNLOCK_WAIT
            while True:
                try:
                    arms += self.sup.recover()
                    break
                except ProtectiveStop:
                    if time.monotonic() > deadline or self.sup.dry_run:
                        break  # still locked: ask again
                    self._sleep(0.5)
            if not self.sup.needs_recovery():
                break
        else:
            raise ProtectiveStop(f"the cell did not recover from {self.fault!r} after "
                                 f"{RECOVER_ASKS} tries: {self.sup.needs_recovery()}")  # fmt: skip
        for g in ("left", "right"):  # a cloth still held drops: the operator lays it anyway
            self.sup.gripper(g, "open")
        self._holding = self._blowing = False
        self._home(["blower", "left", "right"])
        record = {"fault": self.fault, "arms": ",".join(arms),
                  "when": datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ")}  # fmt: skip
        self.recoveries.append(record)
        done = f"{self.fault} (recovered: {record['arms'] or 'no arm needed it'})"
        self.fault = ""
        return done

    def close(self) -> None:
        """Pump off, the cloth put down if held, the arms home (each tried; idempotent)."""
        if self._closed:
            return
        self._closed = True
        self._finish_log()
        try:
            if self._blowing or self.sup.pump_running():
                self.sup.set_pump(False)
            if self._holding:
                self._let_go()
            self._home(["blower", "left", "right"])
        except DeviceError as e:
            self.sup.events.append(f"close: {e}")

    def _let_go(self) -> None:
        """What closing does with a held cloth: puts it down."""
        self._put_down()

    # ---------------------------------------------------------------- checks
    def _live(self) -> None:
        if self._closed:
            raise RuntimeError("the robot cell is closed")

    def _refusal(self, action: Action, obs: Observation) -> str:
        if isinstance(action, Grasp) and self._holding:
            return "grasp: the cloth is already held; place it first"
        if isinstance(action, Blow | Place) and not self._holding:
            return f"{kind_of(action)}: no cloth is held; grasp first"
        try:
            if isinstance(action, Grasp):
                points, why = self._grasp_points(action, obs)
                if points is None:
                    return why
                left, right = points
                for name, p in (("left", left), ("right", right)):  # down, and up again
                    path = [(*p[:2], APPROACH_Z), (*p[:2], close_z(p)), (*p[:2], LIFT_HEIGHT)]
                    self.sup.check_move(name, path, *self._motion)
            elif isinstance(action, Blow):
                self.sup.check_move("blower", blower_pose(action.px, action.rz)[:1], *self._motion,
                                    orientation=nozzle_rotation(action.rz))  # fmt: skip
        except OutOfLimits as e:
            return str(e)
        return ""

    def _grasp_points(self, action: Grasp, obs: Observation):
        g = edge_coincident_grasp(obs.mask, obs.depth, self.cams, action.pixel, action.angle)
        if not g.ok:
            return None, g.reason
        a, b = sorted(g.points, key=lambda p: float(p[0]))
        return (np.asarray(a, np.float64), np.asarray(b, np.float64)), ""

    # ---------------------------------------------------------------- motion
    def _home(self, names: list[str]) -> None:
        """Up to the home height, then home (the blower with its nozzle level, ahead)."""
        for n in names:
            home = np.asarray(self.cell.arms[n].home)
            if np.linalg.norm(self.sup.tcp(n) - home) > 0.005:
                up = self.sup.tcp(n).copy()
                up[2] = max(up[2], home[2])
                self.sup.move_linear(n, [up, home], *self._motion, orientation=self._home_axes(n))

    def _home_axes(self, name: str):
        """The tool's axes at home: the nozzle level ahead, the grippers down (None)."""
        return nozzle_rotation(0.0) if name == "blower" else None

    def _both(self, left, right) -> None:
        self.sup.move_together({"left": left, "right": right}, *self._motion)

    def _grasp(self, action: Grasp, obs: Observation) -> dict[str, Any]:
        (left, right), _ = self._grasp_points(action, obs)
        for g in ("left", "right"):
            self.sup.gripper(g, "open")
        self._both([(*left[:2], APPROACH_Z)], [(*right[:2], APPROACH_Z)])
        self._both([(*left[:2], close_z(left))], [(*right[:2], close_z(right))])
        for g in ("left", "right"):
            self.sup.gripper(g, "close")
        self._both([(*left[:2], LIFT_HEIGHT)], [(*right[:2], LIFT_HEIGHT)])
        half = 0.5 * min(float(np.linalg.norm(right[:2] - left[:2])), MAX_WIDTH)
        self._both([(-half, GRIPPER_LINE_Y, LIFT_HEIGHT)], [(half, GRIPPER_LINE_Y, LIFT_HEIGHT)])
        half = self._stretch(half)
        self._both([(-half, GRIPPER_LINE_Y, HOLD_HEIGHT)], [(half, GRIPPER_LINE_Y, HOLD_HEIGHT)])
        self.half_width, self._holding = half, True
        return {"points": (left, right), "width": 2 * half}

    def _stretch(self, half: float) -> float:
        """Widen 1 cm a side at a time until the front camera sees the top edge straight
        (the simulator's ``UnfoldEnv._stretch``), at most MAX_WIDTH."""
        self.stretches = 0
        if self.front is None:
            return half
        cam, view = self.front
        while half < 0.5 * MAX_WIDTH:
            grips = [self.sup.tcp("left"), self.sup.tcp("right")]
            if view.sag(cam.frame().rgb, grips) <= STRAIGHT:
                break
            half = min(half + 0.01, 0.5 * MAX_WIDTH)
            self._both([(-half, GRIPPER_LINE_Y, LIFT_HEIGHT)],
                       [(half, GRIPPER_LINE_Y, LIFT_HEIGHT)])  # fmt: skip
            self.stretches += 1
        return half

    def _blow(self, action: Blow) -> dict[str, Any]:
        pose = blower_pose(action.px, action.rz)
        rot = nozzle_rotation(action.rz)
        if not self._blowing:  # from home: above the pose first, then down onto it
            above = pose[0] + (0.0, 0.0, 0.1)
            self.sup.move_linear("blower", [above], *self._motion, orientation=rot)
        self.sup.move_linear("blower", [pose[0]], *self._motion, orientation=rot)
        if not self._blowing:
            self.sup.set_pump(True)
            self._blowing = True
        end = time.monotonic() + BLOW_S
        while time.monotonic() < end:
            self.sup.tick()
            self.sup.raise_if_stopped("blowing")  # a stop while the arms hold still
            self._sleep(min(0.05, max(0.0, end - time.monotonic())))
        return {"pose": pose}

    def _put_down(self) -> None:
        h, y = self.half_width, GRIPPER_LINE_Y + 0.05
        self._both([(-h, y, 0.02)], [(h, y, 0.02)])
        for g in ("left", "right"):
            self.sup.gripper(g, "open")
        self._holding = False
        self._both([(-h, y, 0.15)], [(h, y, 0.15)])

    def _place(self) -> None:
        if self._blowing:
            self.sup.set_pump(False)
            self._blowing = False
        self._home(["blower"])
        self._put_down()
        self._home(["left", "right"])
        self._sleep(SETTLE_S)

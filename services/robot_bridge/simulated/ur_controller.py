"""A simulated UR5 (CB3) controller that the real ur_rtde client connects to, so the UR5
backend (``services.robot_bridge.backends.ur5``) and the bridge can be tested over real
sockets without the arm: RTDE, the dashboard server and the script port on one loopback
address, the ur_rtde control script's register handshake, and the UR5's kinematics.

Usage::

    python -m services.robot_bridge.simulated.ur_controller --host 127.0.0.11 \\
        [--q0 3.1416,-1.5708,1.5708,-1.5708,-1.5708,-1.5708] [--unlock-delay 5] [--verbose]

    # from a test: one process per arm (ur_rtde's constructors hold the GIL, so a controller
    # in the client's process deadlocks it); faults go in through the child's stdin
    with ControllerProcess("127.0.0.11", q0=Q0) as ctl:
        c = rtde_control.RTDEControlInterface("127.0.0.11")    # uploads its script, moves...
        ctl.fault("pstop")            # a protective stop now: {"ok": true, "at": <monotonic>}
        ctl.fault("silence")          # the controller disappears: no data, no answers
        ctl.state()                   # what the controller holds: q, outputs, modes

The ports are fixed as on the real controller (RTDE 30004, dashboard 29999, script 30003), so
each simulated arm binds its own loopback address (127.0.0.11, .12, .13: all of 127/8 is
loopback on Linux). Commands on stdin, one a line, each answered by one JSON line on stdout
(the first line is ``{"ready": HOST, "pid": PID}``; stdin closing ends the process, so a
controller never outlives the test that started it):

- ``pstop``: a protective stop (the arm halts, the program stops, safety mode
  PROTECTIVE_STOP) until the dashboard's ``unlock protective stop`` (refused for
  ``--unlock-delay`` s after the stop, as the real one refuses for 5 s);
- ``estop`` / ``estop release``: an emergency stop (the arm powers off) and its physical
  reset; the dashboard's ``power on`` and ``brake release`` then bring the arm back;
- ``silence``: the controller disappears as behind a pulled cable: open connections stay
  open but get no data and no answers, new ones are refused;
- ``close``: the controller closes every connection and stops listening (a reboot);
- ``state``: q, the TCP pose, the digital outputs, the modes, the program, the watchdog,
  the pace;
- ``pace F``: the arm's motion at F (0 < F <= 1) of ``--motion-speedup`` from now on (a
  simulated world under the arms that cannot keep up slows them: ``simulated.scene``);
- ``quit``.

What is simulated (the wire formats as UR's RTDE guide and ur_rtde 1.6's client code have
them; the client's input recipes must get ids 1, 2, 3.. per connection in send order):

- RTDE protocol versions 1 and 2 (``V``), the controller version 3.15.7 (``v``), output
  setups with a frequency up to 125 Hz (``O``: unknown names are ``NOT_FOUND``), input setups
  (``I``: ``NOT_FOUND``, and ``IN_USE`` for a field another connection holds), start and
  pause, data packages both ways (``U``). State: ``timestamp`` (s since the controller
  started), joints, the TCP pose (forward kinematics of q through the TCP offset), the digital
  outputs (``actual_digital_output_bits``: standard 0-7, configurable 8-15, tool 16-17), robot,
  safety and runtime modes, status bits, speed scaling, every register; constant placeholders
  for currents, voltages, temperatures and forces. Inputs: the standard, configurable and tool
  digital outputs and analog outputs through their masks, the speed slider, every register.
  A client that does not read its data is disconnected, as the real controller does.
- The dashboard's commands as CB3 answers them (``robotmode``, ``safetymode``,
  ``programState``, ``running``, ``PolyscopeVersion``, ``power on|off``, ``brake release``,
  ``unlock protective stop``, ``close popup``, ``close safety popup``, ``play``, ``stop``,
  ``pause``, ``get robot model``, ``get loaded program``, ``addToLog``, ``popup``,
  ``isProgramSaved``, ``quit``, ``shutdown``; anything else: ``could not understand``).
- The script port takes programs (``def NAME(): ... end``). ur_rtde's control script is "run"
  as its main loop does it, one iteration per control cycle: the command id in
  ``input_int_register_0`` (+ the script's register offset), parameters in
  ``input_double_register_*``, the async flag in ``input_int_register_1``;
  ``output_int_register_0`` 1 ready / 2 done; async moves in a "thread" that reports in
  ``output_int_register_2`` (running bit, operation id, change count, progress); paths
  injected into ``exec_move_path`` (``moveL(path)``, ``moveJ(path)``; blends are run as stops
  at each waypoint). Commands: moveJ, moveJ_IK, moveL, moveL_FK, move path, stopL, stopJ,
  setTcp, getTCPOffset, getForwardKinematics, getInverseKinematics, isSteady,
  triggerProtectiveStop, setWatchdog (the RTDE watchdog on the command register: the program
  stops when no input package updates it for 1/f s), kickWatchdog, stopScript; any other
  command stops the program with a message on stderr, so a client sees it fail rather than a
  fake success. Any other program replaces the running one and is not run.
- Motion: moveJ interpolates joints, moveL the tool (position straight, orientation by the
  rotation vector) with numerical inverse kinematics of the UR5's DH model
  (``shared.envs.ur5``; the state's TCP is ``dh_forward`` of q) each cycle; both under a
  trapezoidal speed profile from the speed and acceleration (scaled by the speed slider), so
  moves take real time; an unreachable target stops the program, a
  singularity or a joint faster than 180 deg/s on the way protective-stops the arm.

Not simulated: the realtime state stream the real controller also sends on 30003 (ur_rtde
never reads it), speed/servo/force modes, payloads, the secondary interface on 30002.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import queue
import re
import selectors
import socket
import struct
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path

import numpy as np
import numpy.typing as npt

from services.robot_bridge.kinematics import (
    matrix_to_pose,
    matrix_to_rotvec,
    pose_to_matrix,
    rotvec_to_matrix,
    solve_ik,
    tcp_matrix,
)

RTDE_PORT, DASHBOARD_PORT, SCRIPT_PORT = 30004, 29999, 30003
FREQUENCY = 125.0
"""The CB3's control rate, Hz."""
CONTROLLER_VERSION = (3, 15, 7, 106331)
POLYSCOPE_VERSION = "URSoftware 3.15.7.106331 (Mar 15 2022)"
DEFAULT_Q0 = (0.0, -math.pi / 2, math.pi / 2, -math.pi / 2, -math.pi / 2, math.pi / 2)
"""The arm's joints at start: the tool pointing down (rotation vector (pi, 0, 0))."""
JOINT_SPEED_MAX = math.pi
"""The UR5's joint speed limit, rad/s; faster on a linear move is a protective stop."""
KILL_DECELERATION = 10.0
"""How fast a killed move thread's motion stops (m/s^2 or rad/s^2) when no stop follows."""
OUTBUF_LIMIT = 1 << 20
"""A client that lets this much of its data pile up is disconnected, bytes."""

# Robot modes, safety modes and runtime states as RTDE reports them.
POWER_OFF, IDLE, RUNNING = 3, 5, 7
NORMAL, PROTECTIVE_STOP, ROBOT_EMERGENCY_STOP = 1, 3, 7
STOPPED, PLAYING = 1, 2
ROBOT_MODES = {-1: "NO_CONTROLLER", 0: "DISCONNECTED", 1: "CONFIRM_SAFETY", 2: "BOOTING",
               3: "POWER_OFF", 4: "POWER_ON", 5: "IDLE", 6: "BACKDRIVE", 7: "RUNNING"}  # fmt: skip
SAFETY_MODES = {1: "NORMAL", 2: "REDUCED", 3: "PROTECTIVE_STOP", 4: "RECOVERY",
                5: "SAFEGUARD_STOP", 6: "SYSTEM_EMERGENCY_STOP", 7: "ROBOT_EMERGENCY_STOP",
                8: "VIOLATION", 9: "FAULT"}  # fmt: skip
SAFETY_STATUS_BITS = {NORMAL: 1 << 0, PROTECTIVE_STOP: (1 << 2) | (1 << 10),
                      ROBOT_EMERGENCY_STOP: (1 << 6) | (1 << 7) | (1 << 10)}  # fmt: skip
"""safety_status_bits per safety mode: 0 normal, 2 protective stopped, 6 robot emergency
stopped, 7 emergency stopped, 10 stopped due to safety."""

# ---------------------------------------------------------------- RTDE fields and types
_FORMATS = {"BOOL": "?", "UINT8": "B", "UINT32": "I", "INT32": "i", "UINT64": "Q",
            "DOUBLE": "d", "VECTOR3D": "3d", "VECTOR6D": "6d", "VECTOR6INT32": "6i",
            "VECTOR6UINT32": "6I"}  # fmt: skip
_V6, _V3, _D = "VECTOR6D", "VECTOR3D", "DOUBLE"
_REGISTERS = {
    **{f"{io}_int_register_{i}": "INT32" for io in ("input", "output") for i in range(48)},
    **{f"{io}_double_register_{i}": _D for io in ("input", "output") for i in range(48)},
    **{f"{io}_bit_registers{lo}_to_{lo + 31}": "UINT32"
       for io in ("input", "output") for lo in (0, 32)},
}  # fmt: skip
STATE_TYPES: dict[str, str] = {
    "timestamp": _D, "target_q": _V6, "target_qd": _V6, "target_qdd": _V6,
    "target_current": _V6, "target_moment": _V6, "actual_q": _V6, "actual_qd": _V6,
    "actual_current": _V6, "joint_control_output": _V6, "actual_TCP_pose": _V6,
    "actual_TCP_speed": _V6, "actual_TCP_force": _V6, "target_TCP_pose": _V6,
    "target_TCP_speed": _V6, "actual_digital_input_bits": "UINT64", "joint_temperatures": _V6,
    "actual_execution_time": _D, "robot_mode": "INT32", "joint_mode": "VECTOR6INT32",
    "safety_mode": "INT32", "safety_status": "INT32", "actual_tool_accelerometer": _V3,
    "speed_scaling": _D, "target_speed_fraction": _D, "actual_momentum": _D,
    "actual_main_voltage": _D, "actual_robot_voltage": _D, "actual_robot_current": _D,
    "actual_joint_voltage": _V6, "actual_digital_output_bits": "UINT64",
    "runtime_state": "UINT32", "robot_status_bits": "UINT32", "safety_status_bits": "UINT32",
    "standard_analog_input0": _D, "standard_analog_input1": _D,
    "standard_analog_output0": _D, "standard_analog_output1": _D, "payload": _D,
    "payload_cog": _V3, "payload_inertia": _V6, "tool_output_voltage": "INT32",
    "tool_temperature": _D, "tcp_force_scalar": _D, "script_control_line": "UINT32",
}  # fmt: skip
"""Every output field the simulator sends (the registers come from ``_REGISTERS``)."""
OUTPUT_TYPES = {**STATE_TYPES, **_REGISTERS}
INPUT_TYPES: dict[str, str] = {
    "speed_slider_mask": "UINT32", "speed_slider_fraction": _D,
    "standard_digital_output_mask": "UINT8", "standard_digital_output": "UINT8",
    "configurable_digital_output_mask": "UINT8", "configurable_digital_output": "UINT8",
    "tool_digital_output_mask": "UINT8", "tool_digital_output": "UINT8",
    "standard_analog_output_mask": "UINT8", "standard_analog_output_type": "UINT8",
    "standard_analog_output_0": _D, "standard_analog_output_1": _D,
    "external_force_torque": _V6,
    **{k: t for k, t in _REGISTERS.items() if k.startswith("input_")},
}  # fmt: skip
"""Every input field a client may set."""


_WIDTHS = {"VECTOR3D": 3, "VECTOR6D": 6, "VECTOR6INT32": 6, "VECTOR6UINT32": 6}
"""How many numbers a vector type holds (scalars: 0)."""


def _zero(kind: str):
    n = _WIDTHS.get(kind, 0)
    return (0.0 if kind == _D else 0) if n == 0 else (0.0,) * n


class _Recipe:
    """An RTDE recipe: its fields and their packed layout (recipe id byte first)."""

    def __init__(self, rid: int, names: list[str], kinds: list[str]) -> None:
        self.rid, self.names = rid, names
        self.packer = struct.Struct(">B" + "".join(_FORMATS[k] for k in kinds))
        self.widths = [_WIDTHS.get(k, 0) for k in kinds]

    def pack(self, values: Sequence) -> bytes:
        flat: list = [self.rid]
        for v, w in zip(values, self.widths, strict=True):
            if w:
                flat.extend(v)
            else:
                flat.append(v)
        return self.packer.pack(*flat)

    def unpack(self, payload: bytes) -> dict[str, object]:
        flat = self.packer.unpack(payload)[1:]
        out, i = {}, 0
        for name, w in zip(self.names, self.widths, strict=True):
            out[name] = tuple(flat[i : i + w]) if w else flat[i]
            i += max(w, 1)
        return out


# ---------------------------------------------------------------- motion
class ScriptError(RuntimeError):
    """What stops the program with a runtime error (an unreachable target, a bad command)."""


class MotionFault(RuntimeError):
    """What protective-stops the arm during a move (a singularity, a joint too fast)."""


class _Profile:
    """The position ``s`` along a path of ``length`` under a trapezoidal speed profile."""

    def __init__(self, length: float, speed: float, acc: float) -> None:
        self.length, self.speed, self.acc = max(length, 0.0), max(speed, 1e-9), max(acc, 1e-9)
        self.s = self.v = 0.0
        self.dec: float | None = None

    def advance(self, dt: float, scale: float) -> float:
        """Step ``dt`` s (``scale``: the speed slider); returns the fraction done."""
        if self.dec is not None:
            self.v = max(0.0, self.v - self.dec * dt)
        else:
            brake = math.sqrt(2 * self.acc * max(self.length - self.s, 0.0))
            self.v = min(self.speed * scale, self.v + self.acc * dt, brake)
        self.s = min(self.length, self.s + self.v * dt)
        return self.s / self.length if self.length > 0 else 1.0

    def stop(self, dec: float) -> None:
        self.dec = max(dec, 1e-6)

    @property
    def done(self) -> bool:
        return self.s >= self.length or (self.dec is not None and self.v <= 0.0)


class _JointMove:
    """moveJ: all joints interpolated together, the leading one under the profile (rad)."""

    def __init__(self, q0, q1, speed: float, acc: float) -> None:
        self.q0, self.q1 = np.asarray(q0, np.float64), np.asarray(q1, np.float64)
        self.profile = _Profile(float(np.max(np.abs(self.q1 - self.q0))), speed, acc)

    def advance(self, q, dt: float, scale: float) -> npt.NDArray[np.float64]:
        return self.q0 + self.profile.advance(dt, scale) * (self.q1 - self.q0)


class _LinearMove:
    """moveL: the TCP on a straight line (m; a pure rotation: its angle, rad), the joints from
    inverse kinematics each cycle."""

    def __init__(self, start, goal, tcp, speed: float, acc: float) -> None:
        self.p0, self.dp = start[:3, 3], goal[:3, 3] - start[:3, 3]
        self.r0, self.rel = start[:3, :3], matrix_to_rotvec(start[:3, :3].T @ goal[:3, :3])
        self.tcp = tcp
        dist = float(np.linalg.norm(self.dp))
        self.profile = _Profile(dist if dist > 1e-6 else float(np.linalg.norm(self.rel)),
                                speed, acc)  # fmt: skip

    def advance(self, q, dt: float, scale: float) -> npt.NDArray[np.float64]:
        f = self.profile.advance(dt, scale)
        t = np.eye(4)
        t[:3, :3] = self.r0 @ rotvec_to_matrix(f * self.rel)
        t[:3, 3] = self.p0 + f * self.dp
        q1 = solve_ik(t, q, self.tcp, iterations=12)
        if q1 is None:
            raise MotionFault("no joint solution on the linear path (a singularity or the "
                              "edge of the reach)")  # fmt: skip
        fastest = float(np.max(np.abs(q1 - q))) / max(dt, 1e-6)
        if fastest > 1.2 * JOINT_SPEED_MAX:
            raise MotionFault(f"a joint at {fastest:.2f} rad/s on the linear path (limit "
                              f"{JOINT_SPEED_MAX:.2f}): near a singularity")  # fmt: skip
        return q1


class Robot:
    """The arm: joints, TCP offset, outputs, modes and the motion it is making."""

    def __init__(self, q0: Sequence[float]) -> None:
        self.q = np.asarray(q0, np.float64)
        self.qd = np.zeros(6)
        self.tcp = np.eye(4)
        self._pose: npt.NDArray[np.float64] | None = None
        self.tcp_speed = (0.0,) * 6
        self.std_out = self.conf_out = self.tool_out = 0
        self.analog_out = [0.0, 0.0]
        self.slider = 1.0
        self.robot_mode, self.safety_mode = RUNNING, NORMAL
        self.motion: _JointMove | _LinearMove | None = None
        self.stopped_at = 0.0
        """When the last protective stop happened (monotonic s)."""

    def pose(self) -> npt.NDArray[np.float64]:
        """The TCP in the base frame (kept while q and the TCP offset stay)."""
        if self._pose is None:
            self._pose = tcp_matrix(self.q, self.tcp)
        return self._pose

    def set_tcp(self, tcp: npt.NDArray[np.float64]) -> None:
        self.tcp, self._pose = tcp, None

    def can_move(self) -> bool:
        return self.robot_mode == RUNNING and self.safety_mode == NORMAL

    def begin(self, motion) -> None:
        if not self.can_move():
            raise ScriptError(f"cannot move: robot mode {ROBOT_MODES[self.robot_mode]}, safety "
                              f"mode {SAFETY_MODES[self.safety_mode]}")  # fmt: skip
        self.motion = motion

    def stop_motion(self, dec: float) -> None:
        if self.motion is not None:
            self.motion.profile.stop(dec)

    def step(self, dt: float) -> str | None:
        """One control cycle; returns why the arm protective-stopped, if it did."""
        if self.motion is None:
            self.qd, self.tcp_speed = np.zeros(6), (0.0,) * 6
            return None
        before, p_before = self.q.copy(), self.pose()
        fault = None
        try:
            self.q = self.motion.advance(self.q, dt, self.slider)
            self._pose = None
        except MotionFault as e:
            fault = str(e)
        if fault or self.motion.profile.done:
            self.motion = None
        self.qd = (self.q - before) / dt
        p_after = self.pose()
        lin = (p_after[:3, 3] - p_before[:3, 3]) / dt
        ang = matrix_to_rotvec(p_after[:3, :3] @ p_before[:3, :3].T) / dt
        self.tcp_speed = (*lin.tolist(), *ang.tolist())
        return fault

    @property
    def digital_output_bits(self) -> int:
        return self.std_out | (self.conf_out << 8) | (self.tool_out << 16)


# ---------------------------------------------------------------- the control script
_REALTIME = {6, 9, 10, 11, 24, 25, 26, 27, 38, 58, 66, 67, 68, 69, 70, 71}
"""Commands the script's main loop runs and answers "ready" at once (speed, servo, force...)."""
_MOVE_LINE = re.compile(
    r"^\s*(movel|movej)\((p?)\[([^\]]*)\],\s*a=([^,]+),\s*v=([^,]+),\s*r=([^)]+)\)\s*$"
)
_PROGRESS_LINE = re.compile(r"^\s*signal_async_progress\((\d+)\)\s*$")


class ControlScript:
    """ur_rtde's uploaded control script, run as its main loop runs: one iteration per control
    cycle (``tick``), the blocking moves and the async move/stop "threads" as generators that
    yield at every ``sync()``."""

    def __init__(self, ctl: SimulatedController, text: str) -> None:
        self.ctl, self.robot = ctl, ctl.robot
        self.int_off = self._offset(text, "reg_offset_int")
        self.float_off = self._offset(text, "reg_offset_float")
        self.path = self._path(text)
        self.wr_count = self.op_id = 0
        self.move_thread: Iterator | None = None
        self.stop_thread: Iterator | None = None
        self.running = True
        self.main = self._main()

    @staticmethod
    def _offset(text: str, name: str) -> int:
        # ur_rtde injects the number after the marker comment, so it starts the next line
        m = re.search(rf"global {name} =\s*(?:#[^\n]*\n)?\s*(\d+)", text)
        return int(m.group(1)) if m else 0

    @staticmethod
    def _path(text: str) -> list[tuple[int | None, str, list[float], float, float]]:
        """The waypoints injected into exec_move_path: (progress index, movel|movej, target,
        speed, acceleration)."""
        m = re.search(r"def exec_move_path\(\):\n(.*?)\n\s*end\n", text, re.S)
        out, index = [], None
        for line in m.group(1).splitlines() if m else []:
            if p := _PROGRESS_LINE.match(line):
                index = int(p.group(1))
            elif mv := _MOVE_LINE.match(line):
                target = [float(x) for x in mv.group(3).split(",")]
                out.append((index, mv.group(1), target, float(mv.group(5)), float(mv.group(4))))
                index = None
        return out

    # registers, as the script's read_input_*_reg / write_output_*_reg helpers offset them
    def _in_int(self, i: int) -> int:
        return int(self.ctl.inputs[f"input_int_register_{i + self.int_off}"])

    def _in_float(self, i: int) -> float:
        return float(self.ctl.inputs[f"input_double_register_{i + self.float_off}"])

    def _in_floats(self, i: int, n: int = 6) -> list[float]:
        return [self._in_float(i + k) for k in range(n)]

    def _out_int(self, i: int, v: int) -> None:
        self.ctl.out_int[i + self.int_off] = int(v)

    def _out_floats(self, i: int, values: Sequence[float]) -> None:
        for k, v in enumerate(values):
            self.ctl.out_double[i + k + self.float_off] = float(v)

    def _async(self, value: int) -> None:
        """write_async_progress_register: running bit 15, progress 0-14, change count 16-22,
        operation id 24-30 (a new one when value is 0: an operation started)."""
        self.wr_count = (self.wr_count + 1) % 128
        if value == 0:
            self.op_id = (self.op_id + 1) % 128
        reg = self.wr_count * 65536 + self.op_id * 16777216
        self._out_int(2, reg + min(value, 32767) + 32768 if value >= 0 else reg)

    # motions
    def _joint(self, q, v: float, a: float) -> Callable[[], _JointMove]:
        return lambda: _JointMove(self.robot.q, q, v, a)

    def _linear(self, pose: Sequence[float], v: float, a: float) -> Callable[[], _LinearMove]:
        def start() -> _LinearMove:
            goal = pose_to_matrix(pose)
            if solve_ik(goal, self.robot.q, self.robot.tcp) is None:
                raise ScriptError(f"movel: inverse kinematics failed for p{list(pose)}")
            return _LinearMove(self.robot.pose(), goal, self.robot.tcp, v, a)

        return start

    def _ik(self, pose: Sequence[float]) -> npt.NDArray[np.float64]:
        q = solve_ik(pose_to_matrix(pose), self.robot.q, self.robot.tcp)
        if q is None:
            raise ScriptError(f"get_inverse_kin: no solution for p{list(pose)}")
        return q

    def _run(self, start: Callable[[], object]) -> Iterator[None]:
        """A blocking move: start it, yield every cycle until the arm is there (or stopped)."""
        motion = start()
        self.robot.begin(motion)
        while self.robot.motion is motion:
            yield

    def _moves(self, moves: list[tuple[int | None, Callable]], signal: bool) -> Iterator[None]:
        """Run moves one after another (signal: as the move thread, with async progress)."""
        if signal:
            self._async(0)
        for index, start in moves:
            if signal and index is not None:
                self._async(index)
            yield from self._run(start)
        if signal:
            self.move_thread = None
            self._async(-1)

    def _stop_move_thread(self) -> None:
        """stop_async_move: kill the move thread (its motion decelerates)."""
        if self.move_thread is not None:
            self.move_thread = None
            self.robot.stop_motion(KILL_DECELERATION)
            self._async(-1)

    def _stop(self, dec: float) -> Iterator[None]:
        self.robot.stop_motion(dec)
        while self.robot.motion is not None:
            yield

    def _stop_thread_body(self, dec: float) -> Iterator[None]:
        self._async(0)
        yield from self._stop(dec)
        self.stop_thread = None
        self._async(-1)

    def _path_moves(self) -> list[tuple[int | None, Callable]]:
        return [(index, self._linear(t, v, a) if kind == "movel" else self._joint(t, v, a))
                for index, kind, t, v, a in self.path]  # fmt: skip

    def _move(self, cmd: int) -> Callable[[], object]:
        """The motion of move command 1 movej, 2 movej_ik, 3 movel or 4 movel_fk: its target
        in registers 0-5, speed 6, acceleration 7."""
        target, v, a = self._in_floats(0), self._in_float(6), self._in_float(7)
        if cmd == 1:
            return self._joint(target, v, a)
        if cmd == 2:
            return self._joint(self._ik(target), v, a)
        if cmd == 3:
            return self._linear(target, v, a)
        return self._linear(matrix_to_pose(tcp_matrix(target, self.robot.tcp)), v, a)

    def _process(self, cmd: int) -> Iterator[None]:
        """process_cmd: one command from the registers (a generator: blocking ones yield)."""
        is_async = self._in_int(1) == 1
        if cmd in (1, 2, 3, 4, 45):  # a move, or the path injected into the script (45)
            todo = self._path_moves() if cmd == 45 else [(None, self._move(cmd))]
            self._stop_move_thread()
            if is_async:
                self.move_thread = self._moves(todo, signal=True)
            else:
                yield from self._moves(todo, signal=False)
        elif cmd in (33, 34):  # stopl, stopj
            dec = self._in_float(0)
            if self.stop_thread is not None:
                self.stop_thread = None
                self._async(-1)
            else:
                self._stop_move_thread()
            if is_async:
                self.stop_thread = self._stop_thread_body(dec)
            else:
                yield from self._stop(dec)
        elif cmd == 29:  # set_tcp
            self.robot.set_tcp(pose_to_matrix(self._in_floats(0)))
        elif cmd == 31:  # protective_stop()
            self.ctl.protective_stop("protective_stop() called by the program")
        elif cmd == 35:  # rtde_set_watchdog on the command register, action "stop"
            freq = self._in_float(0)
            self.ctl.set_watchdog(f"input_int_register_{self.int_off}", freq)
        elif cmd == 40:  # get_tcp_offset
            self._out_floats(0, matrix_to_pose(self.robot.tcp))
        elif cmd == 43:  # get_forward_kin()
            self._out_floats(0, matrix_to_pose(self.robot.pose()))
        elif cmd == 44:  # get_forward_kin(q, tcp)
            tcp = pose_to_matrix(self._in_floats(6))
            self._out_floats(0, matrix_to_pose(tcp_matrix(self._in_floats(0), tcp)))
        elif cmd == 46:  # get_inverse_kin(x)
            self._out_floats(0, self._ik(self._in_floats(0)))
        elif cmd == 47:  # is_steady
            self._out_int(1, int(self.robot.motion is None))
        elif cmd not in (255, 99):
            raise ScriptError(f"command {cmd} is not simulated (see the module docstring)")
        if cmd != 255:
            self._out_int(0, 2)  # signal_done_with_cmd
        else:
            self.running = False

    def _main(self) -> Iterator[None]:
        """The main loop: ready when idle, a command once until the client clears it."""
        self._async(-1)
        self._out_int(0, 1)
        executing = False
        while self.running:
            cmd = self._in_int(0)
            if cmd in _REALTIME:
                yield from self._process(cmd)
                self._out_int(0, 1)
            elif cmd == 0:
                executing = False
                self._out_int(0, 1)
            elif not executing:
                executing = True
                yield from self._process(cmd)
            yield

    def tick(self) -> None:
        """One control cycle: the main loop, then the threads (ScriptError ends the program)."""
        next(self.main, None)
        for name in ("move_thread", "stop_thread"):
            thread = getattr(self, name)
            if thread is not None and next(thread, StopIteration) is StopIteration:
                setattr(self, name, None)


# ---------------------------------------------------------------- connections
class _Session:
    """One client connection: bytes in, bytes out (non-blocking, through the selector)."""

    def __init__(self, ctl: SimulatedController, sock: socket.socket, kind: str) -> None:
        self.ctl, self.sock, self.kind = ctl, sock, kind
        self.inbuf, self.outbuf = bytearray(), bytearray()
        self.closed = self.writing = False
        ctl.sel.register(sock, selectors.EVENT_READ, self)

    def send(self, data: bytes) -> None:
        if self.closed or self.ctl.silent:
            return
        self.outbuf += data
        self.flush()

    def flush(self) -> None:
        try:
            n = self.sock.send(self.outbuf)
            del self.outbuf[:n]
        except (BlockingIOError, InterruptedError):
            pass
        except OSError:
            self.close()
            return
        if len(self.outbuf) > OUTBUF_LIMIT:
            self.ctl.log(f"{self.kind}: the client does not read its data: disconnecting it")
            self.close()
            return
        if self.writing != bool(self.outbuf):
            self.writing = bool(self.outbuf)
            want = selectors.EVENT_READ | (selectors.EVENT_WRITE if self.writing else 0)
            self.ctl.sel.modify(self.sock, want, self)

    def feed(self, data: bytes) -> None:
        raise NotImplementedError

    def close(self) -> None:
        if not self.closed:
            self.closed = True
            self.ctl.drop(self)


class _RtdeSession(_Session):
    """An RTDE client: protocol version, setups, start/pause, data packages both ways."""

    def __init__(self, ctl, sock) -> None:
        super().__init__(ctl, sock, "rtde")
        self.protocol = 1
        self.outputs: list[tuple[_Recipe, int]] = []
        """Output recipes and how many control cycles apart they are sent."""
        self.inputs: dict[int, _Recipe] = {}
        self.claimed: set[str] = set()
        self.started = False

    def reply(self, kind: bytes, payload: bytes = b"") -> None:
        self.send(struct.pack(">HB", 3 + len(payload), kind[0]) + payload)

    def feed(self, data: bytes) -> None:
        self.inbuf += data
        while len(self.inbuf) >= 3:
            size, kind = struct.unpack_from(">HB", self.inbuf)
            if size < 3:
                self.ctl.log(f"rtde: bad package size {size}: disconnecting")
                self.close()
                return
            if len(self.inbuf) < size:
                return
            payload = bytes(self.inbuf[3:size])
            del self.inbuf[:size]
            try:
                self.handle(chr(kind), payload)
            except (struct.error, UnicodeDecodeError, ValueError) as e:
                self.ctl.log(f"rtde: malformed {chr(kind)!r} package ({e}): disconnecting")
                self.close()
                return

    def handle(self, kind: str, payload: bytes) -> None:
        if kind == "V":
            (version,) = struct.unpack_from(">H", payload)
            ok = version in (1, 2)
            self.protocol = version if ok else self.protocol
            self.reply(b"V", struct.pack(">B", ok))
        elif kind == "v":
            self.reply(b"v", struct.pack(">IIII", *CONTROLLER_VERSION))
        elif kind == "O":
            self.setup_outputs(payload)
        elif kind == "I":
            self.setup_inputs(payload.decode())
        elif kind == "S":
            self.started = True
            self.reply(b"S", b"\x01")
        elif kind == "P":
            self.started = False
            self.reply(b"P", b"\x01")
        elif kind == "U":
            recipe = self.inputs.get(payload[0]) if payload else None
            if recipe is None or len(payload) != recipe.packer.size:
                self.ctl.log(f"rtde: data package for unknown input recipe or of the wrong "
                             f"size ({len(payload)} bytes): ignored")  # fmt: skip
                return
            self.ctl.apply_inputs(recipe.unpack(payload))
        else:
            self.ctl.log(f"rtde: package type {kind!r} ignored")

    @staticmethod
    def _names(text: str) -> list[str]:
        return [n.strip() for n in text.split(",") if n.strip()]

    def setup_outputs(self, payload: bytes) -> None:
        freq, text = (struct.unpack_from(">d", payload)[0], payload[8:].decode()) \
            if self.protocol == 2 else (FREQUENCY, payload.decode())  # fmt: skip
        names = self._names(text)
        kinds = [OUTPUT_TYPES.get(n, "NOT_FOUND") for n in names]
        ok = names and "NOT_FOUND" not in kinds and 0 < freq <= FREQUENCY
        rid = len(self.outputs) + 1 if ok else 0
        if ok:
            self.outputs.append((_Recipe(rid, names, kinds), max(1, round(FREQUENCY / freq))))
        self.ctl.log(f"rtde: outputs {rid} at {freq} Hz: {names} -> {kinds}")
        self.reply(b"O", struct.pack(">B", rid) + ",".join(kinds).encode())

    def setup_inputs(self, text: str) -> None:
        names = self._names(text)
        held = self.ctl.claimed_by_others(self)
        kinds = ["NOT_FOUND" if n not in INPUT_TYPES else "IN_USE" if n in held
                 else INPUT_TYPES[n] for n in names]  # fmt: skip
        ok = names and not {"NOT_FOUND", "IN_USE"} & set(kinds)
        rid = len(self.inputs) + 1 if ok else 0
        if ok:
            self.inputs[rid] = _Recipe(rid, names, kinds)
            self.claimed |= set(names)
        self.ctl.log(f"rtde: inputs {rid}: {names} -> {kinds}")
        self.reply(b"I", struct.pack(">B", rid) + ",".join(kinds).encode())

    def stream(self, cycle: int, fields: Callable[[str], object]) -> None:
        if not self.started:
            return
        for recipe, every in self.outputs:
            if cycle % every == 0:
                data = recipe.pack([fields(n) for n in recipe.names])
                self.send(struct.pack(">HB", 3 + len(data), ord("U")) + data)


class _DashboardSession(_Session):
    """A dashboard client: one command a line, one answer a line."""

    def __init__(self, ctl, sock) -> None:
        super().__init__(ctl, sock, "dashboard")
        self.send(b"Connected: Universal Robots Dashboard Server\n")

    def feed(self, data: bytes) -> None:
        self.inbuf += data
        while b"\n" in self.inbuf:
            line, _, rest = bytes(self.inbuf).partition(b"\n")
            self.inbuf = bytearray(rest)
            command = line.decode(errors="replace").strip()
            answer = self.ctl.dashboard(command)
            self.ctl.log(f"dashboard: {command!r} -> {answer!r}")
            self.send(answer.encode() + b"\n")
            if command == "quit":
                self.close()


class _ScriptSession(_Session):
    """The script port: programs ``def NAME(): ... end`` (or single lines) to run."""

    def __init__(self, ctl, sock) -> None:
        super().__init__(ctl, sock, "script")
        self.block: list[str] | None = None

    def feed(self, data: bytes) -> None:
        self.inbuf += data
        while b"\n" in self.inbuf:
            raw, _, rest = bytes(self.inbuf).partition(b"\n")
            self.inbuf = bytearray(rest)
            line = raw.decode(errors="replace")
            if self.block is not None:
                self.block.append(line)
                if line.rstrip() == "end":
                    self.ctl.run_program("\n".join(self.block) + "\n")
                    self.block = None
            elif line.startswith(("def ", "sec ")):
                self.block = [line]
            elif line.strip():
                self.ctl.run_program(line + "\n")


# ---------------------------------------------------------------- the controller
class SimulatedController:
    """The controller on one address: listeners, sessions, the robot, the program, a 125 Hz
    control cycle; single-threaded (one selector loop), so nothing needs a lock."""

    def __init__(
        self,
        host: str = "127.0.0.11",
        q0: Sequence[float] = DEFAULT_Q0,
        unlock_delay: float = 5.0,
        verbose: bool = False,
        motion_speedup: float = 1.0,
    ) -> None:
        self.host, self.unlock_delay, self.verbose = host, unlock_delay, verbose
        self.motion_speedup = float(motion_speedup)
        """The arm's motion runs this many times faster than the wall clock (its speed and
        joint-speed checks in its own time): a test's moves take less time; 1 is real."""
        self.pace = 1.0
        """And this fraction of that (the ``pace`` command): a simulated world under the arm
        that cannot keep up slows it rather than seeing it jump."""
        self.robot = Robot(q0)
        self.inputs: dict[str, object] = {n: _zero(k) for n, k in INPUT_TYPES.items()}
        self.input_stamp: dict[str, float] = {}
        self.out_int, self.out_double = [0] * 48, [0.0] * 48
        self.program: ControlScript | None = None
        self.program_name = ""
        self.watchdog: tuple[str, float, float] | None = None
        """(input field, minimum frequency, since) of the program's RTDE watchdog."""
        self.silent = False
        self.sel = selectors.DefaultSelector()
        self.listeners: list[socket.socket] = []
        self.sessions: set[_Session] = set()
        self.t0 = time.monotonic()
        self.cycle = 0
        self.done = False

    def log(self, msg: str) -> None:
        if self.verbose:
            print(f"[ur {self.host}] {msg}", file=sys.stderr, flush=True)

    # sockets
    def listen(self) -> None:
        for port, kind in ((RTDE_PORT, _RtdeSession), (DASHBOARD_PORT, _DashboardSession),
                           (SCRIPT_PORT, _ScriptSession)):  # fmt: skip
            s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            try:
                s.bind((self.host, port))
            except OSError as e:
                s.close()
                raise OSError(f"simulated UR at {self.host}: cannot bind port {port} ({e}): "
                              "another controller on this address?") from e  # fmt: skip
            s.listen(8)
            s.setblocking(False)
            self.sel.register(s, selectors.EVENT_READ, kind)
            self.listeners.append(s)

    def stop_listening(self) -> None:
        for s in self.listeners:
            self.sel.unregister(s)
            s.close()
        self.listeners = []

    def drop(self, session: _Session) -> None:
        self.sessions.discard(session)
        with contextlib.suppress(KeyError, ValueError):
            self.sel.unregister(session.sock)
        session.sock.close()

    def claimed_by_others(self, session: _Session) -> set[str]:
        return set().union(*(s.claimed for s in self.sessions
                             if s is not session and isinstance(s, _RtdeSession)))  # fmt: skip

    # inputs and outputs
    def apply_inputs(self, values: dict[str, object]) -> None:
        """A data package from a client: registers, digital/analog outputs, speed slider."""
        now = time.monotonic()
        self.inputs.update(values)
        self.input_stamp.update(dict.fromkeys(values, now))
        r = self.robot
        for field_, attr in (("standard_digital_output", "std_out"),
                             ("configurable_digital_output", "conf_out"),
                             ("tool_digital_output", "tool_out")):  # fmt: skip
            if f"{field_}_mask" in values:
                mask, bits = int(values[f"{field_}_mask"]), int(values.get(field_, 0))
                setattr(r, attr, (getattr(r, attr) & ~mask) | (bits & mask))
        if values.get("speed_slider_mask") == 1:
            r.slider = min(1.0, max(0.0, float(values["speed_slider_fraction"])))
        mask = int(values.get("standard_analog_output_mask", 0))
        for i in (0, 1):
            if mask & (1 << i):
                r.analog_out[i] = float(values[f"standard_analog_output_{i}"])

    def fields(self) -> Callable[[str], object]:
        """The state of this cycle, one lookup per field name."""
        r = self.robot
        pose = matrix_to_pose(r.pose())
        zero6 = (0.0,) * 6
        program = self.program is not None
        running_bits = int(r.robot_mode in (IDLE, RUNNING)) | (int(program) << 1)
        state = {
            "timestamp": time.monotonic() - self.t0, "target_q": tuple(r.q), "actual_q": tuple(r.q),
            "target_qd": tuple(r.qd), "actual_qd": tuple(r.qd), "target_qdd": zero6,
            "target_current": zero6, "target_moment": zero6, "actual_current": zero6,
            "joint_control_output": zero6, "actual_TCP_pose": pose, "target_TCP_pose": pose,
            "actual_TCP_speed": r.tcp_speed, "target_TCP_speed": r.tcp_speed,
            "actual_TCP_force": zero6, "actual_digital_input_bits": 0,
            "joint_temperatures": (30.0,) * 6, "actual_execution_time": 0.5,
            "robot_mode": r.robot_mode,
            "joint_mode": (253 if r.robot_mode == RUNNING else 236,) * 6,
            "safety_mode": r.safety_mode, "safety_status": r.safety_mode,
            "actual_tool_accelerometer": (0.0, 0.0, 9.81), "speed_scaling": r.slider,
            "target_speed_fraction": r.slider, "actual_momentum": 0.0,
            "actual_main_voltage": 48.0, "actual_robot_voltage": 48.0,
            "actual_robot_current": 0.8, "actual_joint_voltage": (48.0,) * 6,
            "actual_digital_output_bits": r.digital_output_bits,
            "runtime_state": PLAYING if program else STOPPED,
            "robot_status_bits": running_bits,
            "safety_status_bits": SAFETY_STATUS_BITS.get(r.safety_mode, 1 << 10),
            "standard_analog_input0": 0.0, "standard_analog_input1": 0.0,
            "standard_analog_output0": r.analog_out[0], "standard_analog_output1": r.analog_out[1],
            "payload": 0.0, "payload_cog": (0.0,) * 3, "payload_inertia": zero6,
            "tool_output_voltage": 24, "tool_temperature": 30.0, "tcp_force_scalar": 0.0,
            "script_control_line": 0,
        }  # fmt: skip

        def lookup(name: str) -> object:
            if name in state:
                return state[name]
            if name.startswith("input_"):
                return self.inputs[name]
            kind, _, index = name.rpartition("_")
            if kind == "output_int_register":
                return self.out_int[int(index)]
            if kind == "output_double_register":
                return self.out_double[int(index)]
            return 0  # output bit registers: not written by the simulated script

        return lookup

    # the program
    def run_program(self, text: str) -> None:
        """A program from the script port: it replaces the running one; only ur_rtde's control
        script runs, and only on a powered arm in normal safety mode."""
        name = m.group(1) if (m := re.match(r"(?:def|sec) (\w+)\(", text)) else "<line>"
        self.log(f"script: program {name!r} ({len(text)} characters)")
        self.stop_program(f"replaced by program {name!r}")
        if "def process_cmd(cmd):" not in text:
            self.log(f"script: {name!r} is not ur_rtde's control script: not run")
            return
        if not self.robot.can_move():
            self.log(f"script: {name!r} not started: robot mode "
                     f"{ROBOT_MODES[self.robot.robot_mode]}, safety mode "
                     f"{SAFETY_MODES[self.robot.safety_mode]}")  # fmt: skip
            return
        self.program, self.program_name = ControlScript(self, text), name

    def stop_program(self, why: str) -> None:
        """The program ends (stopScript, dashboard stop, a fault, the watchdog); the arm
        decelerates if it moves, the watchdog goes with the program."""
        if self.program is not None:
            self.log(f"program {self.program_name!r} stopped: {why}")
            self.program = None
            self.robot.stop_motion(KILL_DECELERATION)
        self.watchdog = None

    def set_watchdog(self, field_: str, freq: float) -> None:
        self.watchdog = (field_, freq, time.monotonic())

    def protective_stop(self, why: str) -> None:
        self.log(f"protective stop: {why}")
        self.robot.motion = None
        self.robot.safety_mode = PROTECTIVE_STOP
        self.robot.stopped_at = time.monotonic()
        self.stop_program(f"protective stop ({why})")

    def emergency_stop(self) -> None:
        self.robot.motion = None
        self.robot.safety_mode, self.robot.robot_mode = ROBOT_EMERGENCY_STOP, POWER_OFF
        self.stop_program("emergency stop")

    def tick(self, dt: float) -> None:
        """One control cycle: the program, the arm, the watchdog, then everyone's data."""
        if self.program is not None:
            try:
                self.program.tick()
            except ScriptError as e:
                print(f"[ur {self.host}] script error: {e}", file=sys.stderr, flush=True)
                self.stop_program(f"runtime error: {e}")
            if self.program is not None and not self.program.running:
                self.stop_program("stopScript (command 255)")
        fault = self.robot.step(dt * self.motion_speedup * self.pace)
        if fault:
            self.protective_stop(fault)
        if self.watchdog is not None:
            name, freq, since = self.watchdog
            if time.monotonic() - max(since, self.input_stamp.get(name, 0.0)) > 1.0 / freq:
                self.stop_program(f"RTDE watchdog: {name} not updated at {freq} Hz")
        self.cycle += 1
        lookup = self.fields()
        for s in list(self.sessions):
            if isinstance(s, _RtdeSession):
                s.stream(self.cycle, lookup)

    # the dashboard
    def dashboard(self, command: str) -> str:
        """The dashboard server's answer to one command line (CB3 wording)."""
        r, cmd = self.robot, command.strip()
        low = cmd.lower()
        if low == "robotmode":
            return f"Robotmode: {ROBOT_MODES[r.robot_mode]}"
        if low == "safetymode":
            return f"Safetymode: {SAFETY_MODES[r.safety_mode]}"
        if low == "programstate":
            state = "PLAYING" if self.program is not None else "STOPPED"
            return f"{state} {self.program_name or 'null'}"
        if low == "running":
            return f"Program running: {str(self.program is not None).lower()}"
        if low == "polyscopeversion":
            return POLYSCOPE_VERSION
        if low == "power on":
            if r.robot_mode == POWER_OFF and r.safety_mode == NORMAL:
                r.robot_mode = IDLE
            return "Powering on"
        if low == "power off":
            self.stop_program("power off")
            r.robot_mode = POWER_OFF
            return "Powering off"
        if low == "brake release":
            if r.robot_mode == IDLE:
                r.robot_mode = RUNNING
            return "Brake releasing"
        if low == "unlock protective stop":
            if r.safety_mode == PROTECTIVE_STOP:
                if time.monotonic() - r.stopped_at < self.unlock_delay:
                    return (f"Cannot unlock protective stop until {self.unlock_delay:g}s after "
                            "occurrence. Always inspect cause of protective stop before "
                            "unlocking")  # fmt: skip
                r.safety_mode = NORMAL
            return "Protective stop releasing"
        if low == "stop":
            self.stop_program("dashboard stop")
            return "Stopped"
        if low == "pause":
            return "Pausing program" if self.program is not None else "Failed to execute: pause"
        if low == "play":
            return "Failed to execute: play"  # no .urp program is loaded
        answers = {"close popup": "closing popup", "close safety popup": "closing safety popup",
                   "get robot model": "UR5", "get loaded program": "No program loaded",
                   "isprogramsaved": "false null", "quit": "Disconnected",
                   "shutdown": "Shutting down"}  # fmt: skip
        if low in answers:
            if low == "shutdown":
                self.done = True
            return answers[low]
        if low.startswith("load "):
            return f"File not found: {cmd[5:]}"
        if low.startswith("addtolog "):
            return "Added log message"
        if low.startswith("popup "):
            return "showing popup"
        return f"could not understand: '{cmd}'"

    # faults and the loop
    def command(self, line: str) -> dict:
        """A fault or query from stdin (see the module docstring)."""
        cmd = line.strip().lower()
        at = time.monotonic()
        if cmd == "pstop":
            self.protective_stop("injected by the test")
        elif cmd == "estop":
            self.emergency_stop()
        elif cmd == "estop release":
            if self.robot.safety_mode == ROBOT_EMERGENCY_STOP:
                self.robot.safety_mode = NORMAL
        elif cmd in ("silence", "close"):
            self.stop_listening()
            if cmd == "close":
                for s in list(self.sessions):
                    s.close()
            else:
                self.silent = True
                for s in self.sessions:
                    with contextlib.suppress(KeyError, ValueError):
                        self.sel.unregister(s.sock)
        elif cmd == "state":
            r = self.robot
            return {"ok": True, "at": at, "q": r.q.tolist(), "tcp": matrix_to_pose(r.pose()),
                    "digital_output_bits": r.digital_output_bits, "robot_mode": r.robot_mode,
                    "safety_mode": r.safety_mode, "program": self.program_name
                    if self.program is not None else None, "moving": r.motion is not None,
                    "watchdog": self.watchdog[:2] if self.watchdog else None, "pace": self.pace,
                    "sessions": sorted(s.kind for s in self.sessions)}  # fmt: skip
        elif cmd.startswith("pace "):
            try:
                pace = float(cmd[5:])
            except ValueError:
                pace = math.nan
            if not 0.0 < pace <= 1.0:
                return {"ok": False, "error": f"pace {cmd[5:].strip()!r}: expected a fraction "
                        "of the motion speed-up in (0, 1]"}  # fmt: skip
            self.pace = pace
        elif cmd == "quit":
            self.done = True
        else:
            return {"ok": False, "error": f"command {line.strip()!r}: expected pstop, estop, "
                    "estop release, silence, close, state, pace F or quit"}  # fmt: skip
        return {"ok": True, "at": at}

    def serve(self, control: int | None = None, out=sys.stdout) -> None:
        """Run until ``quit`` (or EOF on ``control``, a file descriptor of command lines)."""
        if control is not None:
            os.set_blocking(control, False)
            self.sel.register(control, selectors.EVENT_READ, "control")
        period, pending = 1.0 / FREQUENCY, b""
        last = next_tick = time.monotonic()
        while not self.done:
            timeout = max(0.0, next_tick - time.monotonic())
            for key, events in self.sel.select(timeout):
                data = key.data
                if data == "control":
                    chunk = os.read(control, 4096)
                    if not chunk:
                        self.done = True
                    pending += chunk
                    while b"\n" in pending:
                        line, _, pending = pending.partition(b"\n")
                        print(json.dumps(self.command(line.decode())), file=out, flush=True)
                elif isinstance(data, type):
                    with contextlib.suppress(BlockingIOError):
                        sock, _ = key.fileobj.accept()
                        sock.setblocking(False)
                        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                        session = data(self, sock)
                        self.sessions.add(session)
                        self.log(f"{session.kind}: client connected")
                else:
                    self._service(data, events)
            now = time.monotonic()
            if now >= next_tick:
                self.tick(min(max(now - last, 1e-4), 0.05))
                last = now
                next_tick = max(next_tick + period, now + period / 4)
        for s in list(self.sessions):
            s.close()
        self.stop_listening()

    def _service(self, session: _Session, events: int) -> None:
        if events & selectors.EVENT_WRITE:
            session.flush()
        if events & selectors.EVENT_READ and not session.closed:
            try:
                chunk = session.sock.recv(65536)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                chunk = b""
            if not chunk:
                self.log(f"{session.kind}: client disconnected")
                session.close()
            else:
                session.feed(chunk)


# ---------------------------------------------------------------- a child process for tests
class ControllerProcess:
    """A simulated controller in a child process (``python -m ...ur_controller``), driven
    through its stdin; its stderr goes to ``log_path`` (removed by ``stop()`` unless
    ``keep_log``)."""

    def __init__(
        self,
        host: str = "127.0.0.11",
        q0: Sequence[float] | None = None,
        unlock_delay: float = 5.0,
        verbose: bool = False,
        start_timeout: float = 30.0,
        keep_log: bool = False,
        motion_speedup: float = 1.0,
    ) -> None:
        self.host, self.keep_log = host, keep_log
        args = [sys.executable, "-m", "services.robot_bridge.simulated.ur_controller",
                "--host", host, "--unlock-delay", str(unlock_delay),
                "--motion-speedup", str(motion_speedup)]  # fmt: skip
        if q0 is not None:
            args += ["--q0", ",".join(repr(float(x)) for x in q0)]
        if verbose:
            args.append("--verbose")
        fd, self.log_path = tempfile.mkstemp(prefix=f"sim-ur-{host}-", suffix=".log")
        self._lock = threading.Lock()
        self._lines: queue.Queue[str] = queue.Queue()
        with os.fdopen(fd, "w") as log:
            self.proc = subprocess.Popen(
                args, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=log, text=True,
                cwd=Path(__file__).resolve().parents[3],
            )  # fmt: skip
        threading.Thread(target=self._pump, daemon=True, name=f"sim-ur-{host}-stdout").start()
        ready = self._read(start_timeout)
        if not ready or "ready" not in ready:
            self.stop(keep_log=True)
            log = self.log()
            os.unlink(self.log_path)
            why = ready.get("error") if ready else f"no ready line within {start_timeout} s"
            raise RuntimeError(f"simulated UR at {host} did not start: {why}; its log: "
                               f"{log or '(empty)'}")  # fmt: skip

    def _pump(self) -> None:
        for line in self.proc.stdout:
            self._lines.put(line)
        self._lines.put("")

    def _read(self, timeout: float) -> dict | None:
        try:
            line = self._lines.get(timeout=timeout)
        except queue.Empty:
            return None
        return json.loads(line) if line else None

    def fault(self, command: str, timeout: float = 5.0) -> dict:
        """Send one stdin command (``pstop``, ``silence``...) and return its JSON answer."""
        with self._lock:
            if self.proc.poll() is not None:
                raise RuntimeError(f"simulated UR at {self.host} has exited "
                                   f"({self.proc.returncode}); its log: {self.log()}")  # fmt: skip
            self.proc.stdin.write(command + "\n")
            self.proc.stdin.flush()
            answer = self._read(timeout)
        if answer is None:
            raise RuntimeError(f"simulated UR at {self.host}: no answer to {command!r} within "
                               f"{timeout} s")  # fmt: skip
        return answer

    def state(self) -> dict:
        return self.fault("state")

    def log(self) -> str:
        """The end of the controller's stderr."""
        with contextlib.suppress(OSError):
            return Path(self.log_path).read_text(errors="replace")[-4000:]
        return ""

    def stop(self, timeout: float = 5.0, keep_log: bool | None = None) -> None:
        """Quit (closing stdin), kill if it does not; remove the log unless kept."""
        if self.proc.poll() is None:
            with contextlib.suppress(OSError, ValueError):
                self.proc.stdin.close()
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout)
        if not (self.keep_log if keep_log is None else keep_log):
            with contextlib.suppress(OSError):
                os.unlink(self.log_path)

    def __enter__(self) -> ControllerProcess:
        return self

    def __exit__(self, *exc) -> None:
        self.stop()


def _q0(text: str) -> tuple[float, ...]:
    try:
        q = tuple(float(x) for x in text.split(","))
    except ValueError:
        q = ()
    if len(q) != 6 or not all(math.isfinite(x) and abs(x) <= 2 * math.pi for x in q):
        raise argparse.ArgumentTypeError(f"--q0 {text!r}: expected six joint angles in rad "
                                         "within +-2 pi, comma-separated")  # fmt: skip
    return q


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    p.add_argument("--host", default="127.0.0.11", help="the address to bind (loopback)")
    p.add_argument("--q0", type=_q0, default=DEFAULT_Q0, help="joints at start, rad")
    p.add_argument("--unlock-delay", type=float, default=5.0,
                   help="s after a protective stop before it can be unlocked")  # fmt: skip
    p.add_argument("--verbose", action="store_true", help="log the protocol to stderr")
    p.add_argument("--motion-speedup", type=float, default=1.0,
                   help="the arm moves this many times faster than real time (tests)")  # fmt: skip
    a = p.parse_args(argv)
    if not 0.1 <= a.motion_speedup <= 20.0:
        p.error(f"--motion-speedup {a.motion_speedup}: expected 0.1 to 20")
    ctl = SimulatedController(a.host, a.q0, a.unlock_delay, a.verbose, a.motion_speedup)
    try:
        ctl.listen()
    except OSError as e:
        print(json.dumps({"error": str(e)}), flush=True)
        return 1
    print(json.dumps({"ready": a.host, "pid": os.getpid()}), flush=True)
    ctl.serve(sys.stdin.fileno())
    return 0


if __name__ == "__main__":
    sys.exit(main())

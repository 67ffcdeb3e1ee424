"""One UR5 (CB3) behind ``devices.Arm``, driven through ur_rtde: one control, one receive and
one IO interface per arm.

Usage::

    arm = UR5Arm("left", cell.arms["left"], tcp_offset=(0, 0, 0.15, 0, 0, 0))  # connects
    arm.state()                     # ArmState; never raises (connected=False once data stops)
    arm.move_linear(np.array([[-0.3, -0.2, 0.3]]), speed=0.3, acc=1.0)   # cell frame, blocking
    arm.stop()
    arm.set_digital_out(5, True)    # standard DO5 (the pump on the blower arm)
    arm.set_tool_digital_out(0, True)   # tool DO0 (an RG2)
    arm.recover()                   # after a protective stop: unlock, re-upload the script
    arm.close()

ur_rtde is the ``robot`` extra (``pip install -e ".[robot]"``), imported when an arm
connects, so the base install works without it. The real controller and
``services.robot_bridge.simulated.ur_controller`` are driven the same way.

Frames: the cell file's ``ArmSpec`` places the controller's base frame (the one
``getActualTCPPose`` reports in) at ``base`` turned by ``yaw_deg`` about the vertical. Tool
points go to the controller in that frame with the tool pointing down (its z along -z of the
cell, its x at ``tool_yaw_deg`` from the cell's x); ``ArmState.tcp`` comes back in the cell
frame. The TCP is the controller's: ``tcp_offset`` (flange to tool tip, a UR pose) sets it
with ``setTcp`` at connect and after ``recover()``; without it the installation's TCP must be
the tool tip.

Moves: a single point is ``moveL(pose, speed, acc, asynchronous=True)``, several are
``moveL(path, asynchronous=True)`` (ur_rtde re-uploads its script with the path; ``blend`` m
of blend at each waypoint, 0: a stop at each). The arm then follows the move itself every
``POLL_S``: the async progress register says when it is done; a protective stop raises
ProtectiveStop and an emergency stop EmergencyStop within a control cycle; no data for
``lost_after`` s (ur_rtde keeps returning the last state once the controller is gone, so the
age of the controller's timestamp is what tells) raises NotConnected; no end by twice the
profile's time raises DeviceTimeout after a stopL. Every ur_rtde call that may block
(constructors, commands: ur_rtde waits up to 300 s for some, and forever for a script that
never starts) runs in a worker thread bounded by ``connect_timeout`` / ``call_timeout``; one
that overruns leaves the arm "wedged" (every later command raises NotConnected until
``connect()``). ``close()`` disconnects; the ur_rtde objects themselves are kept until the
process ends, as their destructors can block or abort it (``_keep``). Errors name the arm,
the call and the value. One thread drives an arm (the supervisor's); ``state()`` may be
called from any.

``watchdog_hz``: ``setWatchdog`` at connect, so the controller stops the program when the
bridge falls silent for 1/f s; moves kick it, and between moves ``heartbeat()`` must be
called at least that often.
"""

from __future__ import annotations

import ctypes
import math
import socket
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace

import numpy as np
import numpy.typing as npt

from services.robot_bridge.cell_file import ArmSpec
from services.robot_bridge.devices import (
    Arm,
    ArmState,
    DeviceError,
    DeviceTimeout,
    EmergencyStop,
    NotConnected,
    OutOfLimits,
    ProgramStopped,
    ProtectiveStop,
)
from shared.validation import ConfigError

STATE_FIELDS = ["timestamp", "actual_q", "actual_TCP_pose", "actual_digital_output_bits",
                "robot_mode", "safety_status_bits", "runtime_state"]  # fmt: skip
"""What the receive interface subscribes (ur_rtde's getters of anything else would raise)."""
PROTECTIVE_STOPPED_BIT, EMERGENCY_STOPPED_BIT = 2, 7
"""Bits of safety_status_bits."""
PLAYING = 2
"""runtime_state while the control script runs."""
ROBOT_MODES = {3: "POWER_OFF", 4: "POWER_ON", 5: "IDLE", 6: "BACKDRIVE", 7: "RUNNING"}
TOOL_SPEED_MAX, TOOL_ACC_MAX = 3.0, 150.0
"""ur_rtde's limits on moveL's speed (m/s) and acceleration (m/s^2)."""
TOOL_OUTPUT_BIT = 16
"""actual_digital_output_bits: standard outputs 0-7, configurable 8-15, tool 16-17."""
DASHBOARD_PORT = 29999
POLL_S = 0.002
"""How often a move is followed, s (state arrives every 8 ms at 125 Hz)."""
OUTPUT_TIMEOUT = 0.25
"""How long a digital output may take to show in the controller's state, s."""


def _ur_rtde():
    """ur_rtde's three modules, imported on first use (the ``robot`` extra)."""
    try:
        import rtde_control
        import rtde_io
        import rtde_receive
    except ImportError as e:
        raise ImportError(f"the UR5 backend needs ur_rtde ({e}): install the robot extra, "
                          'pip install -e ".[robot]"') from e  # fmt: skip
    return rtde_control, rtde_receive, rtde_io


@dataclass(frozen=True)
class BaseFrame:
    """An arm's controller base frame in the cell frame: its origin and yaw about z."""

    origin: tuple[float, float, float]
    yaw: float
    """rad."""

    @classmethod
    def of(cls, spec: ArmSpec) -> BaseFrame:
        x, y, z = (float(v) for v in spec.base)
        return cls((x, y, z), math.radians(spec.yaw_deg))

    def _rz(self, angle: float) -> npt.NDArray[np.float64]:
        c, s = math.cos(angle), math.sin(angle)
        return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])

    def to_base(self, point: npt.ArrayLike) -> npt.NDArray[np.float64]:
        """A cell-frame point in the base frame."""
        return self._rz(-self.yaw) @ (np.asarray(point, np.float64) - self.origin)

    def to_cell(self, point: npt.ArrayLike) -> npt.NDArray[np.float64]:
        """A base-frame point in the cell frame."""
        return np.asarray(self.origin) + self._rz(self.yaw) @ np.asarray(point, np.float64)

    def rotvec_in_base(self, rotation: npt.ArrayLike) -> list[float]:
        """The rotation vector, in the base frame, of a tool whose axes in the cell frame are
        the columns of ``rotation`` (3 x 3)."""
        import cv2

        r = self._rz(-self.yaw) @ np.asarray(rotation, np.float64)
        return [float(x) for x in cv2.Rodrigues(r)[0].ravel()]

    def tool_down(self, tool_yaw: float = 0.0) -> list[float]:
        """The rotation vector, in the base frame, of the tool pointing down (its z along -z)
        with its x at ``tool_yaw`` rad from the cell's x: Rz(tool_yaw - yaw) Rx(pi), a half
        turn about the horizontal axis at half that angle."""
        half = (tool_yaw - self.yaw) / 2
        return [math.pi * math.cos(half), math.pi * math.sin(half), 0.0]


class _ArrivalClock:
    """This host's monotonic time at which the controller's state was current: its timestamp
    plus the smallest (host - controller) offset seen. A state that stops changing (the
    controller is gone; ur_rtde keeps returning it) then ages in real time, however rarely
    it is read. The offset may grow by ``DRIFT`` s/s to follow the two clocks apart."""

    DRIFT = 1e-4

    def __init__(self) -> None:
        self.offset: float | None = None
        self.stamp = self.at = 0.0

    def arrival(self, stamp: float, now: float) -> float:
        if self.offset is None or stamp < self.stamp:  # first state, or a restarted controller
            self.offset = now - stamp
        else:
            self.offset = min(self.offset + self.DRIFT * (now - self.at), now - stamp)
        self.stamp, self.at = stamp, now
        return stamp + self.offset


def _keep(iface):
    """Keep a ur_rtde interface for good: its destructor never runs. ur_rtde's destructors
    sleep 0.5 s holding the GIL (every thread of the bridge stops), and the IO interface's
    sends an RTDE pause and waits for the answer, which with the controller gone aborts the
    process (a C++ exception in a destructor) or blocks it forever. The OS closes the
    sockets at exit."""
    ctypes.pythonapi.Py_IncRef(ctypes.py_object(iface))
    return iface


def _disconnect(ifaces: list, timeout: float) -> None:
    """Disconnect ur_rtde interfaces in parallel, for at most ``timeout`` s."""
    workers = [threading.Thread(target=_quietly, args=(i.disconnect,), daemon=True,
                                name="ur5-disconnect") for i in ifaces]  # fmt: skip
    for w in workers:
        w.start()
    deadline = time.monotonic() + timeout
    for w in workers:
        w.join(max(0.0, deadline - time.monotonic()))


def _quietly(fn: Callable[[], object]) -> None:
    try:
        fn()
    except Exception:
        pass  # a controller that went away while it was being disconnected


def _check_number(field: str, value: object, lo: float, hi: float, unit: str) -> float:
    ok = isinstance(value, int | float) and not isinstance(value, bool) and lo < value <= hi
    if not ok or not math.isfinite(float(value)):
        raise ConfigError(f"{field} = {value!r}: expected a number in ({lo}, {hi}] {unit}")
    return float(value)


class UR5Arm(Arm):
    """A UR5 on ur_rtde; connects on construction (NotConnected when it cannot)."""

    def __init__(
        self,
        name: str,
        spec: ArmSpec,
        *,
        tcp_offset: Sequence[float] | None = None,
        tool_yaw_deg: float = 0.0,
        blend: float = 0.0,
        watchdog_hz: float | None = None,
        lost_after: float = 0.3,
        connect_timeout: float = 20.0,
        call_timeout: float = 5.0,
        arrive_tol: float = 0.005,
        stop_acc: float = 4.0,
        read_only: bool = False,
    ) -> None:
        where = f"UR5Arm {name}"
        self.read_only = bool(read_only)
        """Only the receive interface (state and outputs, no commands): takes no control of
        the controller (the control interface would replace the program it runs)."""
        if tcp_offset is not None:
            off = np.asarray(tcp_offset, np.float64)
            if off.shape != (6,) or not np.all(np.isfinite(off)) or np.linalg.norm(off[:3]) > 1:
                raise ConfigError(f"{where} tcp_offset = {tcp_offset!r}: expected a UR pose "
                                  "[x, y, z, rx, ry, rz] of the tool tip on the flange, within "
                                  "1 m")  # fmt: skip
            tcp_offset = off.tolist()
        self.name, self.spec, self.tcp_offset = name, spec, tcp_offset
        self.frame = BaseFrame.of(spec)
        self.tool_yaw = math.radians(_check_number(f"{where} tool_yaw_deg", tool_yaw_deg,
                                                   -360.0, 360.0, "deg"))  # fmt: skip
        self.blend = 0.0 if blend == 0 else _check_number(f"{where} blend", blend, 0, 0.2, "m")
        self.watchdog_hz = None if watchdog_hz is None else _check_number(
            f"{where} watchdog_hz", watchdog_hz, 0, 125.0, "Hz")  # fmt: skip
        self.lost_after = _check_number(f"{where} lost_after", lost_after, 0, 10.0, "s")
        self.connect_timeout = _check_number(f"{where} connect_timeout", connect_timeout, 0,
                                             300.0, "s")  # fmt: skip
        self.call_timeout = _check_number(f"{where} call_timeout", call_timeout, 0, 300.0, "s")
        self.arrive_tol = _check_number(f"{where} arrive_tol", arrive_tol, 0, 0.1, "m")
        self.stop_acc = _check_number(f"{where} stop_acc", stop_acc, 0, TOOL_ACC_MAX, "m/s^2")
        self._recv = self._ctrl = self._io = None
        self._lock = threading.RLock()
        """Held around every call of the control and IO interfaces: the supervisor's heartbeat
        thread kicks the watchdog between the bridge's own calls (ur_rtde's interfaces are not
        safe to call from two threads at once)."""
        self._wedged: str | None = None
        self._clock = _ArrivalClock()
        self._last_kick = 0.0
        self._last = ArmState(name, False, (0.0,) * 6, spec.base, -math.inf)
        self.connect()

    # ---------------------------------------------------------------- connection
    def connect(self) -> None:
        """Open the receive, control (uploads the control script) and IO interfaces, then set
        the TCP offset and the watchdog (after closing the interfaces open before, so this
        also reconnects). NotConnected (DeviceTimeout) when the controller does not answer
        (in time)."""
        control, receive, io = _ur_rtde()
        self.close()
        host = self.spec.host
        made: list = []

        def make():
            try:
                made.append(_keep(receive.RTDEReceiveInterface(host, -1.0, STATE_FIELDS)))
                if self.read_only:
                    return [made[0], None, None]
                made.append(_keep(control.RTDEControlInterface(host)))
                made.append(_keep(io.RTDEIOInterface(host)))
            except BaseException:
                _disconnect(made, self.call_timeout)
                raise
            return made

        what = (f"connecting to the controller at {host} (RTDE 30004, dashboard 29999, script "
                "30003)")  # fmt: skip
        with self._lock:
            self._wedged = None
            self._recv, self._ctrl, self._io = self._bounded(what, make, self.connect_timeout)
            self._clock = _ArrivalClock()
            self._configure()
            self._last = self.state()

    def _configure(self) -> None:
        if self.read_only:
            return
        if self.tcp_offset is not None:
            self._expect("setTcp", self._command("setTcp", "setTcp", self.tcp_offset))
            self._next_package()
        if self.watchdog_hz is not None:
            self._expect("setWatchdog", self._command("setWatchdog", "setWatchdog",
                                                      self.watchdog_hz))  # fmt: skip
            self._last_kick = time.monotonic()

    def close(self) -> None:
        """Disconnect the three interfaces, unless the controller is gone or the driver
        wedged (the IO interface's disconnect waits for an answer: see ``_keep``)."""
        live = self.state().connected
        with self._lock:
            ifaces = [i for i in (self._ctrl, self._io, self._recv) if i is not None]
            self._recv = self._ctrl = self._io = None
            self._last = replace(self._last, connected=False)
        if live:
            _disconnect(ifaces, self.call_timeout)

    def __enter__(self) -> UR5Arm:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _bounded(self, what: str, fn: Callable, timeout: float, *args):
        """``fn(*args)`` in a worker thread (ur_rtde releases the GIL in its calls), given up
        after ``timeout`` s: the arm is then wedged. ur_rtde's RuntimeError (a lost or refused
        connection) becomes NotConnected, its ValueError (a value out of its range)
        OutOfLimits."""
        box: dict[str, object] = {}

        def run() -> None:
            try:
                box["value"] = fn(*args)
            except BaseException as e:
                box["error"] = e

        worker = threading.Thread(target=run, daemon=True, name=f"ur5-{self.name}")
        worker.start()
        worker.join(timeout)
        if worker.is_alive():
            self._wedged = f"{what} did not return within {timeout} s"
            raise DeviceTimeout(f"arm {self.name}: {self._wedged}; the driver may hang on "
                                "it, so the arm takes no more commands until connect() (the "
                                "controller refuses its registers while that call holds "
                                "them: restart the bridge if it does)")  # fmt: skip
        err = box.get("error")
        if isinstance(err, ValueError):
            raise OutOfLimits(f"arm {self.name}: {what}: {err}") from err
        if isinstance(err, RuntimeError):
            raise NotConnected(f"arm {self.name}: {what}: {err}") from err
        if isinstance(err, BaseException):
            raise DeviceError(f"arm {self.name}: {what}: {type(err).__name__}: {err}") from err
        return box.get("value")

    def _command(self, what: str, method: str, *args, iface: str = "_ctrl"):
        """A bounded call of one of the control (or IO) interface's methods."""
        target = getattr(self, iface)
        if target is None:
            why = ("a read-only connection (state only)" if self.read_only and self._recv
                   else "not connected (closed, or connect() failed)")  # fmt: skip
            raise NotConnected(f"arm {self.name}: {what}: {why}")
        with self._lock:
            if self._wedged:
                raise NotConnected(f"arm {self.name}: {what}: the driver is wedged "
                                   f"({self._wedged}): connect() again")  # fmt: skip
            return self._bounded(what, getattr(target, method), self.call_timeout, *args)

    def _progress(self):
        """The control interface's async operation progress (under the lock)."""
        with self._lock:
            return self._ctrl.getAsyncOperationProgressEx()

    def _expect(self, what: str, ok: object) -> None:
        """A command ur_rtde answered False: raise what the state says happened."""
        if ok is False:
            raise self._failure(what, self.state(), f"ur_rtde's {what} returned False")

    # ---------------------------------------------------------------- state
    def state(self) -> ArmState:
        """The last state from the controller; never raises. ``connected`` is False when an
        interface lost its connection, the driver is wedged, or the controller's timestamp is
        more than ``lost_after`` s old; ``received`` says how old the state is."""
        recv, ctrl = self._recv, self._ctrl
        if recv is None or (ctrl is None and not self.read_only):
            return self._last
        try:
            now = time.monotonic()
            stamp = recv.getTimestamp()
            q, pose = tuple(recv.getActualQ()), recv.getActualTCPPose()
            bits, runtime = recv.getSafetyStatusBits(), recv.getRuntimeState()
            live = (recv.isConnected() and (ctrl is None or ctrl.isConnected())
                    and self._wedged is None)  # fmt: skip
            received = self._clock.arrival(stamp, now)
            st = ArmState(self.name, live and now - received <= self.lost_after, q,
                          tuple(float(x) for x in self.frame.to_cell(pose[:3])), received,
                          bool(bits >> PROTECTIVE_STOPPED_BIT & 1),
                          bool(bits >> EMERGENCY_STOPPED_BIT & 1), runtime == PLAYING)  # fmt: skip
        except Exception:
            st = replace(self._last, connected=False)
        self._last = st
        return st

    def _next_package(self, timeout: float = 0.1) -> None:
        """Wait for the receive interface's next package: its state is then at least as new as
        what the control interface saw when its command returned (the two connections' data
        may be a cycle apart)."""
        stamp, deadline = self._recv.getTimestamp(), time.monotonic() + timeout
        while self._recv.getTimestamp() == stamp and time.monotonic() < deadline:
            time.sleep(POLL_S)

    def digital_out(self, output: int) -> bool:
        """Standard digital output ``output`` as the controller last reported it."""
        return self._output_bit(output)

    def tool_digital_out(self, output: int) -> bool:
        """Tool digital output ``output`` (0-1, e.g. the RG2's) as last reported."""
        return self._output_bit(TOOL_OUTPUT_BIT + output)

    def _output_bit(self, bit: int) -> bool:
        recv = self._recv
        if recv is None:
            raise NotConnected(f"arm {self.name}: not connected")
        return bool(recv.getActualDigitalOutputBits() >> bit & 1)

    def _failure(self, what: str, st: ArmState, detail: str = "") -> DeviceError:
        """The typed error for a state that stops ``what`` (DeviceError when none explains)."""
        at = f"arm {self.name}: {what}"
        if not st.connected:
            age = time.monotonic() - st.received
            why = (f"the driver is wedged ({self._wedged})" if self._wedged
                   else f"no state from the controller for {age:.2f} s (limit {self.lost_after}"
                   " s)" if age > self.lost_after else "a connection is lost")  # fmt: skip
            return NotConnected(f"{at}: {why}: the controller at {self.spec.host} may be gone")
        if st.emergency_stop:
            return EmergencyStop(f"{at}: emergency stop: reset it on the cell, power on and "
                                 "release the brakes, then recover()")  # fmt: skip
        if st.protective_stop:
            return ProtectiveStop(f"{at}: protective stop: clear its cause, then recover() "
                                  "(unlock, re-upload the control script)")  # fmt: skip
        if not st.program_running:
            mode = self._mode()
            return ProgramStopped(f"{at}: the control script is not running (robot mode {mode}; "
                               "stopped from the pendant or dashboard, by the watchdog, or a "
                               "script error): recover() re-uploads it")  # fmt: skip
        return DeviceError(f"{at}: {detail or 'failed'} (the arm is connected and running)")

    def robot_mode(self) -> str:
        """The controller's robot mode by name (RUNNING, IDLE, POWER_OFF, ...; "unknown")."""
        return self._mode()

    def _mode(self) -> str:
        try:
            m = self._recv.getRobotMode()
        except Exception:
            return "unknown"
        return ROBOT_MODES.get(m, str(m))

    def _live(self, what: str) -> ArmState:
        """The state, raising unless the arm can take a command now."""
        if self.read_only:
            raise NotConnected(f"arm {self.name}: {what}: a read-only connection (state only)")
        st = self.state()
        if not st.connected or st.emergency_stop or st.protective_stop or not st.program_running:
            raise self._failure(what, st)
        return st

    # ---------------------------------------------------------------- motion
    def move_linear(
        self,
        path: npt.NDArray[np.float64],
        speed: float,
        acc: float,
        orientation: npt.NDArray[np.float64] | None = None,
    ) -> None:
        """Move the tool tip through ``path`` ((N, 3) cell-frame points, m), the tool pointing
        down (or with its axes ``orientation``, 3 x 3 in the cell frame), at ``speed`` m/s and
        ``acc`` m/s^2; returns when it is at the last point."""
        pts = np.asarray(path, np.float64)
        if pts.size == 0 or pts.size % 3 or not np.all(np.isfinite(pts)):
            raise OutOfLimits(f"arm {self.name}: path {pts.tolist()!r}: expected finite "
                              "(x, y, z) points in m")  # fmt: skip
        pts = pts.reshape(-1, 3)
        for field, value, hi, unit in (("speed", speed, TOOL_SPEED_MAX, "m/s"),
                                       ("acceleration", acc, TOOL_ACC_MAX, "m/s^2")):  # fmt: skip
            if not (isinstance(value, int | float) and 0 < value <= hi):
                raise OutOfLimits(f"arm {self.name}: {field} {value!r} {unit}: expected in "
                                  f"(0, {hi}] (ur_rtde's limit)")  # fmt: skip
        what = f"moveL to {pts[-1].round(4).tolist()}" + (f" via {len(pts) - 1} points"
                                                          if len(pts) > 1 else "")  # fmt: skip
        st = self._live(what)
        rot = (self.frame.tool_down(self.tool_yaw) if orientation is None
               else self.frame.rotvec_in_base(orientation))  # fmt: skip
        poses = [[*self.frame.to_base(p).tolist(), *rot] for p in pts]
        op0 = self._progress().operationId()
        if len(poses) == 1:
            ok = self._command(what, "moveL", poses[0], float(speed), float(acc), True)
        else:
            path_ = [[*p, float(speed), float(acc), self.blend] for p in poses]
            path_[-1][-1] = 0.0
            ok = self._command(what, "moveL", path_, True)
        self._expect(what, ok)
        legs = np.diff(np.vstack([st.tcp, pts]), axis=0)
        profile = float(sum(np.linalg.norm(legs, axis=1) / speed + speed / acc))
        self._follow(what, op0, pts[-1], path=len(poses) > 1, limit=2 * profile + 2.0)

    def unreachable(self, path: npt.NDArray[np.float64], orientation=None) -> str:
        """The UR5's DH kinematics (``services.robot_bridge.kinematics``): each point's pose
        solved from the arm's joints (then from the previous point's solution), as a
        controller's linear move solves it; "" with no tool offset set (the controller's TCP
        is not known here). The real controller's own solver may take a few poses at the
        edge of the reach that this refuses."""
        from services.robot_bridge.kinematics import pose_to_matrix, rotvec_to_matrix, solve_ik

        if self.tcp_offset is None:
            return ""
        rot = rotvec_to_matrix(self.frame.tool_down(self.tool_yaw) if orientation is None
                               else self.frame.rotvec_in_base(orientation))  # fmt: skip
        tcp = pose_to_matrix(self.tcp_offset)
        q = self.state().q
        for p in np.asarray(path, np.float64).reshape(-1, 3):
            goal = np.eye(4)
            goal[:3, :3], goal[:3, 3] = rot, self.frame.to_base(p)
            q = solve_ik(goal, q, tcp)
            if q is None:
                axes = "down" if orientation is None else "at the move's orientation"
                return (f"arm {self.name}: ({p[0]:.3f}, {p[1]:.3f}, {p[2]:.3f}) with the tool "
                        f"{axes}: no joint solution from the arm's joints (out of the UR5's "
                        "reach)")  # fmt: skip
        return ""

    def _follow(self, what: str, op0: int, target, path: bool, limit: float) -> None:
        """Wait for the async move to end, raising as soon as the state says it cannot."""
        start, seen = time.monotonic(), False
        while True:
            st = self._live(what)
            status = self._progress()
            running = status.isAsyncOperationRunning()
            seen |= running
            near = float(np.linalg.norm(np.asarray(st.tcp) - target)) <= self.arrive_tol
            if not running and (seen or (not path and (status.operationId() != op0 or near))):
                break
            if time.monotonic() - start > limit:
                self._stop_quietly()
                raise DeviceTimeout(f"arm {self.name}: {what}: not done after {limit:.1f} s "
                                    "(twice its profile's time); stopped")  # fmt: skip
            self.heartbeat()
            time.sleep(POLL_S)
        self._arrived(what, target)

    def _arrived(self, what: str, target) -> None:
        """The move ended: the tool must be at the target (the receive interface's state may
        be a cycle behind the control interface's, so look for up to 0.1 s)."""
        deadline = time.monotonic() + 0.1
        while True:
            st = self.state()
            off = float(np.linalg.norm(np.asarray(st.tcp) - target))
            if off <= self.arrive_tol:
                return
            if time.monotonic() > deadline:
                raise self._failure(what, st, f"the move ended {off * 1e3:.1f} mm from its "
                                    f"target (tolerance {self.arrive_tol * 1e3:.1f} mm): "
                                    "stopped by the pendant or another client?")  # fmt: skip
            time.sleep(POLL_S)

    def stop(self) -> None:
        """stopL now (also when no move runs). A controller that already stopped the arm (a
        protective or emergency stop, the script not running) is left as it is."""
        st = self.state()
        if not st.connected:
            raise self._failure("stopL", st)
        if st.protective_stop or st.emergency_stop or not st.program_running:
            return
        ok = self._command("stopL", "stopL", self.stop_acc, False)
        st = self.state()
        if ok is False and st.connected and st.program_running and not (
                st.protective_stop or st.emergency_stop):  # fmt: skip
            raise self._failure("stopL", st, "ur_rtde's stopL returned False")

    def _stop_quietly(self) -> None:
        try:
            self.stop()
        except DeviceError:
            pass  # the caller raises what went wrong first

    def heartbeat(self) -> None:
        """Kick the controller's watchdog (with ``watchdog_hz``) if a fifth of its period passed
        (the supervisor's heartbeat thread calls this four times a period, a move's wait loop
        every poll)."""
        if self.watchdog_hz is None:
            return
        now = time.monotonic()
        if now - self._last_kick >= 0.2 / self.watchdog_hz:
            self._last_kick = now
            self._command("kickWatchdog", "kickWatchdog")

    # ---------------------------------------------------------------- outputs
    def set_digital_out(self, output: int, on: bool) -> None:
        """Set standard digital output ``output`` (0-7) and wait until the controller reports
        it (DeviceTimeout after ``OUTPUT_TIMEOUT``)."""
        self._set_output("standard digital output", output, 8, on, "setStandardDigitalOut", output)

    def set_tool_digital_out(self, output: int, on: bool) -> None:
        """Set tool digital output ``output`` (0-1), e.g. the RG2's, and wait for it."""
        bit = TOOL_OUTPUT_BIT + output if isinstance(output, int) else -1
        self._set_output("tool digital output", output, 2, on, "setToolDigitalOut", bit)

    def _set_output(self, kind: str, output: int, count: int, on: bool, method: str,
                    bit: int) -> None:  # fmt: skip
        if isinstance(output, bool) or not isinstance(output, int) or not 0 <= output < count:
            raise OutOfLimits(f"arm {self.name}: {kind} {output!r}: expected 0-{count - 1}")
        what = f"{kind} {output} {'on' if on else 'off'}"
        st = self.state()
        if not st.connected:
            raise self._failure(what, st)
        ok = self._command(what, method, output, bool(on), iface="_io")
        if ok is False:
            raise self._failure(what, self.state(), f"ur_rtde's {method} returned False")
        deadline = time.monotonic() + OUTPUT_TIMEOUT
        while self._output_bit(bit) != bool(on):
            if time.monotonic() > deadline:
                raise DeviceTimeout(f"arm {self.name}: {what}: the controller still reports "
                                    f"it {'off' if on else 'on'} {OUTPUT_TIMEOUT} s "
                                    "later")  # fmt: skip
            time.sleep(POLL_S)

    # ---------------------------------------------------------------- recovery
    def dashboard(self, command: str, timeout: float = 2.0) -> str:
        """One dashboard server command (port 29999) and its answer line."""
        what = f"dashboard {command!r}"
        try:
            with socket.create_connection((self.spec.host, DASHBOARD_PORT), timeout) as s:
                f = s.makefile("rw", encoding="utf-8", newline="\n")
                f.readline()  # "Connected: Universal Robots Dashboard Server"
                f.write(command + "\n")
                f.flush()
                answer = f.readline()
        except OSError as e:
            raise NotConnected(f"arm {self.name}: {what}: {e}") from e
        if not answer:
            raise NotConnected(f"arm {self.name}: {what}: the dashboard closed the connection")
        return answer.strip()

    def recover(self, timeout: float = 5.0) -> None:
        """After a protective stop (once its cause is cleared) or a stopped script: unlock the
        protective stop, close the safety popup, re-upload the control script, set the TCP and
        the watchdog again. An emergency stop needs the cell reset first (EmergencyStop)."""
        if self._recv is not None:
            self._next_package()  # judge by the state after what the operator just did
        st = self.state()
        if not st.connected or st.emergency_stop:
            raise self._failure("recover", st)
        if st.protective_stop:
            answer = self.dashboard("unlock protective stop")
            if answer != "Protective stop releasing":
                raise ProtectiveStop(f"arm {self.name}: recover: the controller did not unlock "
                                     f"the protective stop: {answer!r}")  # fmt: skip
            self._await("the protective stop to clear", lambda s: not s.protective_stop, timeout)
        self.dashboard("close safety popup")
        self._expect("reuploadScript", self._command("reuploadScript", "reuploadScript"))

        def running(st: ArmState) -> bool:  # ur_rtde's commands check the control interface's
            with self._lock:  # own copy of the state
                return st.program_running and self._ctrl.isProgramRunning()

        self._await("the control script to run", running, timeout)
        self._configure()

    def _await(self, what: str, done: Callable[[ArmState], bool], timeout: float) -> None:
        deadline = time.monotonic() + timeout
        while not done(st := self.state()):
            if not st.connected:
                raise self._failure(f"recover: waiting for {what}", st)
            if time.monotonic() > deadline:
                raise DeviceTimeout(f"arm {self.name}: recover: no sign of {what} within "
                                    f"{timeout} s")  # fmt: skip
            time.sleep(POLL_S)

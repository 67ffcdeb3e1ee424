"""The UR5 backend against simulated UR controllers: the real ur_rtde client (its control,
receive and IO interfaces) on loopback, one controller process per arm (127.0.0.11 for the
left arm, 127.0.0.12 for the right; nothing on 127.0.0.13, the missing controller). What is
checked: state and forward kinematics, moves in the cell frame (a point, a path, through the
safety supervisor), digital outputs read back, a protective stop seen within a control cycle
and recovered, an emergency stop and the power-on path back, the controller's watchdog, a
controller that disappears (and reboots), a missing one."""

from __future__ import annotations

import importlib.util
import math
import sys
import threading
import time

import numpy as np
import pytest

from services.robot_bridge.backends.ur5 import BaseFrame, UR5Arm
from services.robot_bridge.cell_file import parse_cell
from services.robot_bridge.devices import (
    Arm,
    ArmState,
    DeviceError,
    EmergencyStop,
    NotConnected,
    OutOfLimits,
    ProtectiveStop,
)
from services.robot_bridge.safety import Supervisor
from services.robot_bridge.simulated.ur_controller import ControllerProcess, rotvec_to_matrix
from shared.envs.ur5 import dh_forward

pytestmark = [
    pytest.mark.integration,
    pytest.mark.skipif(importlib.util.find_spec("rtde_control") is None,
                       reason='ur_rtde is not installed: pip install -e ".[robot]"'),
]  # fmt: skip

HALF_PI = math.pi / 2
Q0 = (math.pi, -HALF_PI, HALF_PI, -HALF_PI, -HALF_PI, -HALF_PI)
"""The arms' joints at start: the flange at (0.487, 0.109, 0.432) in the base frame, the tool
pointing down with its x along the base's x (rotation vector (pi, 0, 0))."""
TOOL = (0.0, 0.0, 0.15, 0.0, 0.0, 0.0)
"""The tool tip 0.15 m along the flange's z (``shared.envs.cell.TOOL_LENGTH``)."""
# max_state_age: 0.2 s instead of 0.05, as this test shares its two cores with other work.
CELL = parse_cell({"arms": {"left": {"host": "127.0.0.11"}, "right": {"host": "127.0.0.12"},
                            "blower": {"host": "127.0.0.13"}},
                   "limits": {"max_state_age": 0.2}})  # fmt: skip
CYCLE = 1 / 125


def tool_tip_in_cell(q, spec) -> np.ndarray:
    """Forward kinematics of q through TOOL, in the cell frame (the reference for state())."""
    t = dh_forward(q)
    return BaseFrame.of(spec).to_cell(t[:3, 3] + TOOL[2] * t[:3, 2])


class After:
    """``fn()`` run ``delay`` s from now on a timer thread (a fault injected mid-move)."""

    def __init__(self, delay: float, fn) -> None:
        self.done, self.value = threading.Event(), None
        timer = threading.Timer(delay, self._run, (fn,))
        timer.daemon = True
        timer.start()

    def _run(self, fn) -> None:
        self.value = fn()
        self.done.set()

    def result(self, timeout: float = 5.0) -> dict:
        assert self.done.wait(timeout), "the injected fault did not return"
        return self.value


@pytest.fixture(scope="module")
def left_ctl():
    with ControllerProcess("127.0.0.11", q0=Q0, unlock_delay=0.3) as ctl:
        yield ctl


@pytest.fixture(scope="module")
def left(left_ctl):
    with UR5Arm("left", CELL.arms["left"], tcp_offset=TOOL) as arm:
        yield arm


@pytest.fixture(scope="module")
def right_ctl():
    with ControllerProcess("127.0.0.12", q0=Q0) as ctl:
        yield ctl


@pytest.fixture(scope="module")
def right(right_ctl):
    # The right arm's base is turned 180 deg: a tool x along the cell's -x keeps the wrist
    # where Q0 has it. The watchdog: 2 Hz, so the test's own pauses do not trip it.
    with UR5Arm("right", CELL.arms["right"], tcp_offset=TOOL, tool_yaw_deg=180,
                watchdog_hz=2.0) as arm:  # fmt: skip
        yield arm


def test_frames_round_trip():
    frame = BaseFrame.of(CELL.arms["right"])  # base (0.75, 0, 0), yaw 180 deg
    p = np.array([0.3, -0.2, 0.25])
    assert np.allclose(frame.to_base(p), [0.45, 0.2, 0.25])
    assert np.allclose(frame.to_cell(frame.to_base(p)), p)
    assert np.allclose(BaseFrame.of(CELL.arms["left"]).tool_down(), [math.pi, 0, 0])


def test_state_is_forward_kinematics_of_q(left, left_ctl):
    st = left.state()
    assert st.connected and st.program_running and not st.protective_stop
    assert time.monotonic() - st.received < 0.1
    assert np.allclose(st.q, Q0, atol=1e-9)
    assert np.allclose(st.tcp, tool_tip_in_cell(st.q, CELL.arms["left"]), atol=1e-6)
    sim = left_ctl.state()["tcp"]  # the controller's own TCP pose, base frame, after setTcp
    assert np.allclose(BaseFrame.of(CELL.arms["left"]).to_cell(sim[:3]), st.tcp, atol=1e-6)
    assert np.allclose(rotvec_to_matrix(sim[3:]), np.diag([1.0, -1.0, -1.0]), atol=1e-6)


def test_move_linear_to_a_point_and_along_a_path(left):
    start = np.asarray(left.state().tcp)
    target = np.array([-0.20, 0.05, 0.25])
    t0 = time.monotonic()
    left.move_linear(target[None], speed=0.25, acc=1.2)
    took = time.monotonic() - t0
    st = left.state()
    assert np.linalg.norm(np.asarray(st.tcp) - target) < 0.002
    assert np.allclose(st.tcp, tool_tip_in_cell(st.q, CELL.arms["left"]), atol=1e-6)
    assert took >= 0.9 * np.linalg.norm(target - start) / 0.25  # speed-limited, not a jump
    path = np.array([[-0.20, 0.12, 0.25], [-0.26, 0.12, 0.30]])
    left.move_linear(path, speed=0.25, acc=1.2)  # moveL(path): the script re-uploaded
    assert np.linalg.norm(np.asarray(left.state().tcp) - path[-1]) < 0.002


def test_a_paced_controller_moves_the_arm_slower(left, left_ctl):
    """``pace F`` (what a simulated world that cannot keep up tells the arms) makes a move take
    at least 1 / F of its time; the state says the pace; a pace out of (0, 1] is refused."""
    for bad in ("0", "1.5", "-0.2", "fast"):
        answer = left_ctl.fault(f"pace {bad}")
        assert not answer["ok"] and f"pace {bad!r}" in answer["error"], answer
        assert "(0, 1]" in answer["error"]
    assert left_ctl.state()["pace"] == 1.0
    assert left_ctl.fault("pace 0.5")["ok"]
    try:
        assert left_ctl.state()["pace"] == 0.5
        start = np.asarray(left.state().tcp)
        target = start + np.array([0.0, -0.06, 0.0])
        t0 = time.monotonic()
        left.move_linear(target[None], speed=0.1, acc=1.2)
        took = time.monotonic() - t0
        assert np.linalg.norm(np.asarray(left.state().tcp) - target) < 0.002
        assert took >= 0.9 * 0.06 / 0.1 / 0.5, took  # at half its speed
    finally:
        assert left_ctl.fault("pace 1")["ok"]
    assert left_ctl.state()["pace"] == 1.0


def test_digital_outputs_read_back(left, left_ctl):
    left.set_digital_out(5, True)
    left.set_tool_digital_out(0, True)
    assert left.digital_out(5) and left_ctl.state()["digital_output_bits"] == (1 << 5) | (1 << 16)
    left.set_digital_out(5, False)
    left.set_tool_digital_out(0, False)
    assert not left.digital_out(5) and left_ctl.state()["digital_output_bits"] == 0
    with pytest.raises(OutOfLimits, match="standard digital output 8: expected 0-7"):
        left.set_digital_out(8, True)


class Parked(Arm):
    """An arm standing still far from the others (the supervisor needs all three)."""

    def __init__(self, name: str, tcp) -> None:
        self.name, self.tcp = name, tuple(tcp)

    def state(self) -> ArmState:
        return ArmState(self.name, True, (0.0,) * 6, self.tcp, time.monotonic())

    def move_linear(self, path, speed, acc) -> None:
        raise AssertionError(f"{self.name} is parked")

    def stop(self) -> None:
        pass

    def set_digital_out(self, output, on) -> None:
        raise AssertionError(f"{self.name} is parked")


def test_supervisor_in_front_of_a_ur5arm(left):
    arms = {"left": left, "right": Parked("right", (0.6, 0.0, 0.4)),
            "blower": Parked("blower", (0.0, -0.8, 0.4))}  # fmt: skip
    sup = Supervisor(CELL, arms)
    target = (-0.22, 0.08, 0.28)
    sup.move_linear("left", [target], speed=0.2, acc=1.0)
    assert np.linalg.norm(np.asarray(left.state().tcp) - target) < 0.002
    assert [c.what for c in sup.log] == ["move_linear"] and sup.log[0].sent
    with pytest.raises(OutOfLimits, match="below the table floor"):
        sup.move_linear("left", [(-0.22, 0.08, -0.01)], speed=0.2, acc=1.0)
    assert len(sup.log) == 1  # refused: nothing sent


def test_protective_stop_mid_move_then_recover(left, left_ctl):
    target = np.array([-0.10, -0.05, 0.25])
    fault = After(0.4, lambda: left_ctl.fault("pstop"))
    with pytest.raises(ProtectiveStop, match=r"arm left: moveL .*protective stop"):
        left.move_linear(target[None], speed=0.1, acc=1.0)
    seen = time.monotonic()
    latency = seen - fault.result()["at"]
    print(f"protective stop raised {latency * 1e3:.1f} ms after it happened")
    assert latency < 4 * CYCLE + 0.05  # within about a control cycle (and a loaded host)
    st = left.state()
    assert st.protective_stop and not st.program_running
    assert np.linalg.norm(np.asarray(st.tcp) - target) > 0.05  # it stopped on the way
    time.sleep(0.3)  # the controller refuses to unlock earlier (--unlock-delay)
    left.recover()
    assert left.state().program_running
    left.move_linear(np.array([[-0.20, 0.05, 0.25]]), speed=0.25, acc=1.2)


def test_emergency_stop_then_power_on_and_recover(left, left_ctl):
    left_ctl.fault("estop")
    with pytest.raises(EmergencyStop, match=r"arm left: moveL .*emergency stop"):
        left.move_linear(np.array([[-0.22, 0.08, 0.28]]), speed=0.25, acc=1.2)
    with pytest.raises(EmergencyStop):
        left.recover()  # not before the cell is reset
    left_ctl.fault("estop release")  # the physical reset
    assert left.dashboard("robotmode") == "Robotmode: POWER_OFF"
    assert left.dashboard("power on") == "Powering on"
    assert left.dashboard("brake release") == "Brake releasing"
    assert left.dashboard("robotmode") == "Robotmode: RUNNING"
    left.recover()
    left.move_linear(np.array([[-0.22, 0.08, 0.28]]), speed=0.25, acc=1.2)


def test_watchdog_stops_a_silent_bridge_and_recover(right):
    for _ in range(30):  # 0.6 s of heartbeats: the program keeps running
        right.heartbeat()
        time.sleep(0.02)
    assert right.state().program_running
    time.sleep(0.8)  # silent for longer than the watchdog's 0.5 s
    assert not right.state().program_running
    with pytest.raises(DeviceError, match="control script is not running"):
        right.move_linear(np.array([[0.25, -0.05, 0.28]]), speed=0.2, acc=1.0)
    right.recover()
    right.move_linear(np.array([[0.25, -0.05, 0.28]]), speed=0.2, acc=1.0)
    assert np.linalg.norm(np.asarray(right.state().tcp) - (0.25, -0.05, 0.28)) < 0.002


def test_a_controller_that_disappears(right, right_ctl):
    fault = After(0.4, lambda: right_ctl.fault("silence"))
    with pytest.raises(NotConnected, match="no state from the controller"):
        right.move_linear(np.array([[0.10, 0.10, 0.25]]), speed=0.1, acc=1.0)
    assert time.monotonic() - fault.result()["at"] < right.lost_after + 0.3
    st = right.state()
    assert not st.connected and time.monotonic() - st.received > right.lost_after
    t0 = time.monotonic()
    with pytest.raises(NotConnected):
        right.move_linear(np.array([[0.25, -0.05, 0.28]]), speed=0.2, acc=1.0)
    with pytest.raises(NotConnected):
        right.set_digital_out(5, True)
    assert time.monotonic() - t0 < 0.5  # refused at once, nothing hangs
    right_ctl.stop()
    with ControllerProcess("127.0.0.12", q0=Q0):  # the controller is back (rebooted)
        right.connect()
        right.move_linear(np.array([[0.25, -0.05, 0.28]]), speed=0.25, acc=1.2)
        assert right.state().connected


def test_a_missing_controller_is_a_clear_error():
    t0 = time.monotonic()
    with pytest.raises(NotConnected, match=r"arm blower: connecting to the controller at "
                       r"127\.0\.0\.13"):  # fmt: skip
        UR5Arm("blower", CELL.arms["blower"], connect_timeout=10.0)
    assert time.monotonic() - t0 < 5.0


def test_without_ur_rtde_the_error_names_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "rtde_control", None)
    with pytest.raises(ImportError, match=r'pip install -e "\.\[robot\]"'):
        UR5Arm("left", CELL.arms["left"])

"""The bridge's grippers over real loopback sockets: the WSG50 backend against the simulated
WSG50 (GCL text protocol: motions, ERR mapped to typed errors, a silent or garbling server,
dropped connections and the fast stop they leave, no server at all), and the RG2 through a
recorded tool output. Each test has its own simulated gripper on an ephemeral port."""

from __future__ import annotations

import socket
import threading
import time
from collections.abc import Iterator

import pytest

from services.robot_bridge.backends.rg2 import RG2Gripper
from services.robot_bridge.backends.wsg50 import (
    HOLDING,
    IDLE,
    NO_PART_FOUND,
    WSG50Error,
    WSG50Gripper,
    WSG50ProtocolError,
)
from services.robot_bridge.cell_file import GripperSpec
from services.robot_bridge.devices import DeviceError, DeviceTimeout, NotConnected
from services.robot_bridge.simulated.wsg50 import ERROR, SimWSG50, travel_time
from shared.validation import ConfigError

pytestmark = pytest.mark.integration

FAST = {"speed": 400.0, "timeout": 0.5, "motion_timeout": 2.0}


@pytest.fixture
def sim() -> Iterator[SimWSG50]:
    s = SimWSG50(port=0, part_width=40.0, default_speed=400.0).start()
    yield s
    s.stop()


def gripper(sim: SimWSG50, **kw) -> WSG50Gripper:
    host, port = sim.address
    return WSG50Gripper.from_spec("left", GripperSpec("wsg50", host, port), **{**FAST, **kw})


def raw(sim: SimWSG50, *lines: str) -> list[str]:
    """Send lines on a fresh connection; one answer line each (then BYE)."""
    with socket.create_connection(sim.address, timeout=2.0) as s:
        f = s.makefile("rw", newline="\n")
        out = []
        for line in lines:
            f.write(line + "\n")
            f.flush()
            out.append(f.readline().strip())
        f.write("BYE()\n")
        f.flush()
        f.readline()
    return out


def test_home_grip_release_move() -> None:
    with SimWSG50(port=0, part_width=40.0, width=70.0, homed=False) as slow:
        g = gripper(slow)
        with pytest.raises(WSG50Error, match=r"GRIP.*ERR GRIP 03.*E_NOT_INITIALIZED"):
            g.close()  # not homed yet
        t0 = time.monotonic()
        g.home()  # 40 mm at the gripper's default 100 mm/s
        assert time.monotonic() - t0 >= 0.9 * travel_time(40.0, 100.0, 5000.0)
        assert g.state().width == pytest.approx(110.0) and g.state().grip_state == IDLE
        g.close()
        st = g.state()
        assert st.connected and st.holding and st.grip_state == HOLDING
        assert st.width == pytest.approx(40.0, abs=0.2)
        assert slow.grip_state == HOLDING and slow.width == pytest.approx(40.0)
        assert "GRIP(40.0)" in slow.log  # the configured force
        n = len(slow.log)
        g.open()  # RELEASE, then MOVE to the open width
        motions = [c for c in slow.log[n:] if not c.endswith("?")]
        assert motions == ["RELEASE(10.0, 400.0)", "MOVE(110.0, 400.0)"]
        assert g.state().width == pytest.approx(110.0) and g.state().grip_state == IDLE
        g.move(25.0)
        assert g.width == pytest.approx(25.0) and slow.width == pytest.approx(25.0)
        g.disconnect()  # BYE: no fast stop
        time.sleep(0.05)
        assert not slow.fast_stop and not g.state().connected
        assert g.state().width == pytest.approx(25.0)  # the last known, while disconnected


def test_grip_on_nothing_shuts_without_error(sim: SimWSG50) -> None:
    sim.part_width = None
    g = gripper(sim, part_width=16.0)
    g.close()  # nominal 16 mm, clamping travel 10: the fingers stop at 6 mm
    assert g.state().grip_state == NO_PART_FOUND and not g.holding
    assert g.width == pytest.approx(6.0)
    assert "GRIP(40.0, 16.0, 400.0)" in sim.log
    g.open()
    assert g.width == pytest.approx(110.0)


def test_err_is_typed_and_names_the_command(sim: SimWSG50) -> None:
    g = gripper(sim)
    with pytest.raises(
        WSG50Error, match=r"MOVE\(500\.0, 400\.0\).*ERR MOVE 28.*E_RANGE_ERROR"
    ) as e:
        g.move(500.0)
    assert isinstance(e.value, DeviceError) and e.value.code == 28
    assert e.value.command == "MOVE(500.0, 400.0)"
    g.close()
    with pytest.raises(WSG50Error, match=r"ERR MOVE 16.*E_ACCESS_DENIED"):
        g.move(60.0)  # holding a part: RELEASE first
    assert raw(sim, "FOO()", "POS?", "MOVE(1, 2, 3)", "GRIP(x)") == [
        "ERR FOO 14", "POS=40.0", "ERR MOVE 15", "ERR GRIP 15"]  # fmt: skip
    with pytest.raises(ConfigError, match=r"force = 200.*expected 5-80 N"):
        WSG50Gripper("left", "127.0.0.1", force=200.0)
    with pytest.raises(ConfigError, match=r"kind = 'rg2'"):
        WSG50Gripper.from_spec("right", GripperSpec("rg2"))


def test_a_silent_server_times_out(sim: SimWSG50) -> None:
    g = gripper(sim, timeout=0.3)
    g.home()
    sim.silent = True
    t0 = time.monotonic()
    with pytest.raises(DeviceTimeout, match=r"no 'ACK MOVE' to MOVE\(50.0, 400.0\) within 0.3 s"):
        g.move(50.0)
    assert 0.25 < time.monotonic() - t0 < 2.0
    assert not g.state().connected  # dropped: late answers cannot pass for the next command's
    t0 = time.monotonic()
    with pytest.raises(DeviceTimeout, match=r"'ACK FSACK'"):
        g.close()  # reconnects, and the fast-stop acknowledgement goes unanswered
    assert time.monotonic() - t0 < 2.0
    sim.silent = False
    g.close()
    assert g.holding


def test_a_motion_without_fin_times_out(sim: SimWSG50) -> None:
    g = gripper(sim, motion_timeout=0.3)
    t0 = time.monotonic()
    with pytest.raises(DeviceTimeout, match=r"no 'FIN MOVE'.*within 0.3 s"):
        g.move(0.0, speed=5.0)  # 110 mm at 5 mm/s: 22 s
    assert time.monotonic() - t0 < 2.0
    time.sleep(0.05)
    assert sim.fast_stop and not sim.moving  # the drop stopped the fingers


def test_garbage_is_a_protocol_error(sim: SimWSG50) -> None:
    g = gripper(sim)
    g.home()
    sim.garbage = True
    with pytest.raises(WSG50ProtocolError, match=r"unexpected answer '~#%&\*! 0xBADF00D.*MOVE"):
        g.move(30.0)
    sim.garbage = False
    g.move(30.0)  # a fresh connection
    assert g.width == pytest.approx(30.0)


def test_a_dropped_connection_needs_and_gets_fsack(sim: SimWSG50) -> None:
    g = gripper(sim)
    g.home()
    sim.drop_clients()
    time.sleep(0.05)
    assert sim.fast_stop and sim.grip_state == ERROR and not g.state().connected
    assert raw(sim, "MOVE(30)", "GRIPSTATE?") == ["ERR MOVE 16", "GRIPSTATE=7"]
    n = len(sim.log)
    g.move(30.0)  # reconnects, acknowledges the fast stop, moves
    assert sim.log[n : n + 2] == ["FSACK()", "MOVE(30.0, 400.0)"]
    assert not sim.fast_stop and sim.width == pytest.approx(30.0)
    # lost during a motion: the waiting command raises at once
    threading.Timer(0.2, sim.drop_clients).start()
    t0 = time.monotonic()
    with pytest.raises(NotConnected, match=r"closed the connection.*during MOVE"):
        g.move(110.0, speed=5.0)
    assert time.monotonic() - t0 < 2.0


def test_stop_ends_a_blocking_close(sim: SimWSG50) -> None:
    g = gripper(sim, part_width=40.0, speed=20.0)  # 70 mm at 20 mm/s: 3.5 s
    threading.Timer(0.3, g.stop).start()
    t0 = time.monotonic()
    with pytest.raises(WSG50Error, match=r"ERR GRIP 19.*E_CMD_ABORTED"):
        g.close()
    assert time.monotonic() - t0 < 2.0
    assert sim.fast_stop and 80.0 < sim.width < 110.0
    n = len(sim.log)
    g.open()  # FSACK first, then back to open
    assert sim.log[n] == "FSACK()"
    assert not sim.fast_stop and g.width == pytest.approx(110.0)


def test_no_server_is_not_connected_quickly() -> None:
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()  # nothing listens there now
    g = WSG50Gripper("left", "127.0.0.1", port, timeout=0.5)
    for call in (g.close, g.open, g.stop):
        t0 = time.monotonic()
        with pytest.raises(NotConnected, match=rf"127.0.0.1:{port}.*cannot connect"):
            call()
        assert time.monotonic() - t0 < 0.5
    st = g.state()
    assert not st.connected and st.width is None and st.grip_state is None


class ToolOutputRecorder:
    """An arm's tool outputs, recorded (the protocol RG2Gripper uses)."""

    def __init__(self, answer: object = True) -> None:
        self.calls: list[tuple[int, bool, float]] = []
        self.answer = answer

    def set_tool_digital_out(self, output: int, on: bool) -> object:
        self.calls.append((output, on, time.monotonic()))
        return self.answer


def test_rg2_through_the_tool_output() -> None:
    arm = ToolOutputRecorder()
    g = RG2Gripper.from_spec("right", GripperSpec("rg2", tool_output=1), arm, actuation_s=0.1)
    assert g.state().closed is None
    t0 = time.monotonic()
    g.close()
    assert time.monotonic() - t0 >= 0.1 and g.state().closed and g.state().settled
    g.open()
    assert [(o, on) for o, on, _ in arm.calls] == [(1, True), (1, False)]
    assert not g.state().closed
    slow = RG2Gripper("right", arm, actuation_s=5.0)
    threading.Timer(0.1, slow.stop).start()
    t0 = time.monotonic()
    with pytest.raises(DeviceError, match=r"close cut short by stop\(\)"):
        slow.close()
    assert time.monotonic() - t0 < 2.0 and arm.calls[-1][:2] == (0, True)
    with pytest.raises(DeviceError, match=r"tool output 0.*did not set the output to False"):
        RG2Gripper("right", ToolOutputRecorder(answer=False), actuation_s=0.0).open()
    with pytest.raises(ConfigError, match=r"expected an object with set_tool_digital_out"):
        RG2Gripper("right", object())
    with pytest.raises(ConfigError, match=r"output = 3: expected 0 or 1"):
        RG2Gripper("right", arm, output=3)

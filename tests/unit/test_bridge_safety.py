"""The robot bridge's cell file and safety supervisor. The devices here are in-memory arms
that follow their commands at once (the protocol-faithful simulated controllers come with the
bridge's drivers); what is tested is what the supervisor refuses, sends and latches."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from services.robot_bridge.cell_file import CellFileError, load_cell_file, parse_cell
from services.robot_bridge.devices import (
    Arm,
    ArmState,
    Blower,
    EmergencyStop,
    Gripper,
    NotConnected,
    OutOfLimits,
    ProtectiveStop,
)
from services.robot_bridge.safety import Supervisor

MINIMAL = {"arms": {"left": {"host": "10.0.0.11"}, "right": {"host": "10.0.0.12"},
                    "blower": {"host": "10.0.0.13"}}}  # fmt: skip


class Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


class MemoryArm(Arm):
    """Moves at once; ``stop_during`` makes the next move end in a protective stop."""

    def __init__(self, name: str, tcp, clock: Clock) -> None:
        self.name, self.tcp, self.clock = name, tuple(tcp), clock
        self.connected, self.protective, self.emergency = True, False, False
        self.moves: list[np.ndarray] = []
        self.stops = 0
        self.outputs: dict[int, bool] = {}
        self.stop_during = False
        self.fresh = True
        self.beats = 0

    def heartbeat(self) -> None:
        self.beats += 1

    def state(self) -> ArmState:
        return ArmState(self.name, self.connected, (0.0,) * 6, self.tcp,
                        self.clock() if self.fresh else self.clock() - 1.0,
                        self.protective, self.emergency)  # fmt: skip

    def move_linear(self, path, speed, acc) -> None:
        self.moves.append(np.asarray(path))
        if self.stop_during:
            self.protective = True
            raise ProtectiveStop(f"arm {self.name}: protective stop")
        self.tcp = tuple(np.asarray(path)[-1])

    def stop(self) -> None:
        self.stops += 1

    def set_digital_out(self, output: int, on: bool) -> None:
        self.outputs[output] = on


class MemoryGripper(Gripper):
    def __init__(self, name: str) -> None:
        self.name, self.calls = name, []

    def close(self) -> None:
        self.calls.append("close")

    def open(self) -> None:
        self.calls.append("open")

    def stop(self) -> None:
        self.calls.append("stop")


class Pump(Blower):
    def __init__(self, arm: MemoryArm, output: int) -> None:
        self.arm, self.output = arm, output

    def set_pump(self, on: bool) -> None:
        self.arm.set_digital_out(self.output, on)

    def pump_on(self) -> bool:
        return self.arm.outputs.get(self.output, False)


def _cell(dry_run: bool = False):
    raw = {"arms": {**MINIMAL["arms"], "left": {"host": "10.0.0.11", "box_max": [1.2, 1.2, 0.6]}}}
    cell = parse_cell(raw)
    clock = Clock()
    arms = {"left": MemoryArm("left", (-0.3, -0.4, 0.3), clock),
            "right": MemoryArm("right", (0.3, -0.4, 0.3), clock),
            "blower": MemoryArm("blower", (0.0, -0.5, 0.05), clock)}  # fmt: skip
    grippers = {"left": MemoryGripper("left"), "right": MemoryGripper("right")}
    pump = Pump(arms["blower"], cell.pump.output)
    return Supervisor(cell, arms, grippers, pump, dry_run=dry_run, clock=clock), arms, clock


# ------------------------------------------------------------------------------ cell file
def test_a_minimal_cell_file_takes_the_papers_cell_and_a_bad_one_names_the_field(
    tmp_path: Path,
) -> None:
    path = tmp_path / "cell.toml"
    path.write_text('[arms.left]\nhost = "10.0.0.11"\n[arms.right]\nhost = "10.0.0.12"\n'
                    '[arms.blower]\nhost = "10.0.0.13"\n[pump]\noutput = 5\n'
                    '[cloths]\nxlarge-rect = [0.9, 0.6]\n')  # fmt: skip
    cell = load_cell_file(path)
    assert cell.arms["left"].base == (-0.75, 0.0, 0.0) and cell.arms["blower"].yaw_deg == 90.0
    assert cell.pump.output == 5 and cell.cloths == {"xlarge-rect": (0.9, 0.6)}
    assert cell.arms["right"].tool_yaw_deg == 180.0  # the base's yaw unless given
    assert cell.arms["blower"].tcp_offset == (0.0, 0.0, 0.15, 0.0, 0.0, 0.0)
    assert cell.arms["blower"].home == (0.0, -0.6, 0.3) and cell.board.squares_x == 7
    assert cell.bag.origin == (0.0, 0.0, 0.0) and cell.bags == {}  # no bag cell
    bag = parse_cell({**MINIMAL, "bag": {"origin": [0, 0.1, 0]}, "bags": {"bag-blue": 0.06}})
    assert bag.bag.origin == (0.0, 0.1, 0.0) and bag.bags == {"bag-blue": 0.06}
    bad = [
        ({"arms": {"left": {"host": "a"}}}, "arms.right: missing"),
        ({**MINIMAL, "limits": {"max_tcp_sped": 0.3}}, "limits.max_tcp_sped: unknown key"),
        ({**MINIMAL, "limits": {"max_tcp_speed": 5.0}}, "above 3.0 m/s"),
        ({**MINIMAL, "limits": {"move_tcp_speed": 0.6}},
         "limits.move_tcp_speed: 0.6: expected at most limits.max_tcp_speed = 0.5"),
        ({**MINIMAL, "limits": {"move_tcp_acc": -1.0}}, "limits.move_tcp_acc: -1.0: expected > 0"),
        (
            {**MINIMAL, "limits": {"max_state_age": "0.1"}},
            "limits.max_state_age: '0.1': expected a finite number",
        ),
        ({**MINIMAL, "pump": {"output": 9}}, "pump.output: 9: expected a standard digital"),
        ({"arms": {**MINIMAL["arms"], "blower": {"host": "10.0.0.11"}}}, "one controller per"),
        (
            {"arms": {**MINIMAL["arms"], "left": {"host": "10.0.0.11", "box_min": [0, 0]}}},
            "arms.left.box_min: [0, 0]: expected [x, y, z]",
        ),
        ({**MINIMAL, "cameras": {"top": {"kind": "opencv"}}}, "cameras.top.device: missing"),
        (
            {**MINIMAL, "cameras": {"top": {"extrinsics": [[1, 0, 0, 0]] * 4}}},
            "last row [1.0, 0.0, 0.0, 0.0]: expected [0, 0, 0, 1]",
        ),
        ({**MINIMAL, "cloths": {"x": [0.9]}}, "cloths.x: [0.9]: expected [width, length]"),
        ({**MINIMAL, "robots": {}}, "robots: unknown section"),
        ({**MINIMAL, "grippers": {"left": {"host": "10.0.0.21", "force": 120}}},
         "grippers.left.force: 120.0: expected 5-80 N"),
        ({**MINIMAL, "cameras": {"top": {"kind": "opencv", "device": "0",
                                         "intrinsics": [600, 600, 320]}}},
         "cameras.top.intrinsics: [600, 600, 320]: expected a list of 4 numbers"),
        ({"arms": {**MINIMAL["arms"], "left": {"host": "10.0.0.11", "tcp_offset": [0, 0, 0.9,
                                                                               0, 0, 0]}}},
         "arms.left.tcp_offset"),
        ({**MINIMAL, "board": {"marker_m": 0.05}}, "board.marker_m: 0.05 with square_m = 0.04"),
        ({**MINIMAL, "board": {"squares_x": 2}}, "board.squares_x: 2: expected 3-30"),
        ({**MINIMAL, "bag": {"origin": [0, 0]}}, "bag.origin: [0, 0]: expected [x, y, z]"),
        ({**MINIMAL, "bag": {"hang_s": 99}}, "bag.hang_s: 99.0: expected 0-60 s"),
        ({**MINIMAL, "bags": {"bag-train": 5}}, "bags.bag-train: 5: expected the bag's open "
                                                "threshold, 0.001-1.0 m^2"),
        ({**MINIMAL, "bags": {"bag-train": "big"}}, "bags.bag-train: 'big': expected a finite"),
    ]  # fmt: skip
    for raw, needle in bad:
        with pytest.raises(CellFileError) as e:
            parse_cell(raw, "cell.toml")
        assert needle in str(e.value) and str(e.value).startswith("cell.toml: "), str(e.value)
    path.write_text("[arms.left\n")
    with pytest.raises(CellFileError, match="not valid TOML"):
        load_cell_file(path)
    with pytest.raises(CellFileError, match="not found"):
        load_cell_file(tmp_path / "none.toml")


# ------------------------------------------------------------------------------ guards
def test_each_guard_refuses_what_it_must_and_nothing_is_sent() -> None:
    sup, arms, _ = _cell()
    arms["right"].tcp = (0.0, -0.3, 0.25)  # reaching into the middle
    refusals = [
        (("left", [(-0.3, -0.4, -0.01)], 0.3, 1.0), "below the table floor"),
        (("left", [(-0.3, -0.4, 0.65)], 0.3, 1.0), "outside its workspace box on z"),
        (("left", [(-0.05, -0.3, 0.25)], 0.3, 1.0), "from arm right's tool: expected at least"),
        (("left", [(-0.75, 0.05, 0.1)], 0.3, 1.0), "from its base: expected 0.15-0.9"),
        (("left", [(-0.3, -0.4, 0.4)], 0.8, 1.0), "speed 0.8 m/s: expected in (0, 0.5]"),
        (("left", [(-0.3, -0.4, 0.4)], 1.4, 9.0, "fling"), "acceleration 9.0"),
        (("left", [(np.nan, 0.0, 0.3)], 0.3, 1.0), "expected finite"),
        (("left", [(-0.3, -0.4, 0.4)], 0.3, 1.0, "yeet"), "profile = 'yeet'"),
    ]
    for args, needle in refusals:
        with pytest.raises(OutOfLimits, match=needle.replace("(", r"\(").replace(")", r"\)")
                           .replace("[", r"\[").replace("]", r"\]")):  # fmt: skip
            sup.move_linear(*args)
    assert all(not a.moves for a in arms.values()) and not sup.log
    # The fling profile allows what the normal one does not; the path's points are sampled.
    sup.move_linear("left", [(-0.3, -0.4, 0.5)], 1.4, 6.0, profile="fling")
    assert len(sup.sampled_path((-0.3, -0.4, 0.3), [(-0.3, -0.4, 0.5)])) == 10
    assert arms["left"].tcp == (-0.3, -0.4, 0.5) and sup.log[-1].sent


def test_stale_or_lost_state_refuses_motion_and_the_watch_reports_it() -> None:
    sup, arms, _ = _cell()
    arms["right"].fresh = False  # ur_rtde keeps returning the last state
    with pytest.raises(NotConnected, match=r"state is 1\.000 s old"):
        sup.move_linear("right", [(0.3, -0.4, 0.4)], 0.3, 1.0)
    with pytest.raises(NotConnected, match="arm right's position is not known"):
        sup.move_linear("left", [(-0.3, -0.4, 0.4)], 0.3, 1.0)  # the clearance is unknown
    arms["right"].connected = False
    with pytest.raises(NotConnected, match="not connected"):
        sup.move_linear("right", [(0.3, -0.4, 0.4)], 0.3, 1.0)
    assert sup.tick() == ["arm right: not connected"]
    assert not arms["right"].moves and not arms["left"].moves
    assert all(a.beats == 1 for a in arms.values())  # every cycle kicks every watchdog


def test_the_pump_runs_only_in_the_blow_zone_and_not_too_long() -> None:
    sup, arms, clock = _cell()
    sup.set_pump(True)
    assert arms["blower"].outputs[5] is True and sup.pump_running()
    with pytest.raises(OutOfLimits, match="leaves the blow zone while the pump runs"):
        sup.move_linear("blower", [(0.0, -0.75, 0.05)], 0.3, 1.0)
    sup.move_linear("blower", [(0.1, -0.5, 0.05)], 0.3, 1.0)  # within the zone: allowed
    clock.t += sup.cell.pump.max_on_s + 0.1
    assert sup.tick() == [f"pump: on for more than {sup.cell.pump.max_on_s} s; switched off"]
    assert arms["blower"].outputs[5] is False and not sup.pump_running()
    sup.move_linear("blower", [(0.0, -0.75, 0.3)], 0.3, 1.0)  # out of the zone, pump off
    with pytest.raises(OutOfLimits, match="outside the blow zone"):
        sup.set_pump(True)
    assert arms["blower"].outputs[5] is False


def test_the_software_estop_latches_and_halts_everything() -> None:
    sup, arms, _ = _cell()
    sup.set_pump(True)
    sup.estop("operator pressed space")
    assert all(a.stops == 1 for a in arms.values()) and arms["blower"].outputs[5] is False
    assert sup.grippers["left"].calls == ["stop"] and sup.grippers["right"].calls == ["stop"]
    with pytest.raises(EmergencyStop, match="operator pressed space"):
        sup.move_linear("left", [(-0.3, -0.4, 0.4)], 0.3, 1.0)
    with pytest.raises(EmergencyStop):
        sup.gripper("left", "close")
    with pytest.raises(EmergencyStop):
        sup.set_pump(True)
    arms["left"].emergency = True  # a physical e-stop too: the reset waits for it
    with pytest.raises(EmergencyStop, match=r"\['left'\] report an emergency stop"):
        sup.reset_estop()
    arms["left"].emergency = False
    sup.reset_estop()
    sup.move_linear("left", [(-0.3, -0.4, 0.4)], 0.3, 1.0)
    sup.gripper("left", "close")
    assert sup.grippers["left"].calls == ["stop", "close"]


def test_a_protective_stop_during_a_move_stops_the_rest_and_blocks_the_arm() -> None:
    sup, arms, _ = _cell()
    sup.set_pump(True)
    arms["left"].stop_during = True
    with pytest.raises(ProtectiveStop):
        sup.move_linear("left", [(-0.3, -0.4, 0.4)], 0.3, 1.0)
    assert arms["right"].stops == 1 and arms["blower"].stops == 1
    assert arms["blower"].outputs[5] is False and "halt: arm left" in sup.events[0]
    with pytest.raises(ProtectiveStop, match="unlock it"):
        sup.move_linear("left", [(-0.3, -0.4, 0.3)], 0.3, 1.0)


def test_a_dry_run_checks_everything_and_sends_nothing() -> None:
    sup, arms, _ = _cell(dry_run=True)
    sup.move_linear("left", [(-0.3, -0.4, 0.4)], 0.3, 1.0)
    sup.set_pump(True)
    sup.gripper("right", "close")
    with pytest.raises(OutOfLimits):
        sup.move_linear("left", [(-0.3, -0.4, -0.1)], 0.3, 1.0)
    assert [(c.device, c.what, c.sent) for c in sup.log] == [
        ("left", "move_linear", False), ("pump", "set", False), ("gripper right", "close", False)
    ]  # fmt: skip
    assert not arms["left"].moves and 5 not in arms["blower"].outputs
    assert sup.grippers["right"].calls == []
    assert replace(sup.cell.limits, max_tcp_speed=0.2).max_tcp_speed == 0.2  # frozen, copyable

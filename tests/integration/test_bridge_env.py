"""The real cell's environment (services.robot_bridge.env.RobotCell) on a simulated cell:
three simulated UR controllers driven by the real ur_rtde client, a simulated WSG50, the RG2
and the pump on their arms' outputs, the top camera a recorded image sequence (the empty
table, then a cloth lying on it). A whole episode (grasp, two blow steps, place) moves the
simulated arms where the contract's actions say, works the grippers and the pump, and reads
the coverage from the camera; a dry run checks the same commands and moves nothing; an
action the cell cannot do is refused before anything moves."""

from __future__ import annotations

import importlib.util
import json

import numpy as np
import pytest

from services.robot_bridge.cell_file import load_cell_file
from services.robot_bridge.connect import connect_cell
from services.robot_bridge.devices import OutOfLimits
from services.robot_bridge.env import GRASP_Z, RobotCell
from services.robot_bridge.simulated.cell import SimulatedCell
from services.robot_bridge.simulated.ur_controller import pose_to_matrix
from services.robot_bridge.vision import TopView
from shared.envs.cell import GRIPPER_LINE_Y, nozzle_rotation
from shared.envs.contract import Blow, EpisodeInterrupted, Grasp, Place
from shared.envs.unfold import HOLD_HEIGHT, blower_pose
from tests.support.camera_frames import K, extrinsics, rect, render

pytestmark = [
    pytest.mark.integration,
    pytest.mark.skipif(importlib.util.find_spec("rtde_control") is None,
                       reason='ur_rtde is not installed: pip install -e ".[robot]"'),
]  # fmt: skip

SPEEDUP = 4.0
"""The simulated arms move 4x faster than the wall clock (the bridge's own timing, its blows
and settles, is real): the same commands, a quarter of the waiting."""
CLOTH = rect(0.05, -0.1, 0.7, 0.5, 10.0)
"""A 0.7 x 0.5 m towel lying flat, turned 10 deg."""


@pytest.fixture(scope="module")
def sim(tmp_path_factory):
    rng = np.random.default_rng(0)
    frames = [render([], rng)] + [render([CLOTH], rng) for _ in range(2)]
    with SimulatedCell(tmp_path_factory.mktemp("cell"), frames, K, extrinsics(),
                       first_host=71, motion_speedup=SPEEDUP) as s:  # fmt: skip
        yield s


def cell_env(sim, dry_run: bool, who: list, **kw):
    cell = load_cell_file(sim.cell_path)
    dev = connect_cell(cell, dry_run=dry_run)
    view = TopView(cell.cameras["top"])
    env = RobotCell(cell, dev.supervisor, dev.cameras["top"], view, "towel",
                    operator=lambda seed: who.append(seed) or {"who": "tester"}, **kw)  # fmt: skip
    return dev, env


def tcp(sim, arm: str) -> np.ndarray:
    """The tool tip in the cell frame, from the simulated controller itself."""
    return sim.tool(arm)[0]


def test_an_episode_moves_the_arms_the_grippers_and_the_pump_as_the_actions_say(sim) -> None:
    who: list = []
    dev, env = cell_env(sim, dry_run=False, who=who)
    try:
        env.capture_background()
        obs = env.reset(1_000_007)
        assert who == [1_000_007] and env.reset_record["who"] == "tester"
        assert env.reset_record["seed"] == "1000007" and env.reset_record["when"].endswith("Z")
        assert obs.coverage == pytest.approx(1.0, abs=0.02)  # the towel lies flat
        centre = env.cams.world_to_top_pixel([0.05, -0.1])
        out = env.step(Grasp((float(centre[0]), float(centre[1])), 0.0))
        assert out.ok, out.refused
        left, right = out.executed["points"]
        assert left[0] < 0.05 < right[0] and np.linalg.norm(right - left) > 0.6  # its edges
        half = 0.5 * out.executed["width"]
        for arm, x in (("left", -half), ("right", half)):
            assert np.allclose(tcp(sim, arm), (x, GRIPPER_LINE_Y, HOLD_HEIGHT), atol=0.003)
        assert sim.wsg.width < 1.0  # the WSG50 closed (on nothing: a recording holds no cloth)
        assert sim.controllers["right"].fault("state")["digital_output_bits"] >> 16 & 1  # RG2
        assert env.holding
        for b in (Blow(0.05, 0.2), Blow(-0.08, -0.4)):
            out = env.step(b)
            assert out.ok and out.seconds >= 1.5, out.refused
            st = sim.controllers["blower"].fault("state")
            assert st["digital_output_bits"] >> 5 & 1  # the pump runs
            assert np.allclose(tcp(sim, "blower"), blower_pose(b.px, b.rz)[0], atol=0.003)
            yaw = np.radians(-90)  # the blower's base is turned 90 deg: its frame is Rz(-90)
            base = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0],
                             [0, 0, 1]])  # fmt: skip
            jet = pose_to_matrix(st["tcp"])[:3, 2]
            assert np.allclose(base.T @ jet, nozzle_rotation(b.rz)[:, 2], atol=1e-3)
        out = env.step(Place())
        assert out.ok and not env.holding
        assert not sim.controllers["blower"].fault("state")["digital_output_bits"] >> 5 & 1
        assert sim.wsg.width > 50  # opened
        cell = load_cell_file(sim.cell_path)
        for arm in ("left", "right", "blower"):
            assert np.allclose(tcp(sim, arm), cell.arms[arm].home, atol=0.003)
        kinds = [(c.device, c.what) for c in dev.supervisor.log]
        assert kinds.index(("pump", "set")) > kinds.index(("gripper left", "close"))
        assert all(c.sent for c in dev.supervisor.log)
        assert dev.supervisor.events == []
    finally:
        env.close()
        dev.close()


def test_a_dry_run_checks_every_command_and_moves_nothing(sim) -> None:
    dev, env = cell_env(sim, dry_run=True, who=[])
    before = {a: sim.controllers[a].fault("state")["q"] for a in sim.controllers}
    try:
        env.capture_background()
        env.reset(1_000_008)
        centre = env.cams.world_to_top_pixel([0.05, -0.1])
        assert env.step(Grasp((float(centre[0]), float(centre[1])), 0.0)).ok
        assert env.step(Blow(0.0, 0.0)).ok and env.step(Place()).ok
        log = dev.supervisor.log
        assert log and not any(c.sent for c in log)
        assert {c.device for c in log} >= {"left", "right", "blower", "pump", "gripper left"}
        grasp = [c for c in log if c.device == "left" and c.what == "move_linear"]
        assert any(abs(c.args[0][-1][2] - GRASP_Z) < 1e-9 for c in grasp)  # it went down
        for a, q in before.items():  # nothing moved
            assert np.allclose(sim.controllers[a].fault("state")["q"], q, atol=1e-9)
        assert sim.controllers["blower"].fault("state")["digital_output_bits"] == 0
    finally:
        env.close()
        dev.close()


def test_an_action_the_cell_cannot_do_is_refused_before_anything_moves(sim) -> None:
    dev, env = cell_env(sim, dry_run=False, who=[])
    try:
        env.capture_background()
        env.reset(1_000_009)
        n = len(dev.supervisor.log)
        assert "no cloth is held" in env.step(Blow(0.0, 0.0)).refused
        off = env.step(Grasp((5.0, 5.0), 0.0))  # a table corner: no cloth there
        assert not off.ok and "cloth" in off.refused
        assert len(dev.supervisor.log) == n  # nothing was sent
        with pytest.raises(ValueError, match="blow px"):
            env.check(Blow(0.5, 0.0))  # out of the action's bounds
        # Within every limit (0.88 m from the right arm's base, under the 0.9 m reach limit)
        # but beyond its kinematics with the tool down: refused by the DH model, nothing sent.
        far = (-0.045, -0.2127, 0.3)
        assert (
            np.linalg.norm(np.subtract(far, load_cell_file(sim.cell_path).arms["right"].base)) < 0.9
        )
        with pytest.raises(OutOfLimits, match=r"arm right: \(-0.045, -0.213, 0.300\) with the "
                           r"tool down: no joint solution"):  # fmt: skip
            dev.supervisor.move_linear("right", [far], 0.2, 1.0)
        assert len(dev.supervisor.log) == n
    finally:
        env.close()
        dev.close()


def test_bridge_run_streams_real_cell_episodes_to_the_learner_through_a_stop(sim, tmp_path):
    """`dextairity bridge run` on the simulated cell into a learner over Zenoh on loopback,
    two episodes; the left arm (holding the cloth) is protectively stopped from outside while
    the pump blows in the first. The learner stores both under the bridge's id with its
    role: episode 0 incomplete, with why (recorded, not trained on), episode 1 complete,
    starting with the recovery (its notes say from what) and the operator's reset; the arms
    moved (not a dry run) and came home; every camera frame of episode 1 is in its log."""
    import subprocess
    import sys
    import threading
    import time

    from shared.recording.episodes import read_episode
    from shared.transport.session import free_port
    from tests.support.learner import start_learner

    ep = f"tcp/127.0.0.1:{free_port()}"
    common = ["--run", "rb", "--runs-root", str(tmp_path)]
    nets = ["--width", "8", "--blocks", "0"]
    log = tmp_path / "learner.log"
    learner = start_learner([*common, "--listen", ep, "--episodes", "1", "--min-replay", "1",
                             *nets], log)  # fmt: skip
    done = threading.Event()
    stopped: list[float] = []

    def stop_the_left_arm_mid_blow() -> None:
        """A protective stop of the left arm at the first moment the pump is on."""
        blower, left = sim.controllers["blower"], sim.controllers["left"]
        while not done.is_set():
            if blower.fault("state")["digital_output_bits"] >> 5 & 1:
                left.fault("pstop")
                stopped.append(time.time())
                return
            time.sleep(0.05)

    watcher = threading.Thread(target=stop_the_left_arm_mid_blow, daemon=True)
    try:
        watcher.start()
        res = subprocess.run([sys.executable, "-m", "services.cli", "bridge", "run", *common,
                              "--connect", ep, "--cell", str(sim.cell_path), "--cloth", "towel",
                              "--no-wait", "--operator", "ada", "--episodes", "2",
                              "--max-steps", "1", *nets], capture_output=True, text=True,
                             timeout=400)  # fmt: skip
        assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
        assert learner.wait(300) == 0, log.read_text()[-3000:]
    finally:
        done.set()
        if learner.poll() is None:
            learner.kill()
    assert len(stopped) == 1
    told = [ln for ln in res.stdout.splitlines() if "protective stop" in ln]
    assert told and "arm left: protective stop" in told[0], res.stdout[-3000:]  # told
    text = log.read_text()
    assert "learner: bridge bridge-0 joined" in text
    assert "bridge-0 episode 0 is incomplete: recorded, not trained on" in text
    paths = sorted((tmp_path / "rb").glob("episodes/*/*.mcap"))
    assert [p.parent.name for p in paths] == ["bridge-0", "bridge-0"]
    first, got = (read_episode(p) for p in paths)
    assert not first["end"].complete
    assert first["end"].ended.startswith("interrupted: blow: arm left: protective stop")
    end = got["end"]
    assert end.complete and end.ended == ""
    assert dict(end.notes)["recovered"].startswith("blow: arm left: protective stop")
    assert end.task == "towel" and dict(end.notes)["who"] == "ada"
    assert dict(end.notes)["dry_run"] == "false" and dict(end.notes)["when"].endswith("Z")
    assert end.coverage[0] == pytest.approx(1.0, abs=0.02) and len(got["transitions"]) >= 1
    stats = json.loads(res.stdout.strip().splitlines()[-1])
    assert stats["episodes"] == 2 and stats["interrupted"] == 1 and stats["sent"] > 10
    cell = load_cell_file(sim.cell_path)
    for arm in ("left", "right", "blower"):
        assert np.allclose(tcp(sim, arm), cell.arms[arm].home, atol=0.003)
    assert sim.controllers["left"].fault("state")["safety_mode"] == 1  # recovered
    # Every camera frame the bridge read, in the episode's camera log beside its outbox.
    from shared.recording.cameras import read_camera_log

    cams = stats["camera_logs"][-1]
    folder = tmp_path / "rb" / "actors" / "bridge-0" / "cameras"
    assert cams == str(folder / f"{end.seed:010d}.mcap")
    log = read_camera_log(cams)
    labels = [f["label"] for f in log["frames"]["top"]]
    assert labels[0] == "reset" and "before grasp" in labels and "after place" in labels
    assert labels.count("after blow") == 4
    assert log["frames"]["top"][0]["rgb"].shape == (800, 1280, 3)
    assert log["metadata"]["episode"]["who"] == "ada"
    assert list(log["calibration"]["top"].K)[:3] == [K[0], 0.0, K[2]]
    assert np.allclose(json.loads(log["metadata"]["cameras"]["top"]), extrinsics())
    events = [m for _t, m in log["events"]]
    assert [e.split(":")[0] for e in events] == ["grasp", *["blow"] * 4, "place"]


def test_the_heartbeat_keeps_idle_arms_running_and_its_silence_stops_them(sim) -> None:
    """The cell file's watchdog (0.25 Hz here: 4 s) is set on every controller; the
    supervisor's heartbeat thread keeps all three programs running through 6 s in which the
    bridge sends nothing; once the thread stops, the controllers stop the programs within a
    period, and recover brings them back."""
    import time

    dev, env = cell_env(sim, dry_run=False, who=[])
    try:
        for arm in sim.controllers.values():
            assert arm.fault("state")["watchdog"] is not None
        beats = dev.supervisor.heartbeats
        time.sleep(6.0)
        assert dev.supervisor.heartbeats - beats >= 6
        for name, arm in sim.controllers.items():
            assert arm.fault("state")["program"] is not None, name
        assert dev.supervisor.needs_recovery() == {}
        dev.supervisor.stop_heartbeat()
        time.sleep(5.0)
        assert dev.supervisor.needs_recovery() == dict.fromkeys(sim.controllers, "program stopped")
        assert sorted(dev.supervisor.recover()) == sorted(sim.controllers)
        assert dev.supervisor.needs_recovery() == {}
    finally:
        env.close()
        dev.close()


def test_a_protective_stop_mid_blow_interrupts_the_episode_and_reset_recovers(sim) -> None:
    """A protective stop of the left arm (holding the cloth) while the pump blows: the step
    raises EpisodeInterrupted, the pump is off; the next reset tells the operator which arm
    stopped, unlocks it and restarts its program (the simulated controller refuses the unlock
    for 0.3 s), opens the grippers, sends every arm home and keeps the fault in the notes;
    then a grasp works again."""
    told: list[str] = []
    armed = {"on": False}

    def sleep(s: float) -> None:
        import time

        if armed["on"]:
            armed["on"] = False
            sim.controllers["left"].fault("pstop")
        time.sleep(s)

    dev, env = cell_env(sim, dry_run=False, who=[], sleep=sleep, attend=told.append)
    try:
        env.capture_background()
        env.reset(1_000_008)
        centre = env.cams.world_to_top_pixel([0.05, -0.1])
        assert env.step(Grasp((float(centre[0]), float(centre[1])), 0.0)).ok
        armed["on"] = True
        with pytest.raises(EpisodeInterrupted, match="arm left: protective stop while blowing"):
            env.step(Blow(0.0, 0.0))
        assert not sim.controllers["blower"].fault("state")["digital_output_bits"] >> 5 & 1
        assert not dev.supervisor.pump_running()
        assert sim.controllers["left"].fault("state")["safety_mode"] != 1  # still stopped
        env.reset(1_000_009)
        assert len(told) == 1 and "arm left: protective stop" in told[0]
        assert sim.controllers["left"].fault("state")["safety_mode"] == 1  # normal again
        assert dev.supervisor.needs_recovery() == {}
        assert "arm left: recovered from protective stop" in dev.supervisor.events
        assert env.reset_record["recovered"].startswith("blow: arm left: protective stop")
        assert env.recoveries[-1]["arms"] == "left" and not env.holding
        cell = load_cell_file(sim.cell_path)
        for arm in ("left", "right", "blower"):
            assert np.allclose(tcp(sim, arm), cell.arms[arm].home, atol=0.003)
        assert sim.wsg.width > 50  # the grippers opened: the cloth dropped
        assert env.step(Grasp((float(centre[0]), float(centre[1])), 0.0)).ok
        assert env.step(Place()).ok
    finally:
        env.close()
        dev.close()


def test_the_front_camera_stretches_the_held_cloth_until_its_edge_is_straight(tmp_path) -> None:
    """A cell with a front camera (a recorded sequence: no cloth, then the held cloth's top
    edge sagging 8, 5 and 3 cm, then straight): after lifting onto the grippers' line the
    grasp widens 1 cm a side three times, and holds the cloth that much wider."""
    import cv2

    from services.robot_bridge.vision import FrontView
    from shared.envs.unfold import MAX_WIDTH
    from tests.support.camera_frames import FRONT_K, front_extrinsics, held_cloth, render_front

    rng = np.random.default_rng(1)
    folder = tmp_path / "cell"
    folder.mkdir()
    fronts = [render_front([], rng)]
    fronts += [render_front([held_cloth(0.35, 0.30, s)], rng) for s in (0.08, 0.05, 0.03, 0.0)]
    for i, f in enumerate(fronts):
        cv2.imwrite(str(folder / f"front_{i:03d}.png"), np.ascontiguousarray(f[..., ::-1]))
    ext = [[float(x) for x in row] for row in front_extrinsics()]
    extra = (f'[cameras.front]\nkind = "opencv"\ndevice = "{folder / "front_%03d.png"}"\n'
             f"intrinsics = {list(FRONT_K)}\nextrinsics = {ext}\n")  # fmt: skip
    tops = [render([], rng)] + [render([CLOTH], rng) for _ in range(2)]
    with SimulatedCell(folder, tops, K, extrinsics(), first_host=81, extra=extra,
                       motion_speedup=SPEEDUP) as s:  # fmt: skip
        cell = load_cell_file(s.cell_path)
        dev = connect_cell(cell)
        env = RobotCell(cell, dev.supervisor, dev.cameras["top"], TopView(cell.cameras["top"]),
                        "towel", operator=lambda seed: {"who": "tester"},
                        front=(dev.cameras["front"], FrontView(cell.cameras["front"])))  # fmt: skip
        try:
            env.capture_background()
            env.reset(1_000_010)
            centre = env.cams.world_to_top_pixel([0.05, -0.1])
            out = env.step(Grasp((float(centre[0]), float(centre[1])), 0.0))
            assert out.ok, out.refused
            left, right = out.executed["points"]
            grasped = min(float(np.linalg.norm(right[:2] - left[:2])), MAX_WIDTH)
            assert env.stretches == 3
            assert out.executed["width"] == pytest.approx(grasped + 0.06, abs=1e-9)
            half = 0.5 * out.executed["width"]
            for arm, x in (("left", -half), ("right", half)):
                assert np.allclose(tcp(s, arm), (x, GRIPPER_LINE_Y, HOLD_HEIGHT), atol=0.003)
            assert env.step(Place()).ok
        finally:
            env.close()
            dev.close()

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
from services.robot_bridge.env import GRASP_Z, RobotCell
from services.robot_bridge.simulated.cell import SimulatedCell
from services.robot_bridge.simulated.ur_controller import pose_to_matrix
from services.robot_bridge.vision import TopView
from shared.envs.cell import GRIPPER_LINE_Y, nozzle_rotation
from shared.envs.contract import Blow, Grasp, Place
from shared.envs.unfold import HOLD_HEIGHT, blower_pose
from tests.support.camera_frames import K, extrinsics, rect, render

pytestmark = [
    pytest.mark.integration,
    pytest.mark.skipif(importlib.util.find_spec("rtde_control") is None,
                       reason='ur_rtde is not installed: pip install -e ".[robot]"'),
]  # fmt: skip

CLOTH = rect(0.05, -0.1, 0.7, 0.5, 10.0)
"""A 0.7 x 0.5 m towel lying flat, turned 10 deg."""


@pytest.fixture(scope="module")
def sim(tmp_path_factory):
    rng = np.random.default_rng(0)
    frames = [render([], rng)] + [render([CLOTH], rng) for _ in range(2)]
    with SimulatedCell(tmp_path_factory.mktemp("cell"), frames, K, extrinsics(),
                       first_host=71) as s:  # fmt: skip
        yield s


def cell_env(sim, dry_run: bool, who: list):
    cell = load_cell_file(sim.cell_path)
    dev = connect_cell(cell, dry_run=dry_run)
    view = TopView(cell.cameras["top"])
    env = RobotCell(cell, dev.supervisor, dev.cameras["top"], view, "towel",
                    operator=lambda seed: who.append(seed) or {"who": "tester"})  # fmt: skip
    return dev, env


def tcp(sim, arm: str) -> np.ndarray:
    """The tool tip in the cell frame, from the simulated controller itself."""
    from services.robot_bridge.backends.ur5 import BaseFrame

    spec = load_cell_file(sim.cell_path).arms[arm]
    return BaseFrame.of(spec).to_cell(sim.controllers[arm].fault("state")["tcp"][:3])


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
    finally:
        env.close()
        dev.close()


def test_bridge_run_streams_a_real_cell_episode_to_the_learner_as_a_bridge(sim, tmp_path):
    """`dextairity bridge run` on the simulated cell into a learner over Zenoh on loopback:
    the learner stores the episode under the bridge's id with its role, the operator's reset
    in the episode's notes; the arms moved (not a dry run) and came home."""
    import subprocess
    import sys
    import time

    from shared.recording.episodes import read_episode
    from shared.transport.session import free_port

    ep = f"tcp/127.0.0.1:{free_port()}"
    common = ["--run", "rb", "--runs-root", str(tmp_path)]
    nets = ["--width", "8", "--blocks", "0"]
    log = tmp_path / "learner.log"
    learner = subprocess.Popen([sys.executable, "-m", "services.cli", "learner", *common,
                                "--listen", ep, "--episodes", "1", "--min-replay", "1", *nets],
                               stdout=log.open("w"), stderr=subprocess.STDOUT)  # fmt: skip
    try:
        deadline = time.time() + 120
        while "listening" not in log.read_text() and time.time() < deadline:
            time.sleep(0.2)
        res = subprocess.run([sys.executable, "-m", "services.cli", "bridge", "run", *common,
                              "--connect", ep, "--cell", str(sim.cell_path), "--cloth", "towel",
                              "--no-wait", "--operator", "ada", "--episodes", "1",
                              "--max-steps", "1", *nets], capture_output=True, text=True,
                             timeout=400)  # fmt: skip
        assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
        assert learner.wait(300) == 0, log.read_text()[-3000:]
    finally:
        if learner.poll() is None:
            learner.kill()
    text = log.read_text()
    assert "learner: bridge bridge-0 joined" in text
    (path,) = sorted((tmp_path / "rb").glob("episodes/*/*.mcap"))
    assert path.parent.name == "bridge-0"
    got = read_episode(path)
    end = got["end"]
    assert end.task == "towel" and dict(end.notes)["who"] == "ada"
    assert dict(end.notes)["dry_run"] == "false" and dict(end.notes)["when"].endswith("Z")
    assert end.coverage[0] == pytest.approx(1.0, abs=0.02) and len(got["transitions"]) >= 1
    stats = json.loads(res.stdout.strip().splitlines()[-1])
    assert stats["episodes"] == 1 and stats["sent"] > 10 and stats["events"] == []
    cell = load_cell_file(sim.cell_path)
    for arm in ("left", "right", "blower"):
        assert np.allclose(tcp(sim, arm), cell.arms[arm].home, atol=0.003)

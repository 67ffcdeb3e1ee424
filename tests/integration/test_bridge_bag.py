"""The bag task on the real cell's code (services.robot_bridge.bag_env.RobotBagCell) against a
simulated cell: three simulated UR controllers driven by the real ur_rtde client (the bag
cell's arms raised on pedestals), the simulated WSG50 and RG2, the pump on DO5; the cameras
are recordings of the simulator's bag (``tests.support.bag_frames``: a seed's grip, closed,
then a poor blow and the fixed blow, rendered through pinhole models): the top a RealSense
recording (colour and depth) played back by pyrealsense2, the side an image sequence. The arms
take the seed's grip, the blower blows where the actions say for as long as the paper's blow
and measurement last, the side camera's area is the simulator's own within its perspective's
few %, the top camera's height map is the simulator's, an unreachable blow is refused before
anything moves, and `dextairity bridge run --task bag-train` streams the episode to a
learner fine-tuning the shipped bag network."""

from __future__ import annotations

import importlib.util
import json
import threading
import time

import numpy as np
import pytest

from services.robot_bridge.cell_file import load_cell_file
from shared.envs.bag import FIXED_BLOW, FPS, MEASURE_S, SHAKE_AMPLITUDE, SHAKE_HZ, SHAKE_S
from shared.envs.contract import BagBlow
from shared.sim.bag import BlowAction, bag_spec, open_threshold

pytestmark = [
    pytest.mark.integration,
    pytest.mark.skipif(importlib.util.find_spec("rtde_control") is None,
                       reason='ur_rtde is not installed: pip install -e ".[robot]"'),
]  # fmt: skip

SEED = 1_000_011
"""A training seed whose bag the fixed blow opens and the poor blow does not (the simulator:
0.032 and 0.065 m^2 against a 0.053 m^2 threshold)."""
POOR = BlowAction(p_y=-0.5, p_z=0.45, r_x=0.0)
BASES = {"left": (-0.6, 0.05, 0.2), "right": (0.6, 0.05, 0.2), "blower": (0.0, -0.85, 0.35)}
HOMES = {"blower": (0.0, -0.5, 0.6)}
MEASURED = int(round(MEASURE_S * FPS))
SWINGS = 2 * int(round(SHAKE_S * SHAKE_HZ)) + 1


@pytest.fixture(scope="module")
def rec():
    from tests.support.bag_frames import record

    return record(SEED, [POOR, FIXED_BLOW])


def _ext(m) -> list:
    return [[float(v) for v in row] for row in m]


@pytest.fixture(scope="module")
def sim(tmp_path_factory, rec):
    """The bag cell, its cameras recorded for a shake episode and then a blow episode of SEED
    (the frames in the order the cell reads them)."""
    import cv2

    from services.robot_bridge.simulated.cell import SimulatedCell
    from services.robot_bridge.simulated.realsense import write_recording
    from tests.support import bag_frames as bf

    folder = tmp_path_factory.mktemp("bagcell")
    closed = rec.side[1]
    side = [rec.side[0], closed, closed, *[closed] * SWINGS, *rec.side]
    for i, f in enumerate(side):
        cv2.imwrite(str(folder / f"side_{i:03d}.png"), np.ascontiguousarray(f[..., ::-1]))
    empty, bag = rec.top
    write_recording(folder / "top.db3", [empty, bag, bag, bag, empty, *[bag] * 5], bf.TOP_K)
    cameras = (
        f'[cameras.top]\nkind = "realsense"\ndevice = "{folder / "top.db3"}"\n'
        f"intrinsics = {list(bf.TOP_K)}\nextrinsics = {_ext(bf.top_extrinsics())}\n"
        f'[cameras.side]\nkind = "opencv"\ndevice = "{folder / "side_%03d.png"}"\n'
        f"intrinsics = {list(bf.SIDE_K)}\nextrinsics = {_ext(bf.side_extrinsics())}"
    )
    extra = (f"[bag]\norigin = {list(bf.ORIGIN)}\nhang_s = 0.2\n"
             f"[bags]\nbag-train = {open_threshold(bag_spec('bag-train'))}\n"
             "[pump]\nzone_min = [-0.2, -0.55, 0.3]\nzone_max = [0.2, -0.15, 1.0]\n")  # fmt: skip
    with SimulatedCell(folder, [], bf.TOP_K, bf.top_extrinsics(), first_host=81,
                       motion_speedup=4.0, bases=BASES, homes=HOMES, cameras=cameras,
                       extra=extra) as s:  # fmt: skip
        yield s


class PumpWatch:
    """Samples the blower's pump output and tool tip every 20 ms: each spell the pump was on,
    its length and where the nozzle was."""

    def __init__(self, sim) -> None:
        self.sim, self.spells, self._stop = sim, [], threading.Event()
        self._t = threading.Thread(target=self._run, daemon=True)
        self._t.start()

    def _run(self) -> None:
        on_since, where = None, []
        while not self._stop.is_set():
            st = self.sim.controllers["blower"].fault("state")
            on = bool(st["digital_output_bits"] >> 5 & 1)
            if on and on_since is None:
                on_since, where = time.monotonic(), []
            if on:
                where.append(self.sim.tool("blower"))
            if not on and on_since is not None:
                self.spells.append((time.monotonic() - on_since, where))
                on_since = None
            time.sleep(0.02)

    def stop(self) -> list:
        self._stop.set()
        self._t.join(5)
        return self.spells


def test_a_shake_and_a_blow_episode_on_the_simulated_bag_cell(sim, rec, tmp_path) -> None:
    from services.robot_bridge.bag_env import RobotBagCell
    from services.robot_bridge.connect import connect_cell
    from shared.envs.bag import heights, run_bag_episode
    from shared.recording.cameras import read_camera_log
    from tests.support.bag_frames import ORIGIN

    cell = load_cell_file(sim.cell_path)
    dev = connect_cell(cell, dry_run=False)
    who: list[int] = []
    env = RobotBagCell(cell, dev.supervisor, dev.cameras["top"], dev.cameras["side"],
                       "bag-train", operator=lambda seed: who.append(seed) or {"who": "ada"},
                       cameras=dev.cameras, record_to=tmp_path / "cams")  # fmt: skip
    watch = PumpWatch(sim)
    try:
        env.capture_background()
        shake = run_bag_episode(env, "shake", SEED)
        # The arms took the seed's grip (the simulator's own draw), each tool along x.
        pose = env.pose
        for arm, sx in (("left", -1.0), ("right", 1.0)):
            p, r = sim.tool(arm)
            want = np.asarray(ORIGIN) + (sx * 0.5 * pose.spacing, pose.y, pose.z)
            assert np.allclose(p, want, atol=0.004), (arm, p, want)
            assert r[0, 2] == pytest.approx(-sx, abs=0.01)  # the approach axis points inward
        assert who == [SEED] and shake.grip == pytest.approx(
            {"y": pose.y, "z": pose.z, "spacing": pose.spacing, "tilt": pose.tilt}
        )
        # The shake: both grippers swung +-SHAKE_AMPLITUDE along y, SWINGS moves, no air.
        swings = [c.args[0][-1] for c in dev.supervisor.log
                  if c.device == "left" and c.what == "move_linear"][-SWINGS:]  # fmt: skip
        ys = sorted({round(p[1] - (ORIGIN[1] + pose.y), 3) for p in swings})
        assert ys == [-SHAKE_AMPLITUDE, 0.0, SHAKE_AMPLITUDE]
        assert len(shake.areas) == 1 and not shake.success and shake.actions == []
        assert shake.areas[0] == pytest.approx(shake.start_area)  # a still, closed bag
        assert watch.spells == []

        blow = run_bag_episode(env, "dextairity-fixed", SEED)
        spells = watch.stop()
        # Blow 1 (a poor blow in the recording) did not open it, blow 2 did: the side
        # camera's areas are the simulator's within a few % (the perspective).
        for got, want in zip(blow.areas, rec.blow_areas, strict=True):
            assert got == pytest.approx(float(np.mean(want)), rel=0.10)
        assert blow.areas[0] < env.threshold <= blow.areas[1]
        assert blow.success and blow.opened_at == 2 and blow.ended == ""
        assert blow.actions == [FIXED_BLOW.as_tuple()] * 2
        # The nozzle at the fixed blow's pose while the pump ran, for the blow and the
        # measurement (2 s + 2 s), and the pump off between the blows.
        assert len(spells) == 2
        tip = np.asarray(ORIGIN) + (0.0, FIXED_BLOW.p_y, FIXED_BLOW.p_z)
        jet = np.array([0.0, np.cos(FIXED_BLOW.r_x), np.sin(FIXED_BLOW.r_x)])
        for seconds, where in spells:
            assert seconds >= 3.9  # 2 s of air, then 2 s measuring (sampled every ~20 ms)
            for p, r in where:
                assert np.allclose(p, tip, atol=0.004)
                assert np.allclose(r[:, 2], jet, atol=0.01)
        # The policy's observation is the simulator's height map of the same bag.
        h = heights(env.observe(), env.camera)
        both = (h > 0) & (rec.heights > 0)
        assert both.sum() / ((h > 0) | (rec.heights > 0)).sum() > 0.75
        assert h.max() == pytest.approx(float(rec.heights.max()), abs=0.02)
        assert float(np.abs(h - rec.heights)[both].mean()) < 0.03
        assert blow.notes["who"] == "ada" and "spacing=" in blow.notes["grip"]
    finally:
        watch.stop()
        env.close()
        dev.close()
    # Every side frame the blow episode measured is in its camera log.
    assert len(env.camera_logs) == 2
    log = read_camera_log(env.camera_logs[-1])
    labels = [f["label"] for f in log["frames"]["side"]]
    assert labels.count("measure") == 2 * MEASURED and labels[0] == "reset"
    assert [m.split(":")[0] for _t, m in log["events"]] == ["bag-blow", "bag-blow"]
    assert dev.supervisor.events == []
    for arm in ("left", "right", "blower"):
        assert np.allclose(sim.tool(arm)[0], cell.arms[arm].home, atol=0.004)


def test_a_blow_the_blower_cannot_reach_is_refused_before_anything_moves(sim) -> None:
    """The blow box's top corner, pitched down hard: the nozzle's tip is within the limits but
    no joint solution puts the nozzle there at that pitch; check says so and the step moves
    nothing."""
    from dataclasses import replace

    from services.robot_bridge.bag_env import RobotBagCell
    from services.robot_bridge.cell_file import BagCellSpec, PumpSpec
    from services.robot_bridge.connect import connect_cell
    from shared.validation import ConfigError

    cell = load_cell_file(sim.cell_path)
    dev = connect_cell(cell, dry_run=True)  # the grip and backgrounds checked, never sent
    # A bag the cell file has no threshold for, and a blow zone made for cloths, are refused.
    with pytest.raises(ConfigError, match=r"bag = 'bag-blue': the cell file .* lists bags "
                       r"\['bag-train'\] \(\[bags\] NAME = its open threshold"):  # fmt: skip
        RobotBagCell(cell, dev.supervisor, dev.cameras["top"], dev.cameras["side"], "bag-blue",
                     operator=dict)  # fmt: skip
    with pytest.raises(
        ConfigError,
        match=r"pump.zone_min / zone_max = .*: expected a blow zone "
        r"holding the bag's blow box, \[0.0, -0.5, 0.35\] to \[0.0, -0.2, 0.95\]",
    ):
        RobotBagCell(replace(cell, pump=PumpSpec()), dev.supervisor, dev.cameras["top"],
                     dev.cameras["side"], "bag-train", operator=dict)  # fmt: skip
    # A cell whose bag frame the arms cannot reach: the first grip stops the run, naming why.
    away = replace(cell, bag=BagCellSpec(origin=(0.0, 1.3, 0.0)),
                   pump=PumpSpec(zone_min=(-0.2, 0.7, 0.3), zone_max=(0.2, 1.1, 1.0)))  # fmt: skip
    far_env = RobotBagCell(away, dev.supervisor, dev.cameras["top"], dev.cameras["side"],
                           "bag-train", operator=dict)  # fmt: skip
    with pytest.raises(ConfigError, match=r"the grip of seed 1000011 .* is out of this cell's "
                       r"reach: arm left: .*; move \[bag\] origin"):  # fmt: skip
        far_env.reset(SEED)
    env = RobotBagCell(cell, dev.supervisor, dev.cameras["top"], dev.cameras["side"],
                       "bag-train", operator=lambda seed: {"who": "t"})  # fmt: skip
    try:
        env.reset(SEED)
        far = BagBlow(-0.25, 0.95, np.radians(-75.0))
        why = env.check(far)
        assert why and "no joint solution from the arm's joints (out of the UR5's reach)" in why
        assert env.check(BagBlow(*FIXED_BLOW.as_tuple())) is None
        sent = len(dev.supervisor.log)
        out = env.step(far)
        assert out.refused == why and len(dev.supervisor.log) == sent
    finally:
        env.close()
        dev.close()


def test_bridge_run_streams_a_bag_episode_to_a_learner_fine_tuning_the_bag_network(
    sim, rec, tmp_path
) -> None:
    """`dextairity bridge run --task bag-train --stage bag` on the simulated bag cell (its
    cameras recorded for one blow episode) into a learner that starts from the shipped bag
    network (`--init weights/bag-train`, one episode in 11 held out): the learned policy
    blows where the arm can reach, the episode reaches the learner under the bridge's id
    with the transitions labelled from the side camera (blow 1 not open, blow 2 open), the
    heights the network saw, the grip and who hung the bag."""
    import subprocess
    import sys

    import cv2

    from services.robot_bridge.simulated.realsense import write_recording
    from shared.recording.episodes import read_episode
    from shared.transport.session import free_port
    from tests.support import bag_frames as bf
    from tests.support.learner import start_learner

    for i, f in enumerate(rec.side):
        cv2.imwrite(str(tmp_path / f"side_{i:03d}.png"), np.ascontiguousarray(f[..., ::-1]))
    empty, bag = rec.top
    write_recording(tmp_path / "top.db3", [empty, *[bag] * 5], bf.TOP_K)
    text = sim.cell_path.read_text()
    text = text.replace(str(sim.folder / "side_%03d.png"), str(tmp_path / "side_%03d.png"))
    text = text.replace(str(sim.folder / "top.db3"), str(tmp_path / "top.db3"))
    cell_path = tmp_path / "cell.toml"
    cell_path.write_text(text)
    ep = f"tcp/127.0.0.1:{free_port()}"
    common = ["--run", "bb", "--runs-root", str(tmp_path)]
    log = tmp_path / "learner.log"
    fine_tune = ["--init", "weights/bag-train", "--explore-from", "1600", "--validation-every",
                 "11"]  # fmt: skip
    learner = start_learner([*common, "--listen", ep, "--stage", "bag", "--episodes", "1",
                             "--min-replay", "1", *fine_tune], log)  # fmt: skip
    try:
        res = subprocess.run([sys.executable, "-m", "services.cli", "bridge", "run", *common,
                              "--connect", ep, "--cell", str(cell_path), "--task", "bag-train",
                              "--stage", "bag", "--no-wait", "--operator", "ada",
                              "--episodes", "1"], capture_output=True, text=True,
                             timeout=400)  # fmt: skip
        assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
        assert learner.wait(300) == 0, log.read_text()[-3000:]
    finally:
        if learner.poll() is None:
            learner.kill()
    text = log.read_text()
    assert "learner: bridge bridge-0 joined" in text
    (path,) = sorted((tmp_path / "bb").glob("episodes/*/*.mcap"))
    assert path.parent.name == "bridge-0"
    got = read_episode(path)
    end = got["end"]
    assert end.complete and end.task == "bag-train" and end.method == "dextairity"
    notes = dict(end.notes)
    assert notes["who"] == "ada" and notes["dry_run"] == "false" and "tilt=" in notes["grip"]
    threshold = open_threshold(bag_spec("bag-train"))
    want = [float(np.mean(a)) / threshold for a in rec.blow_areas]
    assert end.coverage[1:] == pytest.approx(want, rel=0.10)
    labels = [float(s.fields["target"]) for _h, s, _m in got["transitions"]]
    assert labels == [0.0, 1.0]
    for (_h, s, _m), view in zip(got["transitions"], got["views"], strict=True):
        assert s.net == "bag" and s.fields["image"].shape == (64, 64)
        assert s.fields["image"].max() == pytest.approx(float(rec.heights.max()), abs=0.02)
        assert view.kind == "bag-blow" and len(view.areas) == MEASURED and view.side.data
        assert view.threshold == pytest.approx(threshold, rel=1e-6)
        p_y, p_z, r_x = (float(v) for v in view.blow_action)
        assert all(-1.0 <= v <= 1.0 for v in (p_y, p_z, r_x))
    state = json.loads((tmp_path / "bb" / "checkpoint" / "state.json").read_text())
    assert state["config"]["stage"] == "bag" and state["extra"]["init"]["episodes"] == 675
    stats = json.loads(res.stdout.strip().splitlines()[-1])
    assert stats["episodes"] == 1 and stats["sent"] > 10

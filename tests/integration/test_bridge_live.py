"""The simulated cell with a world under it (services.robot_bridge.simulated.scene): a cloth in
our simulator that the simulated arms (driven by the real ur_rtde client) grasp, carry and blow
at, seen by cameras rendered as it moves. A bridge episode then runs closed loop: the policy
chooses its grasp on what the top camera renders, the fabric the grippers close on is what
they carry, the jet blows where the nozzle points, and the coverage the bridge reads is the
simulator's own; `bridge run` with an operator at its terminal (this test, answering its
prompts) streams such an episode to a learner."""

from __future__ import annotations

import importlib.util

import numpy as np
import pytest

from services.robot_bridge.cell_file import load_cell_file
from shared.envs.bag import SHAKE_AMPLITUDE, SHAKE_HZ, SHAKE_S

pytestmark = [
    pytest.mark.integration,
    pytest.mark.skipif(importlib.util.find_spec("rtde_control") is None,
                       reason='ur_rtde is not installed: pip install -e ".[robot]"'),
]  # fmt: skip

TOWEL = (0.7, 0.5)
SPEEDUP = 4.0
SWINGS = 2 * round(SHAKE_S * SHAKE_HZ) + 1
"""Side-camera reads of a shake after its first: one per swing (and the last, back)."""


@pytest.fixture(scope="module")
def live(tmp_path_factory):
    from services.robot_bridge.simulated.cell import SimulatedCell
    from services.robot_bridge.simulated.scene import LiveCamera, LiveScene
    from tests.support import camera_frames as cf

    scene = LiveScene({"top": LiveCamera(cf.K, cf.extrinsics(), cf.SIZE),
                       "front": LiveCamera(cf.FRONT_K, cf.front_extrinsics(), cf.FRONT_SIZE,
                                           table=False)}, speedup=SPEEDUP)  # fmt: skip
    try:
        with SimulatedCell(tmp_path_factory.mktemp("live"), [], cf.K, cf.extrinsics(),
                           first_host=91, motion_speedup=SPEEDUP, cloths={"towel": TOWEL},
                           cameras=scene.cell_file_cameras()) as cell:  # fmt: skip
            scene.attach(cell)
            yield scene, cell
    finally:
        scene.stop()


def seen_by_the_simulator(scene, since: int) -> list[float]:
    """The simulator's own coverage of its cloth at each top frame served since the
    ``since``-th (``LiveScene.truth``: measured as the frame was rendered)."""
    return [c for _t, c in scene.truth["top"][since:]]


def test_an_episode_on_simulated_cloth_under_the_simulated_arms(live) -> None:
    """Grasp, lift, stretch by the front camera, two blow steps, place: the grippers close on
    the cloth and carry it (the simulator's grippers follow the arms' tool tips), the jet
    blows while the pump runs, the cloth lands on the table again, and the bridge's coverage
    before and after is the simulator's within 0.05."""
    import time

    from services.robot_bridge.connect import connect_cell
    from services.robot_bridge.env import RobotCell
    from services.robot_bridge.vision import FrontView, TopView
    from shared.envs.episode import run_episode
    from shared.policies.heuristic import HeuristicPolicy

    scene, sim = live
    cell = load_cell_file(sim.cell_path)
    dev = connect_cell(cell)
    laid: list[int] = []
    start: list[int] = []

    def operator(seed: int) -> dict[str, str]:
        scene.lay_cloth(*TOWEL, seed=seed)
        laid.append(seed)
        start.append(len(scene.truth["top"]))
        time.sleep(0.5)  # let the physics catch up with the new cloth
        return {"who": "sim"}

    front = (dev.cameras["front"], FrontView(cell.cameras["front"]))
    env = RobotCell(cell, dev.supervisor, dev.cameras["top"], TopView(cell.cameras["top"]),
                    "towel", operator, cameras=dev.cameras, front=front)  # fmt: skip
    try:
        scene.clear()
        env.capture_background()
        ep = run_episode(env, "dextairity-fixed", HeuristicPolicy("dextairity-fixed"),
                         1_000_021, max_steps=1)  # fmt: skip
        truth = seen_by_the_simulator(scene, start[0])
        print(f"cloth: coverage {ep.coverage}, the simulator's {truth[0]:.3f}, {truth[-1]:.3f}")
        assert laid == [1_000_021] and ep.ended == "", ep.ended
        # The grippers closed on the cloth and carried it; the jet blew.
        assert [a for a, _n in scene.grasps] == ["left", "right"]
        assert all(n > 0 for _a, n in scene.grasps), scene.grasps
        assert scene.pump_on_s > 2.0
        # The cloth lies on the table again, and the bridge saw what the simulator has.
        x = scene.world.sim.positions(0)
        assert x[:, 2].max() < 0.15 and not env.holding
        assert ep.coverage[0] == pytest.approx(truth[0], abs=0.05)
        assert ep.coverage[-1] == pytest.approx(truth[-1], abs=0.05)
    finally:
        env.close()
        dev.close()


def test_bridge_run_with_an_operator_at_its_terminal_on_simulated_cloth(live, tmp_path) -> None:
    """`dextairity bridge run` (waiting for Enter, as at a real cell) into a learner over
    Zenoh: this test is the operator, clearing the table and laying the crumpled towel when
    the bridge asks; the episode the learner stores was acted with the learner's weights,
    starts and ends at the simulator's own coverage, its grasp closed both grippers on the
    cloth and the jet blew."""
    import re
    import subprocess
    import sys
    import threading
    import time

    from shared.recording.episodes import read_episode
    from shared.transport.session import free_port
    from tests.support.learner import start_learner

    scene, sim = live
    scene.grasps.clear()
    blown = scene.pump_on_s
    ep = f"tcp/127.0.0.1:{free_port()}"
    common = ["--run", "lv", "--runs-root", str(tmp_path)]
    nets = ["--width", "8", "--blocks", "0"]
    log = tmp_path / "learner.log"
    learner = start_learner([*common, "--listen", ep, "--episodes", "1", "--min-replay", "1",
                             *nets], log)  # fmt: skip
    out: list[str] = []
    start: list[int] = []
    try:
        bridge = subprocess.Popen([sys.executable, "-m", "services.cli", "bridge", "run",
                                   *common, "--connect", ep, "--cell", str(sim.cell_path),
                                   "--cloth", "towel", "--operator", "sim", "--episodes", "1",
                                   "--max-steps", "1", *nets], stdin=subprocess.PIPE,
                                  stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                  bufsize=1)  # fmt: skip

        def operator() -> None:
            for line in bridge.stdout:
                out.append(line)
                if m := re.search(r"lay the towel down crumpled \(episode seed (\d+)\)", line):
                    scene.lay_cloth(*TOWEL, seed=int(m.group(1)))
                    time.sleep(0.5)
                    start.append(len(scene.truth["top"]))
                elif "clear the table (no cloth)" in line:
                    scene.clear()
                else:
                    continue
                bridge.stdin.write("\n")
                bridge.stdin.flush()

        t = threading.Thread(target=operator, daemon=True)
        t.start()
        assert bridge.wait(400) == 0, "".join(out)[-3000:]
        t.join(10)
        assert learner.wait(300) == 0, log.read_text()[-3000:]
    finally:
        for p in (learner, locals().get("bridge")):
            if p is not None and p.poll() is None:
                p.kill()
    (path,) = sorted((tmp_path / "lv").glob("episodes/*/*.mcap"))
    got = read_episode(path)
    end = got["end"]
    assert path.parent.name == "bridge-0" and end.complete and dict(end.notes)["who"] == "sim"
    assert len(start) == 1
    truth = seen_by_the_simulator(scene, start[0])
    assert end.coverage[0] == pytest.approx(truth[0], abs=0.05)
    assert end.coverage[-1] == pytest.approx(truth[-1], abs=0.05)
    assert [a for a, _n in scene.grasps] == ["left", "right"]
    assert all(n > 0 for _a, n in scene.grasps) and scene.pump_on_s > blown
    assert len(got["transitions"]) >= 1
    # It acted with the learner's weights (the version it loaded; -1 would be its own).
    (version,) = re.findall(r"bridge-0: episode 0 seed \d+ .* weights v(-?\d+)", "".join(out))
    assert int(version) >= 0
    assert all(m["weights_version"] == int(version) for _h, _s, m in got["transitions"])


@pytest.fixture(scope="module")
def live_bag(tmp_path_factory):
    """The bag cell (as in test_bridge_bag: the arms on pedestals) with a world under it."""
    from services.robot_bridge.simulated.cell import SimulatedCell
    from services.robot_bridge.simulated.scene import LiveCamera, LiveScene
    from shared.sim.bag import bag_spec, open_threshold
    from tests.integration.test_bridge_bag import BASES, HOMES
    from tests.support import bag_frames as bf

    scene = LiveScene({"top": LiveCamera(bf.TOP_K, bf.top_extrinsics(), bf.TOP_SIZE, depth=True),
                       "side": LiveCamera(bf.SIDE_K, bf.side_extrinsics(), bf.SIDE_SIZE,
                                          table=False)}, speedup=SPEEDUP)  # fmt: skip
    extra = (f"[bag]\norigin = {list(bf.ORIGIN)}\nhang_s = 0.5\n"
             f"[bags]\nbag-train = {open_threshold(bag_spec('bag-train'))}\n"
             "[pump]\nzone_min = [-0.2, -0.55, 0.3]\nzone_max = [0.2, -0.15, 1.0]\n")  # fmt: skip
    try:
        with SimulatedCell(tmp_path_factory.mktemp("livebag"), [], bf.TOP_K,
                           bf.top_extrinsics(), first_host=101, motion_speedup=SPEEDUP,
                           bases=BASES, homes=HOMES, cameras=scene.cell_file_cameras(),
                           extra=extra) as cell:  # fmt: skip
            scene.attach(cell)
            yield scene, cell
    finally:
        scene.stop()


def test_air_opens_a_simulated_bag_under_the_simulated_arms_and_a_shake_rocks_it(live_bag):
    """The bag cell closed loop: the operator (this test) hangs the simulator's bag where the
    grippers hold it; the fixed blow, made by the simulated blower arm, opens it within four
    blows as the side camera sees it, and the areas the bridge measured are the simulator's
    own at those moments within 10 %; a shake rocks the next bag, the bridge seeing the
    simulator's largest area."""
    import time

    from services.robot_bridge.bag_env import RobotBagCell
    from services.robot_bridge.connect import connect_cell
    from shared.envs.bag import run_bag_episode
    from tests.support.bag_frames import ORIGIN

    scene, sim = live_bag
    cell = load_cell_file(sim.cell_path)
    dev = connect_cell(cell)

    hung: list[float] = []

    def operator(seed: int) -> dict[str, str]:
        scene.hang_bag("bag-train", seed, ORIGIN)
        hung.append(time.monotonic())
        return {"who": "sim"}

    told: list[str] = []

    def attend(message: str) -> None:  # the last bag is let go: the operator takes it away
        told.append(message)
        scene.clear()

    env = RobotBagCell(cell, dev.supervisor, dev.cameras["top"], dev.cameras["side"],
                       "bag-train", operator, cameras=dev.cameras, attend=attend)  # fmt: skip
    try:
        env.capture_background()
        scene.clear()
        t0 = time.monotonic()
        blow = run_bag_episode(env, "dextairity-fixed", 1_000_011)
        assert blow.ended == "" and blow.success, (blow.areas, env.threshold)
        assert scene.pump_on_s > 1.0
        # The simulator's side area at the frames the bridge measured (the last 2 s of each
        # blow's 4 s of air) against the bridge's mean of them.
        sim_areas = [a for t, a in scene.truth["side"] if t > t0]
        assert max(sim_areas) >= 0.9 * env.threshold
        assert blow.areas[-1] == pytest.approx(float(np.mean(sim_areas[-40:])), rel=0.10), (
            blow.areas,
            sim_areas[-40:],
        )
        print(
            f"bag: the bridge's areas {blow.areas}, threshold {env.threshold:.4f}, the "
            f"simulator's {np.mean(sim_areas[-40:]):.4f}"
        )
        t1 = time.monotonic()
        shake = run_bag_episode(env, "shake", 1_000_012)
        assert shake.ended == ""
        # The grippers rocked the bag (the simulator's bag swung from side to side) and the
        # largest area the bridge saw is the simulator's largest at its frames (a thin, closed
        # bag reads up to ~25 % larger through the camera's perspective). Whether a shake
        # opens a bag is the simulator's (its Table III: 0-4 % of the time), not this test's.
        sim_shake = [a for t, a in scene.truth["side"] if t > t1]
        assert len(sim_shake) >= SWINGS + 1
        y = np.array([c[1] for t, c in scene.centroids if t > max(t1, hung[-1])])
        assert y.max() - y.min() > SHAKE_AMPLITUDE, (y.min(), y.max())  # hanging still: ~1 cm
        print(f"shake: the bag's centre swung {y.min():+.3f}..{y.max():+.3f} m in y")
        print(
            f"shake: the bridge's largest {shake.areas[0]:.4f}, the simulator's "
            f"{max(sim_shake[-(SWINGS + 1) :]):.4f} (from {min(sim_shake):.4f})"
        )
        assert shake.areas[0] == pytest.approx(max(sim_shake[-(SWINGS + 1) :]), rel=0.3)
        assert told == ["the bag is let go: take it out of the cell, then confirm"]
    finally:
        env.close()
        dev.close()

"""`dextairity bridge check` against a simulated cell: three simulated UR controllers on
loopback (127.0.0.31-33), a simulated WSG50, an RG2 on the right arm's tool output, the pump
on the blower arm's DO5, a camera that is a recorded video file and one that is missing. The
check reads every device's state as the devices report it, takes no control of any arm (no
control script uploaded), and names what is wrong: a missing camera, the pump left on, an arm
in protective stop, a controller that is not there."""

from __future__ import annotations

import importlib.util
import json
import math
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from services.robot_bridge.backends.ur5 import UR5Arm
from services.robot_bridge.cell_file import load_cell_file
from services.robot_bridge.simulated.ur_controller import ControllerProcess
from services.robot_bridge.simulated.wsg50 import SimWSG50

pytestmark = [
    pytest.mark.integration,
    pytest.mark.skipif(
        importlib.util.find_spec("rtde_control") is None,
        reason='ur_rtde is not installed: pip install -e ".[robot]"',
    ),
]

HALF_PI = math.pi / 2
Q0 = (math.pi, -HALF_PI, HALF_PI, -HALF_PI, -HALF_PI, -HALF_PI)
HOSTS = {"left": "127.0.0.31", "right": "127.0.0.32", "blower": "127.0.0.33"}


def check(cell: Path) -> tuple[int, dict[str, dict], str]:
    res = subprocess.run(
        [
            sys.executable,
            "-m",
            "services.cli",
            "bridge",
            "check",
            "--cell",
            str(cell),
            "--timeout",
            "3",
            "--json",
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert res.stdout.strip().startswith("["), res.stderr
    return res.returncode, {r["device"]: r for r in json.loads(res.stdout)}, res.stderr


@pytest.fixture(scope="module")
def cell(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("cell")
    video = tmp / "top.avi"
    out = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 10, (64, 48))
    for i in range(5):
        frame = np.full((48, 64, 3), (40, 90, 160), np.uint8)  # BGR
        frame[:, : 10 + 5 * i] = 255
        out.write(frame)
    out.release()
    ctls = [ControllerProcess(h, q0=Q0) for h in HOSTS.values()]
    wsg = SimWSG50(host="127.0.0.1", port=0, part_width=40.0).start()
    text = "\n".join(
        [f'[arms.{n}]\nhost = "{h}"' for n, h in HOSTS.items()]
        + [
            f'[grippers.left]\nkind = "wsg50"\nhost = "127.0.0.1"\nport = {wsg.address[1]}',
            '[grippers.right]\nkind = "rg2"\ntool_output = 0',
            "[pump]\noutput = 5",
            f'[cameras.top]\nkind = "opencv"\ndevice = "{video}"',
            f'[cameras.side]\nkind = "opencv"\ndevice = "{tmp / "missing.avi"}"',
        ]
    )
    path = tmp / "cell.toml"
    path.write_text(text + "\n")
    try:
        yield path, dict(zip(HOSTS, ctls, strict=True)), wsg
    finally:
        wsg.stop()
        for c in ctls:
            c.stop()


def test_check_reads_every_device_and_names_the_missing_camera(cell) -> None:
    path, ctls, wsg = cell
    rc, r, _ = check(path)
    assert rc == 1  # the side camera is missing
    assert [d for d, v in r.items() if not v["ok"]] == ["camera side"]
    assert (
        "NotConnected" in r["camera side"]["error"] and "missing.avi" in r["camera side"]["error"]
    )
    for name, ctl in ctls.items():
        st = r[f"arm {name}"]["state"]
        assert np.allclose(st["q_deg"], np.degrees(Q0), atol=0.01)
        assert st["connected"] and not st["protective_stop"] and st["mode"] == "RUNNING"
        sim = ctl.fault("state")
        assert sim["program"] is None  # no control script was uploaded: nothing taken over
    assert r["gripper left"]["state"]["width_mm"] == pytest.approx(wsg.width, abs=0.01)
    assert r["gripper right"]["state"]["fingers"] == "open"
    assert r["pump"]["state"] == {"on": False}
    top = r["camera top"]["state"]
    assert top["size"] == [64, 48] and not top["depth"] and not top["calibrated"]
    assert 100 < top["mean"] < 200  # the recorded frame, not a black one
    # The table a person reads: one line a device, the failure named.
    res = subprocess.run(
        [
            sys.executable,
            "-m",
            "services.cli",
            "bridge",
            "check",
            "--cell",
            str(path),
            "--timeout",
            "3",
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    lines = res.stdout.splitlines()
    assert (
        len(lines) == len(r) + 1
        and lines[-1] == f"{len(r) - 1} of {len(r)} devices OK; 1 need attention"
    )
    assert any(line.startswith("FAIL camera side") for line in lines)


def test_check_reports_the_pump_left_on_and_an_arm_in_protective_stop(cell) -> None:
    path, ctls, _ = cell
    spec = load_cell_file(path).arms["blower"]
    with UR5Arm("blower", spec) as arm:  # someone left the pump on
        arm.set_digital_out(5, True)
    ctls["right"].fault("pstop")
    try:
        rc, r, _ = check(path)
    finally:
        with UR5Arm("blower", spec) as arm:
            arm.set_digital_out(5, False)
    assert rc == 1
    assert r["pump"]["state"]["on"] is True and "pump is ON" in r["pump"]["error"]
    assert not r["arm right"]["ok"] and "protective stop" in r["arm right"]["error"]
    assert r["arm right"]["state"]["protective_stop"] is True
    assert r["arm left"]["ok"] and r["gripper left"]["ok"]


def test_a_controller_that_is_not_there_is_named_and_the_rest_still_checked(cell, tmp_path):
    path, _, _ = cell
    text = path.read_text().replace(HOSTS["left"], "127.0.0.39")  # nothing listens there
    other = tmp_path / "cell.toml"
    other.write_text(text)
    rc, r, _ = check(other)
    assert rc == 1 and not r["arm left"]["ok"]
    assert "127.0.0.39" in r["arm left"]["error"] and "NotConnected" in r["arm left"]["error"]
    assert r["gripper left"]["ok"] and r["arm blower"]["ok"] and r["pump"]["ok"]


def test_a_bad_cell_file_is_refused_naming_the_field(tmp_path) -> None:
    bad = tmp_path / "cell.toml"
    bad.write_text(
        '[arms.left]\nhost = "127.0.0.31"\n[arms.right]\nhost = "127.0.0.32"\n'
        '[arms.blower]\nhost = "127.0.0.33"\n[pump]\noutput = 9\n'
    )
    res = subprocess.run(
        [sys.executable, "-m", "services.cli", "bridge", "check", "--cell", str(bad)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert res.returncode == 2 and "pump.output" in res.stderr and "9" in res.stderr

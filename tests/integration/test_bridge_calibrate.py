"""`dextairity bridge calibrate` on recorded frames of a known scene: a ChArUco board lying on
the table where the cell file says, seen by a camera whose true pose the test chose (the
frames rendered through the camera's pinhole model, with sensor noise, and played back as an
OpenCV image sequence). The extrinsics written into the cell file are the true pose to a few
millimetres and a fraction of a degree; the file keeps its comments; cameras that cannot be
calibrated are named with the reason."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from services.robot_bridge.calibrate import board_of, cell_from_board
from services.robot_bridge.cell_file import BoardSpec, load_cell_file

pytestmark = pytest.mark.integration

BOARD = BoardSpec(squares_x=9, squares_y=7, square_m=0.06, marker_m=0.045,
                  origin=(0.10, -0.20, 0.0), yaw_deg=30.0)  # fmt: skip
"""An A2 board (0.54 x 0.42 m): a small one's tilt is poorly seen from 0.9 m."""
K = np.array([[610.0, 0.0, 322.0], [0.0, 605.0, 236.0], [0.0, 0.0, 1.0]])
SIZE = (640, 480)


def _rot(axis: str, deg: float) -> np.ndarray:
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    i, j = {"x": (1, 2), "y": (2, 0), "z": (0, 1)}[axis]
    r = np.eye(3)
    r[i, i], r[i, j], r[j, i], r[j, j] = c, -s, s, c
    return r


def true_camera() -> np.ndarray:
    """The top camera: 0.9 m above the board's middle, looking down, tilted 8 deg, turned."""
    t = np.eye(4)
    t[:3, :3] = _rot("z", 40.0) @ np.diag([1.0, -1.0, -1.0]) @ _rot("x", 8.0)
    t[:3, 3] = (0.44, -0.25, 0.9)
    return t


def render(t_cell_cam: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """The board as the camera sees it (BGR), with sensor noise."""
    ppm = 2000.0
    b = BOARD
    img = board_of(b).generateImage(
        (int(b.squares_x * b.square_m * ppm), int(b.squares_y * b.square_m * ppm)), marginSize=0
    )
    t = np.linalg.inv(t_cell_cam) @ cell_from_board(b)  # board in the camera
    h = K @ np.column_stack([t[:3, 0], t[:3, 1], t[:3, 3]]) @ np.diag([1 / ppm, 1 / ppm, 1.0])
    view = cv2.warpPerspective(img, h, SIZE, flags=cv2.INTER_AREA, borderValue=235)
    noisy = view.astype(np.float64) + rng.normal(0, 3.0, view.shape)
    return cv2.cvtColor(np.clip(noisy, 0, 255).astype(np.uint8), cv2.COLOR_GRAY2BGR)


def write_cell(tmp: Path, frames: int = 6) -> Path:
    rng = np.random.default_rng(0)
    for i in range(frames):
        cv2.imwrite(str(tmp / f"top_{i:02d}.png"), render(true_camera(), rng))
        cv2.imwrite(str(tmp / f"blank_{i:02d}.png"), np.full((480, 640, 3), 200, np.uint8))
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    text = f"""# the test cell
[arms.left]
host = "127.0.0.51"
[arms.right]
host = "127.0.0.52"
[arms.blower]
host = "127.0.0.53"

[board]  # printed at 100 %, measured
squares_x = 9
squares_y = 7
square_m = 0.06
marker_m = 0.045
origin = [{BOARD.origin[0]}, {BOARD.origin[1]}, {BOARD.origin[2]}]
yaw_deg = {BOARD.yaw_deg}

[cameras.top]
kind = "opencv"
device = "{tmp / "top_%02d.png"}"
intrinsics = [{fx}, {fy}, {cx}, {cy}]  # from the camera's own calibration

[cameras.front]
kind = "opencv"
device = "{tmp / "blank_%02d.png"}"
intrinsics = [{fx}, {fy}, {cx}, {cy}]

[cameras.side]
kind = "opencv"
device = "{tmp / "top_%02d.png"}"
"""
    path = tmp / "cell.toml"
    path.write_text(text)
    return path


def calibrate(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "services.cli", "bridge", "calibrate", *args],
                          capture_output=True, text=True, timeout=120)  # fmt: skip


def test_calibrate_finds_the_true_camera_pose_and_writes_it_into_the_cell_file(tmp_path):
    path = write_cell(tmp_path)
    before = path.read_text()
    res = calibrate("--cell", str(path), "--camera", "top", "--frames", "6")
    assert res.returncode == 0, res.stdout + res.stderr
    line = next(x for x in res.stdout.splitlines() if x.startswith("OK   camera top"))
    assert "6 frames" in line
    rms = float(line.split("reprojection ")[1].split(" px")[0])
    assert rms < 1.0  # px
    cell = load_cell_file(path)
    ext, truth = np.asarray(cell.cameras["top"].extrinsics), true_camera()
    assert np.linalg.norm(ext[:3, 3] - truth[:3, 3]) < 0.004  # m
    angle = math.degrees(math.acos(np.clip((np.trace(ext[:3, :3].T @ truth[:3, :3]) - 1) / 2,
                                           -1, 1)))  # fmt: skip
    assert angle < 0.3
    assert np.allclose(ext[:3, :3] @ ext[:3, :3].T, np.eye(3), atol=1e-5)  # a rotation
    text = path.read_text()
    assert "# from the camera's own calibration" in text and "# the test cell" in text
    assert (tmp_path / "cell.toml.bak").read_text() == before
    assert cell.cameras["front"].extrinsics is None  # only the camera asked for


def test_cameras_that_cannot_be_calibrated_are_named_and_the_others_saved(tmp_path):
    path = write_cell(tmp_path, frames=3)
    res = calibrate("--cell", str(path), "--frames", "3")
    assert res.returncode == 1
    out = res.stdout
    assert "FAIL camera front: no ChArUco board" in out  # blank frames
    assert "FAIL camera side: cameras.side.intrinsics is missing" in out
    assert "OK   camera top" in out
    cell = load_cell_file(path)
    assert cell.cameras["top"].extrinsics is not None and cell.cameras["side"].extrinsics is None


def test_a_wrong_board_in_the_cell_file_is_refused_naming_the_field(tmp_path):
    path = write_cell(tmp_path, frames=1)
    path.write_text(path.read_text().replace("marker_m = 0.045", "marker_m = 0.07"))
    res = calibrate("--cell", str(path))
    assert res.returncode == 2 and "board.marker_m" in res.stderr and "0.07" in res.stderr
    res = calibrate("--cell", str(path).replace("cell.toml", "none.toml"))
    assert res.returncode == 2 and "not found" in res.stderr

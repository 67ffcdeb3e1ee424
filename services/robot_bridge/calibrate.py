"""``dextairity bridge calibrate``: each camera's pose in the cell frame from a ChArUco board
lying face up on the table at a known place (the cell file's ``[board]``).

Usage::

    cal = calibrate_camera(cell, "top", frames=10)   # CalibrationError naming what is wrong
    print(cal.summary()); save_extrinsics(cell.path, {"top": cal.extrinsics})

Per frame: the board's corners (cv2.aruco's CharucoDetector), the board's pose in the camera
(solvePnP with the camera's ``intrinsics`` and ``distortion`` from the cell file), then
camera-to-cell = cell-from-board (the board's origin and yaw) x board-from-camera. Over the
frames: the mean position and the rotation nearest the mean rotation matrix; the residuals
printed are the reprojection error (px, RMS over every corner of every frame) and the spread
of the per-frame poses (mm and degrees, the largest deviation from the mean): a spread of
millimetres says the board was still and seen sharply, and that the result is repeatable.

The result is written into the cell file (``cameras.NAME.extrinsics``, keeping the file's
comments and layout), the previous file kept beside it as ``CELL.bak``.
"""

from __future__ import annotations

import math
import os
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from services.robot_bridge.cell_file import BoardSpec, CellFile
from services.robot_bridge.devices import DeviceError
from shared.validation import ConfigError


class CalibrationError(DeviceError):
    """A camera that cannot be calibrated: no board in view, too few corners, no intrinsics."""


MIN_CORNERS = 6
"""Fewest ChArUco corners a frame must show for its pose to count."""
MAX_RMS_PX = 3.0
"""A frame whose pose reprojects its corners worse than this (px RMS) does not count."""


def board_of(spec: BoardSpec):
    """The cv2.aruco.CharucoBoard of the cell file's ``[board]``."""
    import cv2

    if not spec.dictionary.startswith("DICT_") or not hasattr(cv2.aruco, spec.dictionary):
        raise ConfigError(
            f"board.dictionary = {spec.dictionary!r}: expected a cv2.aruco "
            "dictionary such as 'DICT_5X5_100'"
        )
    d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, spec.dictionary))
    return cv2.aruco.CharucoBoard((spec.squares_x, spec.squares_y), spec.square_m, spec.marker_m, d)


def cell_from_board(spec: BoardSpec) -> npt.NDArray[np.float64]:
    """The board's frame in the cell frame (4 x 4): x at ``yaw_deg``, face up, so its z (x
    cross y, OpenCV's board normal) points down into the table."""
    c, s = math.cos(math.radians(spec.yaw_deg)), math.sin(math.radians(spec.yaw_deg))
    rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    t = np.eye(4)
    t[:3, :3] = rz @ np.diag([1.0, -1.0, -1.0])
    t[:3, 3] = spec.origin
    return t


def _camera_matrix(name: str, cell: CellFile):
    spec = cell.cameras[name]
    if spec.intrinsics is None:
        raise CalibrationError(
            f"camera {name}: cameras.{name}.intrinsics is missing in "
            f"{cell.path}: expected [fx, fy, cx, cy] in pixels (the "
            "camera's own calibration)"
        )
    fx, fy, cx, cy = spec.intrinsics
    k = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
    dist = np.zeros(5) if spec.distortion is None else np.asarray(spec.distortion, np.float64)
    return k, dist


@dataclass(frozen=True)
class Calibration:
    camera: str
    extrinsics: npt.NDArray[np.float64]
    """Camera-to-cell, 4 x 4."""
    frames: int
    corners: int
    """ChArUco corners per frame, the fewest."""
    reprojection_px: float
    position_spread_mm: float
    angle_spread_deg: float

    def summary(self) -> str:
        p, look = self.extrinsics[:3, 3], self.extrinsics[:3, 2]
        return (
            f"camera {self.camera}: {self.frames} frames, >= {self.corners} corners each; "
            f"reprojection {self.reprojection_px:.2f} px RMS; spread "
            f"{self.position_spread_mm:.1f} mm, {self.angle_spread_deg:.2f} deg; at "
            f"({p[0]:.3f}, {p[1]:.3f}, {p[2]:.3f}) m in the cell, looking along "
            f"({look[0]:.2f}, {look[1]:.2f}, {look[2]:.2f})"
        )


def board_pose(image: npt.NDArray[np.uint8], board, k, dist):
    """(board-in-camera 4 x 4, corners, reprojection squared errors) of one RGB image, or None
    when fewer than MIN_CORNERS corners are seen or their pose reprojects worse than
    MAX_RMS_PX."""
    import cv2

    gray = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY) if image.ndim == 3 else image
    corners, ids, _, _ = cv2.aruco.CharucoDetector(board).detectBoard(gray)
    if ids is None or len(ids) < MIN_CORNERS:
        return None
    obj, img = board.matchImagePoints(corners, ids)
    ok, rvec, tvec = cv2.solvePnP(obj, img, k, dist)
    if not ok:
        return None
    proj, _ = cv2.projectPoints(obj, rvec, tvec, k, dist)
    err2 = ((proj.reshape(-1, 2) - img.reshape(-1, 2)) ** 2).sum(axis=1)
    if not float(tvec.ravel()[2]) > 0 or not np.sqrt(err2.mean()) < MAX_RMS_PX:
        return None  # a degenerate solution (too few corners, all on a line)
    t = np.eye(4)
    t[:3, :3] = cv2.Rodrigues(rvec)[0]
    t[:3, 3] = tvec.ravel()
    return t, len(ids), err2


def calibrate_images(name: str, cell: CellFile, images) -> Calibration:
    """Calibration of camera ``name`` from RGB ``images`` (frames of it)."""
    k, dist = _camera_matrix(name, cell)
    board = board_of(cell.board)
    base = cell_from_board(cell.board)
    poses, counts, errs, missed = [], [], [], 0
    for im in images:
        found = board_pose(im, board, k, dist)
        if found is None:
            missed += 1
            continue
        t_cam_board, n, e2 = found
        poses.append(base @ np.linalg.inv(t_cam_board))
        counts.append(n)
        errs.append(e2)
    if not poses:
        raise CalibrationError(
            f"camera {name}: no ChArUco board ({cell.board.squares_x} x "
            f"{cell.board.squares_y}, {cell.board.dictionary}) with "
            f">= {MIN_CORNERS} corners in any of {missed} frames: is it in "
            "view, lit, and the board the cell file describes?"
        )
    pos = np.array([p[:3, 3] for p in poses])
    mean_r = np.mean([p[:3, :3] for p in poses], axis=0)
    u, _, vt = np.linalg.svd(mean_r)
    rot = u @ np.diag([1.0, 1.0, np.linalg.det(u @ vt)]) @ vt
    angles = [
        math.degrees(math.acos(np.clip((np.trace(rot.T @ p[:3, :3]) - 1) / 2, -1, 1)))
        for p in poses
    ]
    ext = np.eye(4)
    ext[:3, :3], ext[:3, 3] = rot, pos.mean(axis=0)
    return Calibration(
        name,
        ext,
        len(poses),
        min(counts),
        float(np.sqrt(np.concatenate(errs).mean())),
        float(1000 * np.linalg.norm(pos - pos.mean(axis=0), axis=1).max()),
        float(max(angles)),
    )


def calibrate_camera(cell: CellFile, name: str, frames: int = 10, timeout: float = 2.0):
    """Calibrate camera ``name`` of ``cell`` from ``frames`` of its frames."""
    from services.robot_bridge.backends import open_camera

    if name not in cell.cameras:
        raise ConfigError(
            f"camera {name!r}: the cell file {cell.path} has cameras {sorted(cell.cameras)}"
        )
    _camera_matrix(name, cell)  # before opening anything
    cam = open_camera(name, cell.cameras[name], timeout)
    try:
        images = []
        for _ in range(frames):
            try:
                images.append(cam.frame().rgb)
            except DeviceError:
                if images:  # a recording that ended: calibrate on what came
                    break
                raise
    finally:
        cam.close()
    return calibrate_images(name, cell, images)


def save_extrinsics(path: str | os.PathLike[str], extrinsics: dict[str, np.ndarray]) -> Path:
    """Write ``cameras.NAME.extrinsics`` into the cell file at ``path`` (comments and layout
    kept), the previous file kept as PATH.bak; returns the backup's path."""
    import tomlkit

    p = Path(path)
    doc = tomlkit.parse(p.read_text())
    for name, ext in extrinsics.items():
        rows = tomlkit.array()
        rows.multiline(True)
        for r in np.asarray(ext, np.float64):
            rows.append([round(float(x), 6) for x in r])
        doc["cameras"][name]["extrinsics"] = rows  # type: ignore[index]
    bak = p.with_name(p.name + ".bak")
    shutil.copy2(p, bak)
    tmp = p.with_name(p.name + ".tmp")
    tmp.write_text(tomlkit.dumps(doc))
    os.replace(tmp, p)
    return bak

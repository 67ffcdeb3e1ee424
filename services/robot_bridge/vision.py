"""What the bridge sees: the real top camera's image resampled onto the table plane, on the
simulator's own grids, so the policies and the reward read the same pictures from both cells.

Usage::

    view = TopView(cell.cameras["top"])            # needs intrinsics and extrinsics (calibrate)
    view.set_background(empty_table_rgb)           # the table with no cloth on it
    obs = view.observe(frame_rgb, flat_area=0.36)  # Observation: rgb, depth, mask, coverage
    front = FrontView(cell.cameras["front"])       # the held cloth, for the stretch
    front.set_background(front_rgb_without_cloth)
    sag = front.sag(front_rgb, grips)              # m the held top edge sags below the grippers

Each pixel of the simulator's top-down image (``shared.sim.render.Cameras``: the workspace
square, u along x, v along -y) and each cell of its coverage grid (the wider table image,
4 mm cells) is the table point (x, y, 0) its centre stands for, projected into the camera
with its pinhole model and distortion (``cv2.projectPoints``) and sampled (``cv2.remap``):
a top-down view of the table plane, exact for a flat cloth (a cloth's height shifts it by
``height x offset / camera height``, a few mm for a crumpled one). The cloth is what differs
from the empty table by more than ``threshold`` in some colour channel (then a 3 x 3 opening
drops sensor noise); the policy's image is background-substituted as the paper's were: table
pixels get the simulator's table colour. Coverage is ``coverage_from_mask`` over the table
grid, the same function as the simulator's. Depth: a colour-only camera gives the table's
distance everywhere (the grasp then closes at the table: ``Observation.depth`` is
``camera_height``); a depth camera's frame (m along its optical axis, 0 where it has none) is
sampled at the same table points: the point where each one's ray meets what the camera saw
gives the height above the table, and the simulator's depth is ``camera_height - height`` on
the cloth (the table's distance elsewhere), so grasp points carry the cloth's height.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from services.robot_bridge.cell_file import CameraSpec
from shared.envs.cell import GRIPPER_LINE_Y
from shared.envs.contract import Observation
from shared.envs.sensing import top_edge_sag
from shared.sim.config import CoverageConfig
from shared.sim.coverage import coverage_from_mask
from shared.sim.render import Cameras
from shared.validation import ConfigError


def _grid(xs: npt.NDArray[np.float64], ys: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """(len(ys), len(xs), 3) table points (x, y, 0): row i at ys[i], column j at xs[j]."""
    gx, gy = np.meshgrid(xs, ys)
    return np.stack([gx, gy, np.zeros_like(gx)], axis=-1)


def _check_calibrated(spec: CameraSpec, name: str) -> None:
    """A camera the views map onto the cell needs its pinhole model and its pose."""
    if spec.intrinsics is None:
        raise ConfigError(f"cameras.{name}.intrinsics: missing: expected [fx, fy, cx, cy]")
    if spec.extrinsics is None:
        raise ConfigError(f"cameras.{name}.extrinsics: missing: run `dextairity bridge "
                          "calibrate` first")  # fmt: skip


class _PlaneView:
    """A calibrated camera's image resampled at known points of the cell (a plane's grid),
    and the cloth told from the empty background there."""

    def __init__(self, spec: CameraSpec, cams: Cameras | None, threshold: float,
                 name: str) -> None:  # fmt: skip
        _check_calibrated(spec, name)
        if not 0 < threshold < 255:
            raise ConfigError(f"threshold = {threshold}: expected 0-255 (a colour difference)")
        self.name, self.threshold = name, float(threshold)
        self.cams = cams or Cameras()
        fx, fy, cx, cy = spec.intrinsics
        self.k = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
        self.dist = np.zeros(5) if spec.distortion is None else np.asarray(spec.distortion)
        self.cam_from_cell = np.linalg.inv(np.asarray(spec.extrinsics, np.float64))

    def _maps(self, pts: npt.NDArray[np.float64]):
        """cv2.remap's maps of table points ``pts`` (H, W, 3), and where they are in view."""
        import cv2

        h, w = pts.shape[:2]
        flat = pts.reshape(-1, 3)
        in_cam = flat @ self.cam_from_cell[:3, :3].T + self.cam_from_cell[:3, 3]
        rvec = cv2.Rodrigues(self.cam_from_cell[:3, :3])[0]
        uv, _ = cv2.projectPoints(flat, rvec, self.cam_from_cell[:3, 3], self.k, self.dist)
        uv = uv.reshape(h, w, 2).astype(np.float32)
        front = (in_cam[:, 2] > 0).reshape(h, w)
        uv[~front] = -1.0
        return uv[..., 0].copy(), uv[..., 1].copy(), front

    @staticmethod
    def _sample(rgb: npt.NDArray[np.uint8], maps) -> tuple[np.ndarray, np.ndarray]:
        import cv2

        mx, my, front = maps
        h, w = rgb.shape[:2]
        seen = front & (mx >= 0) & (my >= 0) & (mx <= w - 1) & (my <= h - 1)
        out = cv2.remap(rgb, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
        return out, seen

    def _mask(self, img: np.ndarray, bg: np.ndarray, seen: np.ndarray) -> np.ndarray:
        import cv2

        diff = np.abs(img.astype(np.int16) - bg).max(axis=-1) > self.threshold
        diff = cv2.morphologyEx(diff.astype(np.uint8), cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))
        return diff.astype(bool) & seen


class FrontView(_PlaneView):
    """The front camera's image resampled onto the simulator's front view (an orthographic
    view along +y of ``side_extent``: u along x, v down z) at the plane the held cloth hangs
    in (y = GRIPPER_LINE_Y), so the stretch reads the same picture in both cells and asks the
    simulator's own ``top_edge_sag``."""

    def __init__(
        self, spec: CameraSpec, cams: Cameras | None = None, threshold: float = 40.0,
        name: str = "front", y: float = GRIPPER_LINE_Y,
    ) -> None:  # fmt: skip
        super().__init__(spec, cams, threshold, name)
        (ew, eh), (w, h) = self.cams.config.side_extent, self.cams.config.side_resolution
        xs = (np.arange(w) + 0.5) * ew / w - 0.5 * ew
        zs = eh - (np.arange(h) + 0.5) * eh / h
        gx, gz = np.meshgrid(xs, zs)
        self._front = self._maps(np.stack([gx, np.full_like(gx, y), gz], axis=-1))
        self._bg: np.ndarray | None = None

    def set_background(self, rgb: npt.NDArray[np.uint8]) -> None:
        """What the front camera sees with no cloth held (the arms home)."""
        self._bg = self._sample(rgb, self._front)[0].astype(np.int16)

    def mask(self, rgb: npt.NDArray[np.uint8]) -> npt.NDArray[np.bool_]:
        """The held cloth on the simulator's front grid."""
        if self._bg is None:
            raise RuntimeError(f"camera {self.name}: set_background(no cloth held) first")
        img, seen = self._sample(rgb, self._front)
        return self._mask(img, self._bg, seen)

    def sag(self, rgb: npt.NDArray[np.uint8], grips) -> float:
        """How far (m) the held top edge sags below the grippers (``top_edge_sag``)."""
        return top_edge_sag(self.mask(rgb), [np.asarray(g) for g in grips],
                            self.cams.config.side_extent)  # fmt: skip


class TopView(_PlaneView):
    def __init__(
        self, spec: CameraSpec, cams: Cameras | None = None, threshold: float = 40.0,
        name: str = "top",
    ) -> None:  # fmt: skip
        super().__init__(spec, cams, threshold, name)
        r, half = self.cams.config.resolution, 0.5 * self.cams.config.workspace
        s = self.cams.top_pixel_size
        centres = (np.arange(r) + 0.5) * s
        top_pts = _grid(centres - half, half - centres)
        self._top = self._maps(top_pts)
        # Each top pixel's table point in the camera frame: its ray and its depth along the
        # optical axis (a depth reading d along that ray is the point P_cam * d / P_cam_z).
        cam_pts = top_pts.reshape(-1, 3) @ self.cam_from_cell[:3, :3].T + self.cam_from_cell[:3, 3]
        self._top_cam = cam_pts.reshape(r, r, 3)
        self._cell_from_cam = np.asarray(spec.extrinsics, np.float64)
        t: CoverageConfig = self.cams.table_config
        n = int(round(t.extent / t.cell))
        c = (np.arange(n) + 0.5) * t.cell
        self._table = self._maps(_grid(c - 0.5 * t.extent, 0.5 * t.extent - c))
        self._bg: tuple[np.ndarray, np.ndarray] | None = None

    def set_background(self, rgb: npt.NDArray[np.uint8]) -> None:
        """The empty table (no cloth), as this camera sees it."""
        top, _ = self._sample(rgb, self._top)
        table, _ = self._sample(rgb, self._table)
        self._bg = (top.astype(np.int16), table.astype(np.int16))

    def heights(self, depth: npt.NDArray[np.floating]) -> npt.NDArray[np.float32]:
        """Height above the table, m, of what the camera's ``depth`` frame (m along its
        optical axis; 0 or NaN: none) saw along each top pixel's ray (NaN where it saw none)."""
        import cv2

        mx, my, front = self._top
        d = np.nan_to_num(np.asarray(depth, np.float32), nan=0.0)
        h, w = d.shape
        # Nearest, not linear: a cloth's edge must not blend with the table behind it.
        dd = cv2.remap(d, mx, my, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT)
        seen = front & (dd > 0) & (mx >= 0) & (my >= 0) & (mx <= w - 1) & (my <= h - 1)
        scale = dd / np.where(self._top_cam[..., 2] > 0, self._top_cam[..., 2], 1.0)
        q = self._top_cam * scale[..., None]  # the point seen, camera frame
        z = q @ self._cell_from_cam[2, :3] + self._cell_from_cam[2, 3]
        return np.where(seen, z, np.nan).astype(np.float32)

    def observe(
        self,
        rgb: npt.NDArray[np.uint8],
        flat_area: float,
        depth: npt.NDArray[np.floating] | None = None,
    ) -> Observation:
        """The observation of camera frame ``rgb`` (H, W, 3) and, from a depth camera, its
        ``depth`` frame: the policy's image (background substituted), depth, cloth mask,
        coverage of a cloth of ``flat_area`` m^2."""
        if self._bg is None:
            raise RuntimeError(f"camera {self.name}: set_background(the empty table) first")
        top, seen_top = self._sample(rgb, self._top)
        table, seen_table = self._sample(rgb, self._table)
        mask = self._mask(top, self._bg[0], seen_top)
        out = np.empty_like(top)
        out[:] = np.asarray(self.cams.config.table_rgb, np.uint8)
        out[mask] = top[mask]
        r = self.cams.config.resolution
        cam_h = self.cams.config.camera_height
        out_depth = np.full((r, r), cam_h, np.float32)
        if depth is not None:
            z = self.heights(depth)
            on = mask & np.isfinite(z)
            out_depth[on] = cam_h - np.clip(z[on], 0.0, cam_h)
        cov = coverage_from_mask(self._mask(table, self._bg[1], seen_table),
                                 self.cams.table_cell**2, flat_area)  # fmt: skip
        return Observation(out, out_depth, mask, cov)


class SideView(_PlaneView):
    """The side camera for the bag task: its image resampled onto the simulator's side view
    (``shared.sim.bag.SIDE_RENDER``: looking along -x, u along y, v down z) in the bag's
    mid-plane (x = 0 of the bag frame, whose origin is ``origin`` in the cell), the bag told
    from the background (the grippers at the grip with no bag hung), and its area measured by
    the simulator's own ``side_area`` (a morphological close, the largest blob, m^2). A bag's
    points off the mid-plane (its width, along the camera's axis) are scaled by the camera's
    perspective: a few % on a camera 2 m away; the open threshold is measured with the same
    camera, so it cancels."""

    def __init__(
        self, spec: CameraSpec, origin=(0.0, 0.0, 0.0), threshold: float = 40.0,
        name: str = "side",
    ) -> None:  # fmt: skip
        from shared.sim.bag import SIDE_RENDER

        super().__init__(spec, Cameras(SIDE_RENDER), threshold, name)
        (ew, eh), (w, h) = SIDE_RENDER.side_extent, SIDE_RENDER.side_resolution
        ys = (np.arange(w) + 0.5) * ew / w - 0.5 * ew
        zs = eh - (np.arange(h) + 0.5) * eh / h
        gy, gz = np.meshgrid(ys, zs)
        o = np.asarray(origin, np.float64)
        self._side = self._maps(np.stack([np.full_like(gy, o[0]), gy + o[1], gz + o[2]], -1))
        self._bg: np.ndarray | None = None

    def set_background(self, rgb: npt.NDArray[np.uint8]) -> None:
        """What the side camera sees with no bag hung (the grippers where they will hold it)."""
        self._bg = self._sample(rgb, self._side)[0].astype(np.int16)

    def image(self, rgb: npt.NDArray[np.uint8]) -> npt.NDArray[np.uint8]:
        """The side camera's frame on the simulator's side grid (what the viewers show)."""
        return self._sample(rgb, self._side)[0]

    def mask(self, rgb: npt.NDArray[np.uint8]) -> npt.NDArray[np.bool_]:
        """The bag on the simulator's side grid."""
        if self._bg is None:
            raise RuntimeError(f"camera {self.name}: set_background(no bag hung) first")
        img, seen = self._sample(rgb, self._side)
        return self._mask(img, self._bg, seen)

    def area(self, rgb: npt.NDArray[np.uint8]) -> float:
        """m^2 of bag the side camera sees (``shared.sim.bag.side_area`` of ``mask``)."""
        from shared.sim.bag import side_area

        return side_area(self.mask(rgb), self.cams)


class BagTopView:
    """The top depth camera for the bag task: every depth pixel that differs from the
    background (the grippers at the grip, no bag: the arms drop out) by more than
    ``min_change`` is back-projected into the cell, and the highest point over each pixel of
    the simulator's bag image (``shared.envs.bag.TOP_VIEW``: 0.64 m square, 1 cm pixels,
    centred on the bag frame's origin) makes a height map in the bag frame: the observation
    the bag policy reads (``shared.envs.bag.heights``), its depth ``camera_height - height``
    where the bag is, the table's distance elsewhere, as the simulator's."""

    def __init__(self, spec: CameraSpec, origin=(0.0, 0.0, 0.0), min_change: float = 0.01,
                 name: str = "top") -> None:  # fmt: skip
        from shared.envs.bag import TOP_VIEW

        _check_calibrated(spec, name)
        self.name, self.min_change = name, float(min_change)
        self.cams = Cameras(TOP_VIEW)
        self.origin = np.asarray(origin, np.float64)
        self.intrinsics = np.asarray(spec.intrinsics, np.float64)
        self.dist = None if spec.distortion is None else np.asarray(spec.distortion, np.float64)
        self.cell_from_cam = np.asarray(spec.extrinsics, np.float64)
        self._rays: np.ndarray | None = None
        self._bg: tuple[np.ndarray, np.ndarray] | None = None

    def _ray_table(self, shape: tuple[int, int]) -> np.ndarray:
        """(H, W, 2) normalised image coordinates of every pixel (undistorted)."""
        if self._rays is None or self._rays.shape[:2] != shape:
            import cv2

            h, w = shape
            fx, fy, cx, cy = self.intrinsics
            u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
            if self.dist is None:
                self._rays = np.stack([(u - cx) / fx, (v - cy) / fy], axis=-1)
            else:
                k = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]])
                pts = np.stack([u, v], -1).reshape(-1, 1, 2)
                self._rays = cv2.undistortPoints(pts, k, self.dist).reshape(h, w, 2)
        return self._rays

    def set_background(self, rgb: npt.NDArray[np.uint8], depth: npt.NDArray) -> None:
        """What the camera sees with no bag hung (the grippers where they will hold it)."""
        if depth is None:
            raise ConfigError(f"camera {self.name}: no depth: the bag policy reads the top "
                              "camera's depth (a RealSense)")  # fmt: skip
        self._bg = (np.asarray(rgb), np.nan_to_num(np.asarray(depth, np.float32), nan=0.0))

    def points(self, depth: npt.NDArray) -> tuple[np.ndarray, np.ndarray]:
        """The cell points (N, 3) of the depth pixels that changed from the background, and
        their pixels' flat indices."""
        if self._bg is None:
            raise RuntimeError(f"camera {self.name}: set_background(no bag hung) first")
        d = np.nan_to_num(np.asarray(depth, np.float32), nan=0.0)
        if d.shape != self._bg[1].shape:
            raise ValueError(f"camera {self.name}: depth {d.shape}: expected the background's "
                             f"{self._bg[1].shape}")  # fmt: skip
        bg = self._bg[1]
        changed = (d > 0) & ((bg <= 0) | (np.abs(d - bg) > self.min_change))
        idx = np.flatnonzero(changed)
        rays = self._ray_table(d.shape).reshape(-1, 2)[idx]
        z = d.reshape(-1)[idx].astype(np.float64)
        cam = np.stack([rays[:, 0] * z, rays[:, 1] * z, z], axis=1)
        return cam @ self.cell_from_cam[:3, :3].T + self.cell_from_cam[:3, 3], idx

    def observe(self, rgb: npt.NDArray[np.uint8], depth: npt.NDArray,
                coverage: float = 0.0) -> Observation:  # fmt: skip
        """The bag observation on the simulator's grid (see the class docstring)."""
        cfg = self.cams.config
        r, s, half = cfg.resolution, self.cams.top_pixel_size, 0.5 * cfg.workspace
        pts, idx = self.points(depth)
        local = pts - self.origin
        u = np.floor((local[:, 0] + half) / s).astype(np.int64)
        v = np.floor((half - local[:, 1]) / s).astype(np.int64)
        keep = (u >= 0) & (u < r) & (v >= 0) & (v < r) & (local[:, 2] > 0.0)
        u, v, z, idx = u[keep], v[keep], local[keep, 2], idx[keep]
        height = np.zeros(r * r)
        rgb_out = np.empty((r * r, 3), np.uint8)
        rgb_out[:] = np.asarray(cfg.table_rgb, np.uint8)
        if len(z):
            cell = v * r + u
            order = np.lexsort((z, cell))  # by cell, then height: each cell's highest last
            cell, z, idx = cell[order], z[order], idx[order]
            last = np.r_[cell[1:] != cell[:-1], True]
            height[cell[last]] = z[last]
            rgb_out[cell[last]] = np.asarray(rgb).reshape(-1, 3)[idx[last]]
        mask = (height > 0).reshape(r, r)
        out_depth = np.full((r, r), cfg.camera_height, np.float32)
        out_depth[mask] = cfg.camera_height - np.minimum(height.reshape(r, r)[mask],
                                                         cfg.camera_height)  # fmt: skip
        return Observation(rgb_out.reshape(r, r, 3), out_depth, mask, coverage)

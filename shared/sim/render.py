"""Rendering the cloth from its mesh: top-down RGB, depth and mask; front and side views.

Usage::

    cams = Cameras(RenderConfig())
    obs = cams.top(sim.positions(0), sim.triangles(0), asset.color)   # RGB, depth, mask
    img = cams.front(sim.positions(0), sim.triangles(0), asset.color).rgb

All cameras are orthographic so that a pixel maps linearly to the world. The top-down camera
looks down on the workspace square centred on the origin: image column u grows with x, row v
grows toward -y (the far edge of the table, +y, is at the top of the image, the blower and the
grippers' line at the bottom). Depth is the distance from the camera plane
(``camera_height - z``; the table reads ``camera_height``). The front camera looks along +y
(from the blower toward the cloth), the side camera along -x; their depth is the distance from
their image plane at y = -1 m and x = +1 m. Rendered on demand, never per physics step.
``Cameras.pinhole`` renders the same meshes through a real camera's pinhole model instead (the
robot bridge's simulated cameras).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba as nb
import numpy as np
import numpy.typing as npt

from shared.sim.config import CoverageConfig, RenderConfig

# Light from above, a little from the front-left, so folds read as shading.
_LIGHT = np.array([-0.3, -0.4, 0.866])
_LIGHT /= np.linalg.norm(_LIGHT)


@nb.njit(cache=True)
def rasterize(uv, depth, tri, tri_rgb, width, height, rgb_out, depth_out, mask_out):
    """Z-buffered fill of triangles given in pixel coordinates (nearest = smallest depth).

    uv (N, 2) pixel coordinates (pixel centres at integer + 0.5), depth (N,), tri (T, 3),
    tri_rgb (T, 3) uint8; writes rgb_out (H, W, 3), depth_out (H, W), mask_out (H, W).
    """
    for t in range(tri.shape[0]):
        a, b, c = tri[t, 0], tri[t, 1], tri[t, 2]
        ax, ay, bx, by, cx, cy = uv[a, 0], uv[a, 1], uv[b, 0], uv[b, 1], uv[c, 0], uv[c, 1]
        area = (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)
        if abs(area) < 1e-12:
            continue
        x0 = max(int(math.floor(min(ax, bx, cx))), 0)
        x1 = min(int(math.ceil(max(ax, bx, cx))), width - 1)
        y0 = max(int(math.floor(min(ay, by, cy))), 0)
        y1 = min(int(math.ceil(max(ay, by, cy))), height - 1)
        inv = 1.0 / area
        for py in range(y0, y1 + 1):
            sy = py + 0.5
            for px in range(x0, x1 + 1):
                sx = px + 0.5
                w0 = ((bx - sx) * (cy - sy) - (by - sy) * (cx - sx)) * inv
                w1 = ((cx - sx) * (ay - sy) - (cy - sy) * (ax - sx)) * inv
                w2 = 1.0 - w0 - w1
                if w0 < 0.0 or w1 < 0.0 or w2 < 0.0:
                    continue
                z = w0 * depth[a] + w1 * depth[b] + w2 * depth[c]
                if z < depth_out[py, px]:
                    depth_out[py, px] = z
                    mask_out[py, px] = True
                    rgb_out[py, px, 0] = tri_rgb[t, 0]
                    rgb_out[py, px, 1] = tri_rgb[t, 1]
                    rgb_out[py, px, 2] = tri_rgb[t, 2]


@nb.njit(cache=True)
def rasterize_mask(uv, tri, width, height, mask_out):
    """Occupancy-only fill of triangles in pixel coordinates (for coverage)."""
    for t in range(tri.shape[0]):
        a, b, c = tri[t, 0], tri[t, 1], tri[t, 2]
        ax, ay, bx, by, cx, cy = uv[a, 0], uv[a, 1], uv[b, 0], uv[b, 1], uv[c, 0], uv[c, 1]
        area = (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)
        if abs(area) < 1e-12:
            continue
        x0 = max(int(math.floor(min(ax, bx, cx))), 0)
        x1 = min(int(math.ceil(max(ax, bx, cx))), width - 1)
        y0 = max(int(math.floor(min(ay, by, cy))), 0)
        y1 = min(int(math.ceil(max(ay, by, cy))), height - 1)
        inv = 1.0 / area
        for py in range(y0, y1 + 1):
            sy = py + 0.5
            for px in range(x0, x1 + 1):
                if mask_out[py, px]:
                    continue
                sx = px + 0.5
                w0 = ((bx - sx) * (cy - sy) - (by - sy) * (cx - sx)) * inv
                w1 = ((cx - sx) * (ay - sy) - (cy - sy) * (ax - sx)) * inv
                if w0 >= 0.0 and w1 >= 0.0 and w0 + w1 <= 1.0:
                    mask_out[py, px] = True


def table_mask(
    x: npt.NDArray[np.float64], tri: npt.NDArray[np.int64], config: CoverageConfig
) -> npt.NDArray[np.bool_]:
    """(cells, cells) occupancy of the mesh's top-down projection on ``config``'s fixed world
    grid; row 0 is the far edge (+y)."""
    cells = int(round(config.extent / config.cell))
    half, s = 0.5 * config.extent, config.cell
    uv = np.stack([(x[:, 0] + half) / s, (half - x[:, 1]) / s], axis=1)
    out = np.zeros((cells, cells), np.bool_)
    rasterize_mask(
        np.ascontiguousarray(uv), np.ascontiguousarray(tri, dtype=np.int64), cells, cells, out
    )
    return out


def shade(
    x: npt.NDArray[np.float64],
    tri: npt.NDArray[np.int64],
    color: tuple[int, int, int],
    view_dir: npt.NDArray[np.float64],
) -> npt.NDArray[np.uint8]:
    """(T, 3) uint8 colours: Lambert shading of each triangle's visible side.

    The inside of a garment (a triangle seen from its back) is drawn 20% darker.
    """
    e1 = x[tri[:, 1]] - x[tri[:, 0]]
    e2 = x[tri[:, 2]] - x[tri[:, 0]]
    n = np.cross(e1, e2)
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    facing = n @ -view_dir
    n_vis = np.where(facing[:, None] >= 0, n, -n)
    lum = 0.35 + 0.65 * np.clip(n_vis @ _LIGHT, 0.0, 1.0)
    lum = np.where(facing >= 0, lum, 0.8 * lum)
    return np.clip(lum[:, None] * np.asarray(color, np.float64)[None, :], 0, 255).astype(np.uint8)


@dataclass(frozen=True)
class View:
    """One rendered image."""

    rgb: npt.NDArray[np.uint8]
    """(H, W, 3) colour."""
    depth: npt.NDArray[np.float32]
    """(H, W) distance from the image plane in m."""
    mask: npt.NDArray[np.bool_]
    """(H, W) True where cloth is seen."""


class Cameras:
    """The cell's three orthographic cameras (see the module docstring for their frames)."""

    def __init__(
        self, config: RenderConfig | None = None, table: CoverageConfig | None = None
    ) -> None:
        self.config = config or RenderConfig()
        self.table_config = table or CoverageConfig()
        """The top camera's image of the whole table plane (for coverage)."""

    @property
    def table_cell(self) -> float:
        """Metres per cell of the top camera's table image."""
        return self.table_config.cell

    def table(self, x: npt.NDArray[np.float64], tri: npt.NDArray[np.int64]) -> npt.NDArray:
        """The top camera's cloth mask of the whole table plane (``CoverageConfig``'s grid,
        wider than the workspace image: a cloth past the workspace's edge still counts)."""
        return table_mask(x, tri, self.table_config)

    @property
    def top_pixel_size(self) -> float:
        """Metres per pixel of the top-down image."""
        return self.config.workspace / self.config.resolution

    def world_to_top_pixel(self, xy: npt.ArrayLike) -> npt.NDArray[np.float64]:
        """(…, 2) world x, y -> (…, 2) continuous pixel (u, v) of the top-down image."""
        xy = np.asarray(xy, np.float64)
        half = 0.5 * self.config.workspace
        s = self.top_pixel_size
        return np.stack([(xy[..., 0] + half) / s, (half - xy[..., 1]) / s], axis=-1)

    def top_pixel_to_world(self, uv: npt.ArrayLike) -> npt.NDArray[np.float64]:
        """(…, 2) pixel (u, v) (integer = pixel index) -> world x, y of the pixel's centre."""
        uv = np.asarray(uv, np.float64)
        half = 0.5 * self.config.workspace
        s = self.top_pixel_size
        return np.stack([(uv[..., 0] + 0.5) * s - half, half - (uv[..., 1] + 0.5) * s], axis=-1)

    def top_pixel_to_point(
        self, u: int, v: int, depth: npt.NDArray[np.float64]
    ) -> npt.NDArray[np.float64]:
        """World (x, y, z) seen at top-down pixel (u, v), its height read from ``depth`` (the
        top view's depth image); never below the table."""
        xy = self.top_pixel_to_world([u, v])
        z = max(self.config.camera_height - float(depth[v, u]), 0.0)
        return np.array([xy[0], xy[1], z])

    def _render(self, uv, depth, x, tri, color, view_dir, w, h, far) -> View:
        rgb = np.empty((h, w, 3), np.uint8)
        rgb[:] = np.asarray(self.config.table_rgb, np.uint8)
        dep = np.full((h, w), far, np.float64)
        mask = np.zeros((h, w), np.bool_)
        tri = np.ascontiguousarray(tri, dtype=np.int64)
        rasterize(
            np.ascontiguousarray(uv),
            np.ascontiguousarray(depth),
            tri,
            shade(x, tri, color, view_dir),
            w,
            h,
            rgb,
            dep,
            mask,
        )
        return View(rgb=rgb, depth=dep.astype(np.float32), mask=mask)

    def top(self, x: npt.NDArray[np.float64], tri: npt.NDArray[np.int64], color) -> View:
        """Top-down view of the workspace at RenderConfig.resolution."""
        cfg = self.config
        uv = self.world_to_top_pixel(x[:, :2])
        return self._render(
            uv,
            cfg.camera_height - x[:, 2],
            x,
            tri,
            color,
            np.array([0.0, 0.0, -1.0]),
            cfg.resolution,
            cfg.resolution,
            cfg.camera_height,
        )

    def pinhole(
        self,
        x: npt.NDArray[np.float64],
        tri: npt.NDArray[np.int64],
        color,
        intrinsics,
        extrinsics: npt.NDArray[np.float64],
        size: tuple[int, int],
    ) -> View:
        """What a real camera sees of the mesh: a pinhole model (``intrinsics`` [fx, fy, cx,
        cy] in pixels, no distortion) at ``extrinsics`` (4 x 4 camera to world, the camera
        looking along its +z, image x right and y down, as OpenCV's) with a ``size`` (width,
        height) image. Depth is along the optical axis (a depth camera's), 0 where no mesh is
        seen; triangles behind the camera are dropped. The bridge's simulated cameras."""
        fx, fy, cx, cy = (float(v) for v in intrinsics)
        ext = np.asarray(extrinsics, np.float64)
        cam = (np.asarray(x, np.float64) - ext[:3, 3]) @ ext[:3, :3]
        z = cam[:, 2]
        tri = np.asarray(tri, np.int64)
        tri = tri[(z[tri] > 1e-3).all(axis=1)]
        zs = np.where(z > 1e-3, z, 1.0)
        # OpenCV's pixel centres are integers; the rasteriser's are at integer + 0.5.
        uv = np.stack([fx * cam[:, 0] / zs + cx, fy * cam[:, 1] / zs + cy], axis=1) + 0.5
        w, h = int(size[0]), int(size[1])
        far = 1e6
        view = self._render(uv, z, x, tri, color, ext[:3, 2], w, h, far)
        depth = np.where(view.mask, view.depth, 0.0).astype(np.float32)
        return View(rgb=view.rgb, depth=depth, mask=view.mask)

    def front(self, x: npt.NDArray[np.float64], tri: npt.NDArray[np.int64], color) -> View:
        """Front view: looking along +y at the held cloth; u grows with x, v with -z."""
        (ew, eh), (w, h) = self.config.side_extent, self.config.side_resolution
        uv = np.stack([(x[:, 0] + 0.5 * ew) * w / ew, (eh - x[:, 2]) * h / eh], axis=1)
        return self._render(uv, x[:, 1] + 1.0, x, tri, color, np.array([0.0, 1.0, 0.0]), w, h, 10.0)

    def side(self, x: npt.NDArray[np.float64], tri: npt.NDArray[np.int64], color) -> View:
        """Side view: looking along -x; u grows with y, v with -z."""
        (ew, eh), (w, h) = self.config.side_extent, self.config.side_resolution
        uv = np.stack([(x[:, 1] + 0.5 * ew) * w / ew, (eh - x[:, 2]) * h / eh], axis=1)
        return self._render(
            uv, 1.0 - x[:, 0], x, tri, color, np.array([-1.0, 0.0, 0.0]), w, h, 10.0
        )

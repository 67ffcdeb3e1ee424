"""Camera frames of a known scene for the bridge's tests: a pinhole camera over a textured
table with cloth polygons on it, rendered by casting each pixel's ray onto the table."""

from __future__ import annotations

import math

import numpy as np
from matplotlib.path import Path as Polygon

K = (900.0, 900.0, 640.0, 400.0)
SIZE = (1280, 800)
CLOTH_RGB = (190, 70, 55)


def extrinsics() -> np.ndarray:
    """Camera to cell: 1.6 m above (0.05, -0.35), looking down tilted 15 deg toward +y."""
    c, s = math.cos(math.radians(15)), math.sin(math.radians(15))
    down = np.diag([1.0, -1.0, -1.0])
    tilt = np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    t = np.eye(4)
    t[:3, :3] = down @ tilt
    t[:3, 3] = (0.05, -0.35, 1.6)
    return t


def _table_hits() -> tuple[np.ndarray, np.ndarray]:
    """Each pixel's ray (camera frame (x, y, 1)) to the table: its parameter t (the depth) and
    the (x, y) it hits."""
    fx, fy, cx, cy = K
    w, h = SIZE
    u, v = np.meshgrid(np.arange(w), np.arange(h))
    d = (
        np.stack([(u - cx) / fx, (v - cy) / fy, np.ones_like(u, float)], axis=-1)
        @ extrinsics()[:3, :3].T
    )
    o = extrinsics()[:3, 3]
    t = -o[2] / d[..., 2]
    return t, o[:2] + t[..., None] * d[..., :2]


def render(polygons: list[np.ndarray], rng: np.random.Generator) -> np.ndarray:
    """The camera's frame: each pixel's ray hits the table; cloth inside any polygon."""
    _t, xy = _table_hits()
    w, h = SIZE
    img = np.empty((h, w, 3), np.float64)
    shade = 70 + 10 * np.sin(xy[..., 0] * 9) + 6 * np.cos(xy[..., 1] * 7)  # a wood-like table
    img[:] = shade[..., None] * np.array([1.0, 0.95, 0.8])
    inside = np.zeros((h, w), bool)
    for poly in polygons:
        inside |= Polygon(poly).contains_points(xy.reshape(-1, 2)).reshape(h, w)
    img[inside] = np.array(CLOTH_RGB) * (0.85 + 0.15 * np.cos(xy[inside][:, :1] * 30))
    img += rng.normal(0, 2.0, img.shape)
    return np.clip(img, 0, 255).astype(np.uint8)


def rect(cx: float, cy: float, w: float, h: float, yaw_deg: float) -> np.ndarray:
    c, s = math.cos(math.radians(yaw_deg)), math.sin(math.radians(yaw_deg))
    pts = np.array([[-w, -h], [w, -h], [w, h], [-w, h]]) * 0.5
    return pts @ np.array([[c, s], [-s, c]]) + (cx, cy)


def render_depth(polygons: list[np.ndarray] = (), height: float = 0.0) -> np.ndarray:
    """The camera's depth image (m along its optical axis, float32): the table, and flat
    cloths ``height`` above it inside ``polygons`` (each ray tested against that plane)."""
    t, _xy = _table_hits()  # the camera-frame ray has z = 1: its parameter t is the depth
    if polygons and height > 0:
        o = extrinsics()[:3, 3]
        th = t * (o[2] - height) / o[2]  # the same ray, at the cloth's plane
        xy = o[:2] + (_table_hits()[1] - o[:2]) * (th / t)[..., None]
        up = np.zeros(t.shape, bool)
        for poly in polygons:
            up |= Polygon(poly).contains_points(xy.reshape(-1, 2)).reshape(t.shape)
        t = np.where(up, th, t)
    return t.astype(np.float32)


FRONT_K = (700.0, 700.0, 640.0, 360.0)
FRONT_SIZE = (1280, 720)


def front_extrinsics() -> np.ndarray:
    """The front camera to the cell: 1.1 m in front of the grippers' line (at y = -1.5), 0.35 m
    up, looking along +y (its x along the cell's x, its y down)."""
    t = np.eye(4)
    t[:3, :3] = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
    t[:3, 3] = (0.0, -1.5, 0.35)
    return t


def held_cloth(half: float, top: float, sag: float) -> np.ndarray:
    """A cloth hanging from grippers at x = -+half, height ``top``, its top edge a V sagging
    ``sag`` in the middle, down to the table: (x, z) corners in the grippers' plane."""
    return np.array([[-half, top], [0.0, top - sag], [half, top], [half, 0.0], [-half, 0.0]])


def render_front(polygons: list[np.ndarray], rng: np.random.Generator,
                 plane_y: float = -0.40) -> np.ndarray:  # fmt: skip
    """The front camera's frame: a textured backdrop, and cloths (x, z polygons) in the plane
    y = plane_y."""
    fx, fy, cx, cy = FRONT_K
    w, h = FRONT_SIZE
    u, v = np.meshgrid(np.arange(w), np.arange(h))
    t_cam = front_extrinsics()
    d = np.stack([(u - cx) / fx, (v - cy) / fy, np.ones_like(u, float)], axis=-1) @ t_cam[:3, :3].T
    o = t_cam[:3, 3]
    img = np.empty((h, w, 3), np.float64)
    shade = 90 + 12 * np.sin(d[..., 0] * 40) + 8 * np.cos(d[..., 2] * 30)  # a backdrop
    img[:] = shade[..., None] * np.array([0.8, 0.9, 1.0])
    t = (plane_y - o[1]) / d[..., 1]
    xz = np.stack([o[0] + t * d[..., 0], o[2] + t * d[..., 2]], axis=-1)
    inside = np.zeros((h, w), bool)
    for poly in polygons:
        inside |= Polygon(poly).contains_points(xz.reshape(-1, 2)).reshape(h, w)
    img[inside] = np.array(CLOTH_RGB)
    img += rng.normal(0, 2.0, img.shape)
    return np.clip(img, 0, 255).astype(np.uint8)

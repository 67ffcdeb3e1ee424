"""The bridge's top view on camera frames rendered by ray casting (a tilted, turned pinhole
camera over a textured table with a cloth polygon of known area on it): the coverage it
measures is the polygon's area over the cloth's flat area, the policy's image is the
simulator's grid with the table colour substituted, and a cloth point lands on the pixel the
simulator's camera model gives it."""

from __future__ import annotations

import math

import numpy as np
import pytest
from matplotlib.path import Path as Polygon

from services.robot_bridge.cell_file import CameraSpec
from services.robot_bridge.vision import TopView
from shared.sim.render import Cameras
from shared.validation import ConfigError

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


def render(polygons: list[np.ndarray], rng: np.random.Generator) -> np.ndarray:
    """The camera's frame: each pixel's ray hits the table; cloth inside any polygon."""
    fx, fy, cx, cy = K
    w, h = SIZE
    u, v = np.meshgrid(np.arange(w), np.arange(h))
    d = (
        np.stack([(u - cx) / fx, (v - cy) / fy, np.ones_like(u, float)], axis=-1)
        @ extrinsics()[:3, :3].T
    )
    o = extrinsics()[:3, 3]
    t = -o[2] / d[..., 2]
    xy = o[:2] + t[..., None] * d[..., :2]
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


@pytest.fixture(scope="module")
def view() -> TopView:
    spec = CameraSpec(kind="opencv", device="0", extrinsics=tuple(map(tuple, extrinsics())),
                      intrinsics=K)  # fmt: skip
    v = TopView(spec)
    v.set_background(render([], np.random.default_rng(1)))
    return v


def test_a_flat_cloth_covers_its_own_area(view) -> None:
    cloth = rect(0.05, -0.12, 0.6, 0.45, 20.0)
    obs = view.observe(render([cloth], np.random.default_rng(2)), flat_area=0.6 * 0.45)
    assert obs.coverage == pytest.approx(1.0, abs=0.015)
    cams = Cameras()
    u, v = np.floor(cams.world_to_top_pixel([0.05, -0.12])).astype(int)
    assert obs.mask[v, u] and tuple(obs.rgb[v, u]) != cams.config.table_rgb
    corner = np.floor(cams.world_to_top_pixel([0.5, 0.5])).astype(int)  # bare table
    assert not obs.mask[corner[1], corner[0]]
    assert (obs.rgb[~obs.mask] == np.asarray(cams.config.table_rgb, np.uint8)).all()
    assert obs.depth.shape == obs.mask.shape and np.all(obs.depth == cams.config.camera_height)
    # The mask's area on the policy's grid agrees with the coverage grid's.
    assert obs.mask.sum() * cams.top_pixel_size**2 == pytest.approx(0.27, rel=0.03)


def test_a_folded_cloth_covers_the_fraction_it_shows(view) -> None:
    """Half of a 0.8 x 0.6 m cloth folded over: an 0.4 x 0.6 m rectangle shows, 0.5."""
    folded = rect(-0.1, -0.05, 0.4, 0.6, -35.0)
    scrap = rect(0.3, -0.3, 0.1, 0.1, 0.0)  # and a 0.01 m^2 piece apart
    obs = view.observe(render([folded, scrap], np.random.default_rng(3)), flat_area=0.48)
    assert obs.coverage == pytest.approx((0.24 + 0.01) / 0.48, abs=0.01)


def test_an_uncalibrated_camera_and_a_missing_background_are_refused() -> None:
    with pytest.raises(ConfigError, match=r"cameras\.top\.extrinsics: missing"):
        TopView(CameraSpec(kind="opencv", device="0", intrinsics=K))
    spec = CameraSpec(kind="opencv", device="0", extrinsics=tuple(map(tuple, extrinsics())),
                      intrinsics=K)  # fmt: skip
    with pytest.raises(RuntimeError, match="set_background"):
        TopView(spec).observe(np.zeros((800, 1280, 3), np.uint8), 1.0)

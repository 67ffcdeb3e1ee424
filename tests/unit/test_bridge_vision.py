"""The bridge's top view on camera frames rendered by ray casting (a tilted, turned pinhole
camera over a textured table with a cloth polygon of known area on it): the coverage it
measures is the polygon's area over the cloth's flat area, the policy's image is the
simulator's grid with the table colour substituted, and a cloth point lands on the pixel the
simulator's camera model gives it."""

from __future__ import annotations

import numpy as np
import pytest

from services.robot_bridge.cell_file import CameraSpec
from services.robot_bridge.vision import TopView
from shared.sim.render import Cameras
from shared.validation import ConfigError
from tests.support.camera_frames import K, extrinsics, rect, render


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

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
from tests.support.camera_frames import K, extrinsics, rect, render, render_depth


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


def test_a_depth_camera_gives_the_cloths_height_and_the_grasp_closes_there(view) -> None:
    """A towel lying 5 cm above the table (on a pile), seen with depth: on the cloth the
    simulator's depth is camera_height - 0.05 (within 2 mm, away from its edges, where colour
    and depth see it from slightly different points), the table's elsewhere; a grasp point
    there carries the height and the fingertips close 1 cm below it."""
    import cv2

    from services.robot_bridge.env import GRASP_Z, close_z
    from shared.envs.grasp import edge_coincident_grasp

    towel = rect(0.05, -0.12, 0.6, 0.45, 20.0)
    depth = render_depth([towel], height=0.05)
    obs = view.observe(render([towel], np.random.default_rng(4)), 0.27, depth)
    cams = Cameras()
    cam_h = cams.config.camera_height
    inner = cv2.erode(obs.mask.astype(np.uint8), np.ones((11, 11), np.uint8)).astype(bool)
    assert inner.sum() > 0.6 * obs.mask.sum()
    assert np.abs(obs.depth[inner] - (cam_h - 0.05)).max() < 0.002
    assert np.all(obs.depth[~obs.mask] == cam_h)
    # Without depth, the table's distance everywhere (a colour-only camera).
    flat = view.observe(render([towel], np.random.default_rng(4)), 0.27)
    assert np.all(flat.depth == cam_h)
    u, v = np.floor(cams.world_to_top_pixel([0.05, -0.12]))
    g = edge_coincident_grasp(obs.mask, obs.depth, cams, (float(u), float(v)), 0.0)
    assert g.ok, g.reason
    for p in g.points:
        assert 0.03 < p[2] <= 0.051 and close_z(p) == pytest.approx(p[2] - 0.01)
    assert close_z((0.0, 0.0, 0.0)) == GRASP_Z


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


def test_the_front_view_measures_the_held_edges_sag_as_the_simulator_does() -> None:
    """A cloth held at x = -+0.35 m, 0.3 m up, its top edge a V: the front camera's frame
    resampled onto the simulator's front grid gives the sag (top_edge_sag) within 1 cm; a
    straight edge reads below STRAIGHT; no background is refused."""
    from services.robot_bridge.vision import FrontView
    from shared.envs.sensing import STRAIGHT
    from tests.support.camera_frames import (
        FRONT_K,
        front_extrinsics,
        held_cloth,
        render_front,
    )

    spec = CameraSpec(kind="opencv", device="1", intrinsics=FRONT_K,
                      extrinsics=tuple(map(tuple, front_extrinsics())))  # fmt: skip
    front = FrontView(spec)
    with pytest.raises(RuntimeError, match="set_background"):
        front.sag(render_front([], np.random.default_rng(0)), [(-0.35, -0.4, 0.3)] * 2)
    front.set_background(render_front([], np.random.default_rng(5)))
    grips = [np.array([-0.35, -0.40, 0.30]), np.array([0.35, -0.40, 0.30])]
    for sag in (0.0, 0.04, 0.08):
        frame = render_front([held_cloth(0.35, 0.30, sag)], np.random.default_rng(6))
        got = front.sag(frame, grips)
        if sag == 0.0:
            assert got < STRAIGHT
        else:
            assert got == pytest.approx(sag, abs=0.01)

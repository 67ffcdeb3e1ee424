"""Coverage on the fixed world grid and the cameras' geometry (no physics)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from shared.sim.assets import dress, rectangle, tshirt
from shared.sim.config import RenderConfig
from shared.sim.coverage import CoverageMeter
from shared.sim.mesh import BACK
from shared.sim.render import Cameras


def _placed(asset, yaw: float, shift=(0.0, 0.0)) -> np.ndarray:
    x = asset.mesh.rest.copy()
    c, s = math.cos(yaw), math.sin(yaw)
    x[:, :2] = x[:, :2] @ np.array([[c, s], [-s, c]]) + np.asarray(shift)
    return x


@pytest.mark.parametrize(
    ("w", "h", "res"), [(0.4, 0.4, 40), (0.95, 0.8, 40), (0.7, 0.45, 64), (0.9, 0.9, 16)]
)
@pytest.mark.parametrize("yaw", [0.0, 0.3, 1.1])
def test_flat_rectangle_reads_one(w: float, h: float, res: int, yaw: float) -> None:
    a = rectangle(w, h, resolution=res)
    cov = CoverageMeter().coverage(_placed(a, yaw, (0.013, -0.021)), a.mesh.triangles, a.flat_area)
    assert cov == pytest.approx(1.0, abs=0.02)


@pytest.mark.parametrize("make", [tshirt, dress])
def test_flat_garment_reads_one(make) -> None:
    for seed in range(3):
        a = make(seed)
        cov = CoverageMeter().coverage(_placed(a, 0.2 * seed), a.mesh.triangles, a.flat_area)
        assert cov == pytest.approx(1.0, abs=0.02)


def test_folded_cloth_reads_half_and_grid_is_fixed() -> None:
    a = rectangle(0.8, 0.8, resolution=40)
    x = a.mesh.rest.copy()
    far = x[:, 1] > 0
    x[far, 1] = -x[far, 1]  # far half folded onto the near half
    meter = CoverageMeter()
    assert meter.coverage(x, a.mesh.triangles, a.flat_area) == pytest.approx(0.5, abs=0.02)
    # The same cloth, moved across the world grid, covers the same area.
    areas = [meter.area(_placed(a, 0.0, (dx, 0.0)), a.mesh.triangles) for dx in (0.0, 0.1, 0.237)]
    assert max(areas) - min(areas) < 0.005


def test_top_view_geometry() -> None:
    cams = Cameras(RenderConfig(resolution=128))
    a = rectangle(0.5, 0.3, resolution=30)
    x = a.mesh.rest.copy()
    x[:, 0] += 0.2  # move right
    x[:, 2] = 0.05
    view = cams.top(x, a.mesh.triangles, (10, 200, 30))
    assert view.rgb.shape == (128, 128, 3) and view.rgb.dtype == np.uint8
    assert view.depth.shape == (128, 128) and view.depth.dtype == np.float32
    px = cams.top_pixel_size
    assert view.mask.sum() * px**2 == pytest.approx(0.5 * 0.3, rel=0.05)
    vs, us = np.nonzero(view.mask)
    centre = cams.top_pixel_to_world([us.mean(), vs.mean()])
    assert centre == pytest.approx([0.2, 0.0], abs=px)
    assert np.allclose(view.depth[view.mask], 2.0 - 0.05, atol=1e-5)
    assert np.allclose(view.depth[~view.mask], 2.0)
    assert (view.rgb[view.mask][:, 1] > view.rgb[view.mask][:, 0]).all()  # green cloth
    # Far side of the table (+y) is at the top of the image.
    uv = cams.world_to_top_pixel([[0.0, 0.5], [0.0, -0.5]])
    assert uv[0, 1] < uv[1, 1]
    assert cams.top_pixel_to_world(cams.world_to_top_pixel([0.1, -0.2]) - 0.5) == pytest.approx(
        [0.1, -0.2]
    )


def test_front_and_side_views_see_a_hanging_cloth() -> None:
    cams = Cameras()
    a = rectangle(0.6, 0.4, resolution=20)
    x = np.stack(
        [a.mesh.pattern[:, 0], np.zeros(len(a.mesh.pattern)), 0.4 + a.mesh.pattern[:, 1]], 1
    )
    front = cams.front(x, a.mesh.triangles, a.color)
    side = cams.side(x, a.mesh.triangles, a.color)
    (ew, eh), (w, h) = cams.config.side_extent, cams.config.side_resolution
    assert front.mask.sum() * (ew / w) * (eh / h) == pytest.approx(0.24, rel=0.06)
    assert side.mask.sum() < 0.1 * front.mask.sum()  # edge-on from the side
    rows = np.nonzero(front.mask.any(axis=1))[0]
    assert eh - rows.min() * eh / h == pytest.approx(0.6, abs=2 * eh / h)  # top edge at z = 0.6


def test_garment_inside_is_darker_from_below() -> None:
    a = tshirt(1)
    x = a.mesh.rest.copy()
    back_tris = np.any(a.mesh.layer[a.mesh.triangles] == BACK, axis=1)
    cams = Cameras()
    top = cams.top(x, a.mesh.triangles[back_tris], a.color)  # back panel seen from above: inside
    front = cams.top(x, a.mesh.triangles[~back_tris], a.color)
    assert top.rgb[top.mask].mean() < front.rgb[front.mask].mean()


def test_original_metric_fills_the_inner_outline_and_leaves_gaps_below_half_a_spacing() -> None:
    """The original code's covered area (for comparing with the paper's numbers): on its grid
    over the particles' own box, a flat sheet reads the box and a sheet folded in half half of
    it; an L-shaped sheet reads its notch shrunk by the squares' half-side on both inner edges
    (so a crumpled pile, all outline, reads higher than it covers); squares smaller than the
    spacing leave gaps."""
    from shared.sim.coverage import original_cover_area

    n, d = 51, 0.01  # a 0.5 m sheet
    g = np.stack(np.meshgrid(np.arange(n) * d, np.arange(n) * d, indexing="ij"), -1)
    x = np.concatenate([g.reshape(-1, 2), np.zeros((n * n, 1))], axis=1)
    flat = original_cover_area(x, d / 2)
    assert flat == pytest.approx(0.5**2)
    folded = x[x[:, 1] <= 0.25 + 1e-9]  # the near half; the far half lies on it
    folded = np.concatenate([folded, folded + [0.0, 0.0, 0.003]])
    assert original_cover_area(folded, d / 2) == pytest.approx(0.5 * flat, rel=0.01)
    ell = x[(x[:, 0] <= 0.25 + 1e-9) | (x[:, 1] <= 0.25 + 1e-9)]  # a quarter cut away
    for r in (0.02, 0.05):
        want = 0.25 - (0.25 - r) ** 2  # the notch shrunk by r from both inner edges
        assert original_cover_area(ell, r) == pytest.approx(want, rel=0.02)
        assert original_cover_area(ell, r) > 1.04 * 0.75 * flat  # more than it covers
    gappy = original_cover_area(x, d / 4)
    assert gappy == pytest.approx(n * n * (d / 2) ** 2, rel=0.15) and gappy < 0.5 * flat
    with pytest.raises(ValueError, match="radius = 0"):
        original_cover_area(x, 0.0)

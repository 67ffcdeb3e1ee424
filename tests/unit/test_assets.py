"""Procedural cloth assets: sizes, resolution, reproducibility, seams and openings."""

from __future__ import annotations

import colorsys

import numpy as np
import pytest

from shared.sim.assets import (
    DENSITY_RANGE,
    GARMENT_THICKNESS,
    dress,
    make_asset,
    random_color,
    rectangle,
    tshirt,
)
from shared.sim.catalog import (
    ASSET_KINDS,
    GARMENT_KINDS,
    ORIGINAL_SPACING,
    named_asset,
    rect_edges,
    task_contact,
)
from shared.sim.cloth import ClothAsset
from shared.sim.mesh import BACK, FRONT, SEAM, ClothMesh

SEEDS = range(20)
NOMINAL = {"tshirt": 0.41, "dress": 0.55}
BUILDERS = {"tshirt": tshirt, "dress": dress}


@pytest.fixture(scope="module")
def garments() -> dict[str, list[ClothAsset]]:
    return {kind: [build(s) for s in SEEDS] for kind, build in BUILDERS.items()}


def edge_counts(tri: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    e = np.sort(np.concatenate([tri[:, [0, 1]], tri[:, [1, 2]], tri[:, [2, 0]]]), axis=1)
    return np.unique(e, axis=0, return_counts=True)


def front_boundary(mesh: ClothMesh) -> np.ndarray:
    """(N,) True for vertices on the outline of the front layer (edges of one front triangle)."""
    edges, count = edge_counts(mesh.triangles[mesh.front_triangles()])
    on = np.zeros(mesh.num_particles, bool)
    on[edges[count == 1].ravel()] = True
    return on


def distinct(values: np.ndarray) -> int:
    return len(np.unique(np.round(values, 7)))


# ------------------------------------------------------------------------------ rectangle
@pytest.mark.parametrize(
    ("width", "height", "resolution"),
    [(0.9, 0.9, 40), (0.6, 0.4, 40), (0.33, 0.71, 40), (1.3, 0.5, 16), (0.5, 0.37, 57)],
)
def test_rectangle_area_and_resolution(width: float, height: float, resolution: int) -> None:
    a = rectangle(width, height, resolution=resolution)
    m = a.mesh
    assert a.name == "rect"
    assert np.all(m.layer == FRONT)
    assert abs(m.flat_area - width * height) <= 0.015 * width * height
    long_axis = 0 if width >= height else 1
    assert distinct(m.pattern[:, long_axis]) == resolution
    ext = m.pattern.max(0) - m.pattern.min(0)
    assert ext == pytest.approx([width, height], rel=0.03)
    assert np.allclose(m.pattern.min(0), -m.pattern.max(0))  # centred on the origin
    assert a.mass == pytest.approx(0.2 * width * height, rel=0.02)


def test_rectangle_square_is_exact() -> None:
    m = rectangle(0.9, 0.9, resolution=40).mesh
    assert m.spacing == pytest.approx(0.9 / 39)
    assert m.num_particles == 40 * 40
    assert m.pattern.max(0) == pytest.approx([0.45, 0.45])


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"resolution": 8}, "resolution"),
        ({"resolution": 201}, "resolution"),
        ({"resolution": 40.0}, "resolution"),
        ({"width": -1.0}, "width"),
        ({"width": 0.05}, "width"),
        ({"height": 3.5}, "height"),
        ({"height": float("nan")}, "height"),
        ({"areal_density": 0.0}, "areal_density"),
        ({"areal_density": 6.0}, "areal_density"),
    ],
)
def test_rectangle_rejects_bad_input(kwargs: dict, field: str) -> None:
    args = {"width": 0.5, "height": 0.5, **kwargs}
    with pytest.raises(ValueError, match=field) as err:
        rectangle(**args)
    value = kwargs[field]
    if not (isinstance(value, float) and np.isnan(value)):
        assert str(value) in str(err.value)


# ------------------------------------------------------------------------------- garments
@pytest.mark.parametrize("kind", ["tshirt", "dress"])
def test_mean_area_and_variation(garments: dict[str, list[ClothAsset]], kind: str) -> None:
    areas = np.array([a.flat_area for a in garments[kind]])
    assert abs(areas.mean() - NOMINAL[kind]) <= 0.10 * NOMINAL[kind], areas.mean()
    assert areas.std() > 0.02
    assert np.all((areas > 0.7 * NOMINAL[kind]) & (areas < 1.3 * NOMINAL[kind]))


@pytest.mark.parametrize("kind", ["tshirt", "dress"])
def test_shape_varies_beyond_size(garments: dict[str, list[ClothAsset]], kind: str) -> None:
    ext = np.array([a.mesh.pattern.max(0) - a.mesh.pattern.min(0) for a in garments[kind]])
    aspect = ext[:, 0] / ext[:, 1]
    assert aspect.std() > 0.03


@pytest.mark.parametrize("kind", ["tshirt", "dress"])
def test_same_seed_same_mesh_other_seed_differs(kind: str) -> None:
    build = BUILDERS[kind]
    a, b, c = build(5), build(5), build(6)
    for name in ("pattern", "rest", "triangles", "stretch", "shear", "bend", "layer"):
        assert np.array_equal(getattr(a.mesh, name), getattr(b.mesh, name)), name
    assert (a.color, a.areal_density) == (b.color, b.areal_density)
    assert a.mesh.pattern.shape != c.mesh.pattern.shape or not np.allclose(
        a.mesh.pattern, c.mesh.pattern
    )
    assert a.mesh.flat_area != c.mesh.flat_area
    assert (a.color, a.areal_density) != (c.color, c.areal_density)


@pytest.mark.parametrize("kind", ["tshirt", "dress"])
def test_two_layers_sewn_at_the_seams(garments: dict[str, list[ClothAsset]], kind: str) -> None:
    for a in garments[kind]:
        m = a.mesh
        lay, tri = m.layer, m.triangles
        assert a.name == kind
        assert (lay == SEAM).sum() > 20 and (lay == BACK).sum() > 100
        # Every seam vertex joins both panels.
        with_front = np.zeros(m.num_particles, bool)
        with_back = np.zeros(m.num_particles, bool)
        with_front[tri[np.any(lay[tri] == FRONT, axis=1)].ravel()] = True
        with_back[tri[np.any(lay[tri] == BACK, axis=1)].ravel()] = True
        seam = lay == SEAM
        assert np.all(with_front[seam] & with_back[seam])
        # Seam vertices lie on the outline; the panels lie flat, the back below the front.
        assert np.all(front_boundary(m)[seam])
        assert np.allclose(m.rest[lay == FRONT, 2], GARMENT_THICKNESS)
        assert np.allclose(m.rest[lay == BACK, 2], 0.0)
        # Seams on both sides; a proper two-layer manifold (no edge in three triangles).
        assert np.any(m.pattern[seam, 0] < 0) and np.any(m.pattern[seam, 0] > 0)
        _, count = edge_counts(tri)
        assert count.max() <= 2


@pytest.mark.parametrize("kind", ["tshirt", "dress"])
def test_open_at_neck_and_hem(garments: dict[str, list[ClothAsset]], kind: str) -> None:
    for a in garments[kind]:
        m = a.mesh
        x, y = m.pattern[:, 0], m.pattern[:, 1]
        near_axis = np.abs(x) <= 1.5 * m.spacing
        open_edge = front_boundary(m) & (m.layer == FRONT)
        top = y > 0.5 * (y.min() + y.max())
        assert np.any(open_edge & near_axis & top), "closed at the neck"
        assert np.any(open_edge & near_axis & (y <= y.min() + 1e-9)), "closed at the hem"
        # The neck opening is a notch in the top edge, not a hole: the centre column stops
        # below the top.
        assert y[near_axis].max() < y.max() - 1.5 * m.spacing
        assert not np.any((m.layer == SEAM) & near_axis)


def test_tshirt_open_at_the_cuffs(garments: dict[str, list[ClothAsset]]) -> None:
    for a in garments["tshirt"]:
        m = a.mesh
        x = m.pattern[:, 0]
        open_edge = front_boundary(m) & (m.layer == FRONT)
        assert np.any(open_edge & (x >= x.max() - 2 * m.spacing))
        assert np.any(open_edge & (x <= x.min() + 2 * m.spacing))


@pytest.mark.parametrize("kind", ["tshirt", "dress"])
def test_garment_mass_density_colour(garments: dict[str, list[ClothAsset]], kind: str) -> None:
    for a in garments[kind]:
        assert 0.05 <= a.mass <= 0.4
        assert DENSITY_RANGE[0] <= a.areal_density <= DENSITY_RANGE[1]
        _, s, v = colorsys.rgb_to_hsv(*(c / 255 for c in a.color))
        assert 0.49 <= s <= 0.91 and 0.59 <= v <= 0.96


@pytest.mark.parametrize("kind", ["tshirt", "dress"])
@pytest.mark.parametrize("resolution", [16, 40, 77])
def test_longest_extent_gets_resolution_particles(kind: str, resolution: int) -> None:
    for seed in range(4):
        m = BUILDERS[kind](seed, resolution=resolution).mesh
        ext = m.pattern.max(0) - m.pattern.min(0)
        axis = int(np.argmax(ext))
        assert distinct(m.pattern[:, axis]) == resolution
        assert m.spacing == pytest.approx(ext[axis] / (resolution - 1))


def test_longest_extent_is_usually_width_for_shirts_length_for_dresses(
    garments: dict[str, list[ClothAsset]],
) -> None:
    def wide(a: ClothAsset) -> bool:
        ext = a.mesh.pattern.max(0) - a.mesh.pattern.min(0)
        return bool(ext[0] > ext[1])

    assert sum(wide(a) for a in garments["tshirt"]) >= 15
    assert sum(not wide(a) for a in garments["dress"]) >= 15


def test_overrides_keep_the_shape() -> None:
    a = tshirt(3)
    b = tshirt(3, areal_density=0.25, color=(10, 20, 30))
    assert np.array_equal(a.mesh.pattern, b.mesh.pattern)
    assert (b.areal_density, b.color) == (0.25, (10, 20, 30))
    assert b.mass == pytest.approx(a.mass * 0.25 / a.areal_density)


@pytest.mark.parametrize("build", [tshirt, dress])
def test_garments_reject_bad_input(build) -> None:
    with pytest.raises(ValueError, match="resolution"):
        build(0, resolution=8)
    with pytest.raises(ValueError, match="seed"):
        build(-1)
    with pytest.raises(ValueError, match="areal_density"):
        build(0, areal_density=-0.1)
    with pytest.raises(ValueError, match="color"):
        build(0, color=(0, 0, 300))


# ----------------------------------------------------------------------- colour, dispatch
def test_random_color_is_saturated_and_reproducible() -> None:
    rng = np.random.default_rng(0)
    colors = [random_color(rng) for _ in range(200)]
    for c in colors:
        assert all(isinstance(ch, int) and 0 <= ch <= 255 for ch in c)
        _, s, v = colorsys.rgb_to_hsv(*(ch / 255 for ch in c))
        assert 0.49 <= s <= 0.91 and 0.59 <= v <= 0.96
        assert max(c) - min(c) > 40  # not grey
    assert random_color(np.random.default_rng(4)) == random_color(np.random.default_rng(4))
    assert len(set(colors)) > 190


def test_make_asset_dispatch() -> None:
    r = make_asset("rect", 0, resolution=20, width=0.5, height=0.3)
    assert r.name == "rect" and distinct(r.mesh.pattern[:, 0]) == 20
    assert np.array_equal(make_asset("tshirt", 2).mesh.pattern, tshirt(2).mesh.pattern)
    d = make_asset("dress", 2, resolution=30, areal_density=0.2)
    assert np.array_equal(d.mesh.pattern, dress(2, resolution=30).mesh.pattern)
    assert d.areal_density == 0.2
    with pytest.raises(ValueError, match="width"):
        make_asset("rect", 0, height=0.3)
    with pytest.raises(ValueError, match=r"rect.*tshirt.*dress"):
        make_asset("sock", 0)


def test_task_contact_defaults_per_task_and_names_bad_values() -> None:
    """ "auto" is FleX's particle model for the rectangles and triangles for the garments; an
    explicit model is kept; a bad model or task is refused naming it."""
    assert [task_contact(t) for t in ASSET_KINDS] == [
        "triangle" if t in GARMENT_KINDS else "particle" for t in ASSET_KINDS
    ]
    assert task_contact("xlarge-rect") == "particle" and task_contact("dress") == "triangle"
    assert task_contact("shirt", "particle") == "particle"
    assert task_contact("large-rect", "triangle") == "triangle"
    with pytest.raises(ValueError, match=r"contact = 'spheres'.*'auto'.*triangle.*particle"):
        task_contact("large-rect", "spheres")
    with pytest.raises(ValueError, match="task = 'towel'"):
        task_contact("towel")


def test_a_rectangle_built_at_a_spacing_has_it_whatever_its_size() -> None:
    """With a particle spacing (the original code's 1 cm) every rectangle, large or x-large,
    is that far apart, so the larger cloth has more particles; the same seed draws the same
    edges and fabric as at a resolution; the garments, a spacing outside its range and a bad
    kind are refused, naming the value."""
    counts = {}
    for kind in ("large-rect", "xlarge-rect"):
        for seed in range(4):
            a = named_asset(kind, seed, spacing=ORIGINAL_SPACING)
            w, h = rect_edges(kind, np.random.default_rng(seed))
            assert a.mesh.spacing == pytest.approx(ORIGINAL_SPACING, rel=0.03)
            assert a.mesh.flat_area == pytest.approx(w * h, rel=1e-9)
            b = named_asset(kind, seed)  # by resolution: the same cloth, coarser
            assert b.mesh.flat_area == pytest.approx(a.mesh.flat_area, rel=1e-9)
            assert b.mesh.spacing > 1.5 * a.mesh.spacing
            counts[kind, seed] = a.mesh.rest.shape[0]
    assert min(counts[("xlarge-rect", s)] for s in range(4)) > max(
        counts[("large-rect", s)] for s in range(4)
    )
    assert 6000 < min(counts[("xlarge-rect", s)] for s in range(4))  # 80-95 a side
    with pytest.raises(ValueError, match=r"spacing = 0.01 with the shirt"):
        named_asset("shirt", 0, spacing=0.01)
    with pytest.raises(ValueError, match=r"spacing = 0.2 m: expected 0.004 to 0.06"):
        named_asset("large-rect", 0, spacing=0.2)

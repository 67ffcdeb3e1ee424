"""Procedural cloth assets (nothing downloaded): rectangles, T-shirts and dresses on ``grid_mesh``.

Usage::

    towel = rectangle(0.6, 0.4)                   # 40 particles along the 0.6 m edge
    shirt = tshirt(seed=3)                        # two sewn layers, ~0.41 m^2 flat, random colour
    dress = make_asset("dress", seed=7, resolution=60, areal_density=0.15)
    sim = ClothSim([towel, shirt, dress])

Garments are two panels of one silhouette (front on top, back ``GARMENT_THICKNESS`` below)
sewn together by shared particles along the side and shoulder seams and open at the neck, the
hem and the sleeve ends (arm holes). A silhouette is a polygon in metres (left-right symmetric,
hem at the bottom, neck at the top: +y); a grid cell is on when its centre lies inside it. The
longest extent of the garment spans ``resolution - 1`` cells (``resolution`` particles), and the
grid spacing is then scaled so that the flat area (one layer) hits the seed's target exactly:
the nominal area (CLOTH3D-like: 0.41 m^2 for shirts, 0.55 m^2 for dresses) times a size factor
uniform in [0.85, 1.15]. The shape (proportions, sleeve length and angle, neck size, ...) varies
with the seed as well. Every seed is reproducible (``np.random.default_rng(seed)``).
"""

from __future__ import annotations

import colorsys
import math
from collections import deque
from collections.abc import Sequence
from dataclasses import replace
from typing import Any

import numpy as np
import numpy.typing as npt

from shared.sim.cloth import ClothAsset
from shared.sim.config import DEFAULT_RESOLUTION
from shared.sim.mesh import ClothMesh, grid_mesh

MIN_RESOLUTION, MAX_RESOLUTION = 16, 200
GARMENT_THICKNESS = 0.008
"""Layer separation of a flat garment in m (grid_mesh's ``thickness``)."""
TSHIRT_AREA = 0.41
"""Mean flat (one layer) area of a T-shirt in m^2."""
DRESS_AREA = 0.55
"""Mean flat (one layer) area of a dress in m^2."""
SIZE_SPREAD = 0.15
"""A garment's flat area is its nominal area times U(1 - SIZE_SPREAD, 1 + SIZE_SPREAD)."""
DENSITY_RANGE = (0.10, 0.30)
"""Random areal densities in kg/m^2."""
KINDS = ("rect", "tshirt", "dress")

_PAD = 3  # empty cells around the silhouette's box in the working grid
_FIX_PASSES = 40

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]


# ------------------------------------------------------------------------------------ checks
def _check_number(field: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise ValueError(f"{field} = {value!r}: expected a number")
    if not math.isfinite(float(value)):
        raise ValueError(f"{field} = {value}: expected a finite number")
    return float(value)


def _check_interval(field: str, value: Any, lo: float, hi: float, unit: str) -> float:
    """``lo < value <= hi``, else a ValueError naming the field, the value and the range."""
    v = _check_number(field, value)
    if not lo < v <= hi:
        raise ValueError(f"{field} = {value}: expected a value in ({lo}, {hi}]{unit}")
    return v


def _check_resolution(resolution: Any) -> int:
    ok = isinstance(resolution, int | np.integer) and not isinstance(resolution, bool)
    if not ok or not MIN_RESOLUTION <= resolution <= MAX_RESOLUTION:
        raise ValueError(
            f"resolution = {resolution!r}: expected an integer in [{MIN_RESOLUTION}, "
            f"{MAX_RESOLUTION}] (particles along the longest edge)"
        )
    return int(resolution)


def _check_seed(seed: Any) -> int:
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise ValueError(f"seed = {seed!r}: expected a non-negative integer")
    return int(seed)


def _check_color(color: Any) -> tuple[int, int, int]:
    try:
        rgb = tuple(int(c) for c in color)
    except (TypeError, ValueError):
        raise ValueError(f"color = {color!r}: expected three ints in [0, 255]") from None
    if len(rgb) != 3 or any(not 0 <= c <= 255 for c in rgb):
        raise ValueError(f"color = {color!r}: expected three ints in [0, 255]")
    return rgb  # type: ignore[return-value]


# ------------------------------------------------------------------------------- rectangle
def rectangle(
    width: float,
    height: float,
    resolution: int = DEFAULT_RESOLUTION,
    areal_density: float = 0.2,
    color: Sequence[int] = (200, 60, 60),
) -> ClothAsset:
    """A single-layer rectangular cloth, ``width`` along x and ``height`` along y, centred.

    The longest edge gets ``resolution`` particles (``resolution - 1`` cells); the other edge
    gets ``n = max(1, round(short / (long / (resolution - 1))))`` cells. The spacing is then
    ``sqrt(width * height / (nx * ny))``: the area is exact and both edges are off by the same
    factor (1 for a square, otherwise within half a cell of the short edge). Raises ValueError
    naming the field for width or height outside (0.05, 3.0] m, resolution outside [16, 200]
    or areal_density outside (0, 5] kg/m^2.
    """
    w = _check_interval("width", width, 0.05, 3.0, " m")
    h = _check_interval("height", height, 0.05, 3.0, " m")
    res = _check_resolution(resolution)
    rho = _check_interval("areal_density", areal_density, 0.0, 5.0, " kg/m^2")
    rgb = _check_color(color)
    n_long = res - 1
    n_short = max(1, round(min(w, h) * n_long / max(w, h)))
    nx, ny = (n_long, n_short) if w >= h else (n_short, n_long)
    spacing = math.sqrt(w * h / (nx * ny))
    mesh = grid_mesh(np.ones((ny, nx), bool), spacing)
    return ClothAsset(name="rect", mesh=mesh, areal_density=rho, color=rgb)


# ------------------------------------------------------------------------ polygon helpers
def _outline(
    points: Sequence[Sequence[float]], sewn: Sequence[bool]
) -> tuple[FloatArray, BoolArray]:
    """Segments (K, 2, 2) and sewn flags (K,) of a symmetric outline from its right half.

    ``points`` run from the hem centre (x = 0) around the right side to the neck centre
    (x = 0); ``sewn[k]`` tells whether the edge points[k] -> points[k + 1] is a seam.
    """
    p = np.asarray(points, np.float64)
    flags = np.asarray(sewn, bool)
    if len(flags) != len(p) - 1:
        raise ValueError(f"sewn has {len(flags)} flags: expected one per edge ({len(p) - 1})")
    right = np.stack([p[:-1], p[1:]], axis=1)
    left = right * np.array([-1.0, 1.0])
    return np.concatenate([right, left]), np.concatenate([flags, flags])


def _inside(pts: FloatArray, seg: FloatArray) -> BoolArray:
    """Even-odd point-in-polygon test of (M, 2) points against (K, 2, 2) closed-outline segments."""
    px, py = pts[:, 0:1], pts[:, 1:2]
    x1, y1, x2, y2 = seg[:, 0, 0], seg[:, 0, 1], seg[:, 1, 0], seg[:, 1, 1]
    crosses = (y1 > py) != (y2 > py)
    dy = np.where(y2 == y1, 1.0, y2 - y1)
    xi = x1 + (py - y1) * (x2 - x1) / dy
    return np.count_nonzero(crosses & (px < xi), axis=1) % 2 == 1


def _distances(pts: FloatArray, seg: FloatArray) -> FloatArray:
    """(M, K) distances of (M, 2) points to (K, 2, 2) segments."""
    a = seg[:, 0]
    d = seg[:, 1] - a
    len2 = np.maximum(np.einsum("kd,kd->k", d, d), 1e-30)
    rel = pts[:, None, :] - a[None]
    t = np.clip(np.einsum("mkd,kd->mk", rel, d) / len2, 0.0, 1.0)
    return np.linalg.norm(rel - t[..., None] * d[None], axis=-1)


# ---------------------------------------------------------------------------- grid masks
def _vertex_cell_counts(cells: BoolArray) -> npt.NDArray[np.int64]:
    """(ny + 1, nx + 1): how many of the (up to) four cells around each grid vertex are on."""
    p = np.pad(cells, 1).astype(np.int64)
    return p[:-1, :-1] + p[:-1, 1:] + p[1:, :-1] + p[1:, 1:]


def _checkerboards(cells: BoolArray) -> npt.NDArray[np.int64]:
    """(K, 2) lower-left (row, col) of 2x2 blocks whose on-cells touch only at the corner."""
    a, b = cells[:-1, :-1], cells[:-1, 1:]
    c, d = cells[1:, :-1], cells[1:, 1:]
    return np.argwhere((a & d & ~b & ~c) | (b & c & ~a & ~d))


def _largest_component(cells: BoolArray) -> BoolArray:
    """The largest 4-connected component of a mask."""
    ny, nx = cells.shape
    label = np.full(cells.shape, -1, np.int64)
    sizes: list[int] = []
    for j0, i0 in np.argwhere(cells):
        if label[j0, i0] >= 0:
            continue
        k = len(sizes)
        label[j0, i0] = k
        queue = deque([(int(j0), int(i0))])
        n = 0
        while queue:
            j, i = queue.popleft()
            n += 1
            for jj, ii in ((j + 1, i), (j - 1, i), (j, i + 1), (j, i - 1)):
                if 0 <= jj < ny and 0 <= ii < nx and cells[jj, ii] and label[jj, ii] < 0:
                    label[jj, ii] = k
                    queue.append((jj, ii))
        sizes.append(n)
    if not sizes:
        raise ValueError("the silhouette covers no grid cell: expected a larger garment")
    return label == int(np.argmax(sizes))


def _neighbour_count(cells: BoolArray, j: int, i: int) -> int:
    ny, nx = cells.shape
    return sum(
        1
        for jj, ii in ((j + 1, i), (j - 1, i), (j, i + 1), (j, i - 1))
        if 0 <= jj < ny and 0 <= ii < nx and cells[jj, ii]
    )


def clean_mask(cells: BoolArray) -> BoolArray:
    """One 4-connected component with no cells touching only at a corner (a manifold sheet).

    Of two cells that meet only diagonally, the one with fewer edge neighbours goes; then only
    the largest 4-connected component stays; repeated until nothing changes.
    """
    cells = np.asarray(cells, bool).copy()
    while True:
        changed = False
        for j, i in _checkerboards(cells):
            block = cells[j : j + 2, i : i + 2]
            if not (
                block[0, 0] == block[1, 1]
                and block[0, 1] == block[1, 0]
                and block[0, 0] != block[0, 1]
            ):
                continue  # already resolved by an earlier removal
            pair = [(j, i), (j + 1, i + 1)] if block[0, 0] else [(j, i + 1), (j + 1, i)]
            jj, ii = min(pair, key=lambda c: _neighbour_count(cells, c[0], c[1]))
            cells[jj, ii] = False
            changed = True
        comp = _largest_component(cells)
        if np.any(comp != cells):
            cells, changed = comp, True
        if not changed:
            return cells


# ------------------------------------------------------------------------------ garments
class _Grid:
    """A working grid over an outline: vertex (j, i) at (x0 + i s, y0 + j s).

    The outline's longest extent spans ``resolution - 1`` cells; ``_PAD`` empty cells surround
    its box, and cells are only ever added inside the box.
    """

    def __init__(self, seg: FloatArray, sewn: BoolArray, resolution: int) -> None:
        self.seg, self.sewn = seg, sewn
        lo = seg.reshape(-1, 2).min(0)
        hi = seg.reshape(-1, 2).max(0)
        ext = hi - lo
        self.long_axis = int(np.argmax(ext))  # 0: x (columns), 1: y (rows)
        self.s = float(ext.max()) / (resolution - 1)
        n = np.ceil(ext / self.s - 1e-9).astype(int)
        n[self.long_axis] = resolution - 1
        n = np.maximum(n, 1)
        self.nx, self.ny = int(n[0]) + 2 * _PAD, int(n[1]) + 2 * _PAD
        self.cols = (_PAD, _PAD + int(n[0]) - 1)
        self.rows = (_PAD, _PAD + int(n[1]) - 1)
        centre = 0.5 * (lo + hi)
        self.x0 = centre[0] - 0.5 * self.nx * self.s
        self.y0 = centre[1] - 0.5 * self.ny * self.s

    def in_box(self, j: int, i: int) -> bool:
        return self.rows[0] <= j <= self.rows[1] and self.cols[0] <= i <= self.cols[1]

    def outside_distance(self, jj: npt.ArrayLike, ii: npt.ArrayLike) -> FloatArray:
        """Distance of cell centres to the outline (0 for centres inside it)."""
        jj, ii = np.atleast_1d(jj), np.atleast_1d(ii)
        pts = np.stack([self.x0 + (ii + 0.5) * self.s, self.y0 + (jj + 0.5) * self.s], axis=-1)
        return np.where(_inside(pts, self.seg), 0.0, _distances(pts, self.seg).min(1))

    def initial_cells(self) -> BoolArray:
        """Cells whose centre is inside the outline, cleaned, with both ends of the long axis."""
        jj, ii = np.meshgrid(np.arange(self.ny), np.arange(self.nx), indexing="ij")
        pts = np.stack([self.x0 + (ii + 0.5) * self.s, self.y0 + (jj + 0.5) * self.s], axis=-1)
        cells = clean_mask(_inside(pts.reshape(-1, 2), self.seg).reshape(self.ny, self.nx))
        return self._fill_ends(cells)

    def _fill_ends(self, cells: BoolArray) -> BoolArray:
        """Make the first and last line of the long axis non-empty (a narrow tip, such as a
        strap or a sleeve's corner, can miss every cell centre there): add the cells of that
        line, next to the mask, nearest to the outline."""
        cells = cells.copy()
        view = cells if self.long_axis == 1 else cells.T  # lines are rows of ``view``
        first, last = self.rows if self.long_axis == 1 else self.cols
        for line, inner in ((first, first + 1), (last, last - 1)):
            if view[line].any():
                continue
            (cand,) = np.nonzero(view[inner])
            if not len(cand):
                continue
            jj, ii = (
                (np.full_like(cand, line), cand)
                if self.long_axis == 1
                else (cand, np.full_like(cand, line))
            )
            d = self.outside_distance(jj, ii)
            for j, i in zip(
                jj[d <= d.min() + 1e-6 * self.s], ii[d <= d.min() + 1e-6 * self.s], strict=True
            ):
                _add_cell(cells, int(j), int(i))
        return cells

    def seam(self, cells: BoolArray) -> tuple[BoolArray, FloatArray]:
        """Seam vertices (ny + 1, nx + 1): boundary vertices whose nearest outline edge is sewn;
        and each vertex's margin (distance to the nearest open edge minus to the nearest sewn
        one; -inf off the boundary)."""
        count = _vertex_cell_counts(cells)
        boundary = (count > 0) & (count < 4)
        jj, ii = np.nonzero(boundary)
        pts = np.stack([self.x0 + ii * self.s, self.y0 + jj * self.s], axis=-1)
        d = _distances(pts, self.seg)
        margin = np.full(boundary.shape, -np.inf)
        margin[jj, ii] = d[:, ~self.sewn].min(1) - d[:, self.sewn].min(1)
        return margin >= 0.0, margin


def _add_cell(cells: BoolArray, j: int, i: int) -> bool:
    """Switch cell (j, i) on unless that makes two cells meet only at a corner."""
    cells[j, i] = True
    if len(_checkerboards(cells[max(j - 1, 0) : j + 2, max(i - 1, 0) : i + 2])):
        cells[j, i] = False
        return False
    return True


def _bad_edges(
    cells: BoolArray, seam: BoolArray
) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64]]:
    """Interior edges (grid edges between two cells, and the cell diagonals grid_mesh splits
    along) whose two vertices are both seam vertices: (E, 2) and (E, 2) vertex (row, col).

    The two panels would share such an edge and its triangles: it is either non-manifold or a
    triangle of shared vertices that sews nothing (a seam vertex sewn to no open fabric).
    Without bad edges every seam vertex lies in triangles with vertices of both layers.
    """
    cj, ci = np.nonzero(cells)
    flip = ((ci + cj) % 2 == 1)[:, None]  # as grid_mesh: these cells split along b-d
    p = np.where(flip, np.stack([cj, ci + 1], 1), np.stack([cj, ci], 1))
    q = np.where(flip, np.stack([cj + 1, ci], 1), np.stack([cj + 1, ci + 1], 1))
    pad = np.pad(cells, 1)
    hj, hi = np.nonzero(pad[:-1, 1:-1] & pad[1:, 1:-1])  # (j, i)-(j, i + 1), cells below/above
    vj, vi = np.nonzero(pad[1:-1, :-1] & pad[1:-1, 1:])  # (j, i)-(j + 1, i), cells left/right
    p = np.concatenate([p, np.stack([hj, hi], 1), np.stack([vj, vi], 1)])
    q = np.concatenate([q, np.stack([hj, hi + 1], 1), np.stack([vj + 1, vi], 1)])
    bad = seam[p[:, 0], p[:, 1]] & seam[q[:, 0], q[:, 1]]
    return p[bad], q[bad]


def _sew(grid: _Grid, cells: BoolArray) -> tuple[BoolArray, BoolArray]:
    """The final cells and seam: no interior edge may join two seam vertices (``_bad_edges``).

    Such edges appear on staircase seams, where a cell's diagonal joins the two concave
    corners next to a convex one. They are fixed by adding the missing cell at one of the two
    vertices (the one nearest to the outline), which makes that vertex interior. What cannot
    be fixed that way (strips one or two cells wide) is left open: the less clearly sewn of the
    two vertices leaves the seam (a pinhole in the seam).
    """
    cells = cells.copy()
    for _ in range(_FIX_PASSES):
        seam, margin = grid.seam(cells)
        p, q = _bad_edges(cells, seam)
        if not len(p):
            return cells, seam
        count = _vertex_cell_counts(cells)
        done: list[tuple[int, int]] = []
        for edge in zip(p.tolist(), q.tolist(), strict=True):
            if any(max(abs(edge[0][0] - a), abs(edge[0][1] - b)) <= 2 for a, b in done):
                continue
            cands = []
            for j, i in edge:
                if count[j, i] != 3:
                    continue
                ((a, b),) = [
                    (a, b)
                    for a, b in ((j - 1, i - 1), (j - 1, i), (j, i - 1), (j, i))
                    if not cells[a, b]
                ]
                if grid.in_box(a, b):
                    cands.append((float(grid.outside_distance(a, b)[0]), a, b))
            for _, a, b in sorted(cands):
                if _add_cell(cells, a, b):
                    done.append((a, b))
                    break
        if not done:
            break
    seam, margin = grid.seam(cells)
    while True:
        p, q = _bad_edges(cells, seam)
        if not len(p):
            return cells, seam
        keep_p = margin[p[:, 0], p[:, 1]] > margin[q[:, 0], q[:, 1]]
        drop = np.where(keep_p[:, None], q, p)
        seam[drop[:, 0], drop[:, 1]] = False


def _garment(
    name: str,
    seg: FloatArray,
    sewn: BoolArray,
    resolution: int,
    area: float,
    areal_density: float,
    color: tuple[int, int, int],
) -> ClothAsset:
    """Rasterise an outline, sew it, scale it to ``area`` (one layer) and build the asset."""
    grid = _Grid(seg, sewn, resolution)
    cells, seam = _sew(grid, grid.initial_cells())
    rows, cols = np.flatnonzero(cells.any(1)), np.flatnonzero(cells.any(0))
    r0, r1, c0, c1 = int(rows[0]), int(rows[-1]), int(cols[0]), int(cols[-1])
    if (r0 + c0) % 2:
        c0 -= 1  # keep the working grid's checkerboard of cell diagonals (an empty column)
    sub = cells[r0 : r1 + 1, c0 : c1 + 1]
    spacing = grid.s * math.sqrt(area / (sub.sum() * grid.s**2))
    mesh = grid_mesh(sub, spacing, seam[r0 : r1 + 2, c0 : c1 + 2], GARMENT_THICKNESS)
    mesh = _recentre(mesh)
    return ClothAsset(name=name, mesh=mesh, areal_density=areal_density, color=color)


def _recentre(mesh: ClothMesh) -> ClothMesh:
    """The same mesh with its pattern's bounding box centred on the origin."""
    shift = 0.5 * (mesh.pattern.min(0) + mesh.pattern.max(0))
    rest = mesh.rest.copy()
    rest[:, :2] -= shift
    return replace(mesh, pattern=mesh.pattern - shift, rest=rest)


def _arc(
    cx: float, cy: float, ax: float, ay: float, start: float, stop: float, n: int = 10
) -> list[tuple[float, float]]:
    """Points (cx + ax cos t, cy + ay sin t) for t from start to stop (both included)."""
    t = np.linspace(start, stop, n + 1)
    xs, ys = cx + ax * np.cos(t), cy + ay * np.sin(t)
    return [(float(x), float(y)) for x, y in zip(xs, ys, strict=True)]


def _sleeve(
    shoulder: tuple[float, float],
    side_x: float,
    theta: float,
    length: float,
    cuff: float,
    taper: float,
) -> tuple[tuple[float, float], tuple[float, float], tuple[float, float]]:
    """Armpit, cuff bottom and cuff top of a sleeve leaving ``shoulder`` at ``theta`` down.

    The sleeve's top edge runs ``length`` from the shoulder point, the cuff is ``cuff`` wide
    and square to the top edge, and the underside, ``taper`` less steep than the top, runs back
    to the armpit on the trunk's side (x = side_x).
    """
    sx, sy = shoulder
    top = (sx + length * math.cos(theta), sy - length * math.sin(theta))
    bottom = (top[0] - cuff * math.sin(theta), top[1] - cuff * math.cos(theta))
    under = theta - taper
    armpit_y = bottom[1] + (bottom[0] - side_x) * math.tan(under)
    return (side_x, min(armpit_y, sy - 1.1 * cuff)), bottom, top


def _target_area(rng: np.random.Generator, nominal: float) -> float:
    return nominal * rng.uniform(1.0 - SIZE_SPREAD, 1.0 + SIZE_SPREAD)


def _fabric(
    rng: np.random.Generator, areal_density: float | None, color: Sequence[int] | None
) -> tuple[float, tuple[int, int, int]]:
    """The seed's density and colour (always drawn, so the shape never depends on overrides)."""
    rho = float(rng.uniform(*DENSITY_RANGE))
    rgb = random_color(rng)
    if areal_density is not None:
        rho = _check_interval("areal_density", areal_density, 0.0, 5.0, " kg/m^2")
    if color is not None:
        rgb = _check_color(color)
    return rho, rgb


def tshirt_outline(rng: np.random.Generator) -> tuple[FloatArray, BoolArray]:
    """A random T-shirt silhouette (unscaled, metres): segments and sewn flags.

    Trunk (half width 0.23-0.29, 0.62-0.76 long), shoulders dropping 2-5 cm from the neck,
    short sleeves 10-30 degrees below horizontal whose undersides stick out 6-16 cm, a round
    neck notch 15-22 cm wide, 5-10 cm deep. Sewn: sides (hem to armpit), sleeve undersides,
    sleeve tops and shoulders. Open: hem, cuffs, neck.
    """
    w = rng.uniform(0.23, 0.29)
    length = rng.uniform(0.62, 0.76)
    drop = rng.uniform(0.02, 0.05)
    ws = w - rng.uniform(0.0, 0.03)
    nw, nd = rng.uniform(0.075, 0.11), rng.uniform(0.05, 0.10)
    theta = math.radians(rng.uniform(10.0, 30.0))
    under, cw = rng.uniform(0.06, 0.16), rng.uniform(0.13, 0.18)
    taper = math.radians(rng.uniform(3.0, 12.0))
    # The top edge is as long as it takes for the underside to stick out ``under``.
    sl = (w - ws + cw * math.sin(theta) + under) / math.cos(theta)
    shoulder = (ws, length - drop)
    armpit, cuff_lo, cuff_hi = _sleeve(shoulder, w, theta, sl, cw, taper)
    neck = _arc(0.0, length, nw, nd, 0.0, -0.5 * math.pi)
    points = [(0.0, 0.0), (w, 0.0), armpit, cuff_lo, cuff_hi, shoulder, *neck]
    sewn = [False, True, True, False, True, True] + [False] * (len(neck) - 1)
    return _outline(points, sewn)


def dress_outline(rng: np.random.Generator) -> tuple[FloatArray, BoolArray]:
    """A random dress silhouette (unscaled, metres): segments and sewn flags.

    A fitted bodice (armpit to waist, narrowing) widening into an A-line skirt to a straight
    hem; either shoulder straps (60%) with scooped arm holes, or short sleeves (40%). Round or
    deep scoop neck. Sewn: the side seams (hem to armpit), the strap tops (or sleeve tops,
    shoulders and undersides). Open: hem, neck, arm holes (or cuffs).
    """
    length = rng.uniform(0.90, 1.05)
    hw = rng.uniform(0.32, 0.46)
    nw, nd = rng.uniform(0.07, 0.11), rng.uniform(0.08, 0.18)
    sleeves = bool(rng.uniform() < 0.4)
    strap = rng.uniform(0.04, 0.07)
    gap = rng.uniform(0.06, 0.10)
    bust = rng.uniform(0.19, 0.23)
    hole = rng.uniform(0.17, 0.23)
    bodice = rng.uniform(0.14, 0.22)
    waist_k = rng.uniform(0.72, 0.86)
    drop, theta = rng.uniform(0.02, 0.04), math.radians(rng.uniform(15.0, 35.0))
    sl, cw = rng.uniform(0.06, 0.14), rng.uniform(0.11, 0.15)
    taper = math.radians(rng.uniform(3.0, 12.0))
    neck = _arc(0.0, length, nw, nd, 0.0, -0.5 * math.pi)
    if sleeves:
        ws = bust - 0.01
        sl = max(sl, (bust - ws + cw * math.sin(theta) + 0.03) / math.cos(theta))
        shoulder = (ws, length - drop)
        armpit, cuff_lo, cuff_hi = _sleeve(shoulder, bust, theta, sl, cw, taper)
        top = [armpit, cuff_lo, cuff_hi, shoulder, (nw, length)]
        top_sewn = [True, False, True, True]
    else:
        bust = nw + strap + gap
        armpit = (bust, length - hole)
        # The arm hole: a quarter ellipse from the armpit up to the strap's outer top corner.
        hole_arc = _arc(bust, length, gap, hole, -0.5 * math.pi, -math.pi)
        top = [*hole_arc, (nw, length)]
        top_sewn = [False] * (len(hole_arc) - 1) + [True]
    waist = (bust * waist_k, armpit[1] - bodice)
    points = [(0.0, 0.0), (hw, 0.0), waist, *top, *neck[1:]]
    sewn = [False, True, True, *top_sewn] + [False] * (len(neck) - 1)
    return _outline(points, sewn)


# ------------------------------------------------------------------------------ public API
def random_color(rng: np.random.Generator) -> tuple[int, int, int]:
    """A saturated, not too dark fabric colour: HSV with H ~ U(0, 1), S ~ U(0.5, 0.9), V ~ U(0.6,
    0.95)."""
    h, s, v = rng.uniform(0.0, 1.0), rng.uniform(0.5, 0.9), rng.uniform(0.6, 0.95)
    r, g, b = colorsys.hsv_to_rgb(h, s, v)
    return (round(255 * r), round(255 * g), round(255 * b))


def tshirt(
    seed: int,
    resolution: int = DEFAULT_RESOLUTION,
    areal_density: float | None = None,
    color: Sequence[int] | None = None,
) -> ClothAsset:
    """A random short-sleeved T-shirt: two sewn layers, flat area ~0.41 m^2 (+-15%).

    ``resolution`` particles span the longest extent (usually sleeve to sleeve). Density
    (U(0.10, 0.30) kg/m^2) and colour come from the seed unless given.
    """
    rng = np.random.default_rng(_check_seed(seed))
    res = _check_resolution(resolution)
    seg, sewn = tshirt_outline(rng)
    area = _target_area(rng, TSHIRT_AREA)
    rho, rgb = _fabric(rng, areal_density, color)
    return _garment("tshirt", seg, sewn, res, area, rho, rgb)


def dress(
    seed: int,
    resolution: int = DEFAULT_RESOLUTION,
    areal_density: float | None = None,
    color: Sequence[int] | None = None,
) -> ClothAsset:
    """A random A-line dress: two sewn layers, flat area ~0.55 m^2 (+-15%).

    ``resolution`` particles span the longest extent (usually the length, top to hem).
    Density (U(0.10, 0.30) kg/m^2) and colour come from the seed unless given.
    """
    rng = np.random.default_rng(_check_seed(seed))
    res = _check_resolution(resolution)
    seg, sewn = dress_outline(rng)
    area = _target_area(rng, DRESS_AREA)
    rho, rgb = _fabric(rng, areal_density, color)
    return _garment("dress", seg, sewn, res, area, rho, rgb)


def make_asset(
    kind: str, seed: int, resolution: int = DEFAULT_RESOLUTION, **kwargs: Any
) -> ClothAsset:
    """The asset of a kind: 'rect' (needs ``width`` and ``height``; the seed is unused),
    'tshirt' or 'dress'; other keyword arguments go to the builder."""
    if kind == "rect":
        missing = [k for k in ("width", "height") if k not in kwargs]
        if missing:
            raise ValueError(
                f"kind = 'rect' needs {' and '.join(missing)}: expected e.g. "
                f"make_asset('rect', seed, width=0.6, height=0.4)"
            )
        return rectangle(resolution=resolution, **kwargs)
    if kind == "tshirt":
        return tshirt(seed, resolution, **kwargs)
    if kind == "dress":
        return dress(seed, resolution, **kwargs)
    raise ValueError(f"kind = {kind!r}: expected one of {', '.join(KINDS)}")

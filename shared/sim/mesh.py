"""Cloth meshes: particles, triangles and the three constraint families.

Usage::

    mesh = grid_mesh(np.ones((39, 39), bool), spacing=0.023)       # a 40 x 40 particle sheet
    mesh = ClothMesh.from_triangles(vertices, triangles)           # any triangle mesh

A mesh lives in its *pattern* frame: the fabric laid flat, centred on the origin, on the table.
``pattern`` (N, 2) are the flat 2D coordinates that define every rest length; ``rest`` (N, 3)
places the particles in 3D (two-layer garments stack their back layer under the front one, the
seams sharing particles). Garments are two grid panels sewn together by shared seam particles.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from shared.validation import check_finite

FRONT, BACK, SEAM = 0, 1, 2


@dataclass(frozen=True, eq=False)
class ClothMesh:
    """A triangle mesh of cloth particles with its constraint families (all indices int32)."""

    pattern: npt.NDArray[np.float64]
    """(N, 2) flat pattern coordinates in m; rest lengths are pattern distances."""
    rest: npt.NDArray[np.float64]
    """(N, 3) particle positions of the flat cloth lying on the table's plane (z >= 0)."""
    triangles: npt.NDArray[np.int32]
    """(T, 3) vertex indices, counter-clockwise seen from the outside of the garment."""
    stretch: npt.NDArray[np.int32]
    """(S, 2) particle pairs along mesh edges (grid rows and columns)."""
    shear: npt.NDArray[np.int32]
    """(H, 2) particle pairs across cell diagonals (empty for general meshes)."""
    bend: npt.NDArray[np.int32]
    """(B, 2) skip-one pairs (or opposite vertices across an edge, for general meshes)."""
    layer: npt.NDArray[np.int8]
    """(N,) FRONT (also single-layer cloth), BACK, or SEAM (shared by both layers)."""
    spacing: float
    """Typical particle spacing in m (the grid step)."""
    flat_area: float = field(init=False)
    """Top-down area of the fully unfolded cloth in m^2 (one layer of a garment)."""

    def __post_init__(self) -> None:
        n = self.pattern.shape[0] if self.pattern.ndim == 2 else -1
        if self.pattern.ndim != 2 or self.pattern.shape[1] != 2 or n < 3:
            raise ValueError(f"mesh.pattern has shape {self.pattern.shape}: expected (N >= 3, 2)")
        if self.rest.shape != (n, 3):
            raise ValueError(f"mesh.rest has shape {self.rest.shape}: expected ({n}, 3)")
        check_finite("mesh.pattern", self.pattern)
        check_finite("mesh.rest", self.rest)
        if self.triangles.ndim != 2 or self.triangles.shape[1] != 3 or len(self.triangles) < 1:
            raise ValueError(
                f"mesh.triangles has shape {self.triangles.shape}: expected (T >= 1, 3)"
            )
        for name in ("triangles", "stretch", "shear", "bend"):
            idx = getattr(self, name)
            if idx.size and (idx.min() < 0 or idx.max() >= n):
                bad = int(idx.min()) if idx.min() < 0 else int(idx.max())
                raise ValueError(
                    f"mesh.{name} refers to particle {bad}: expected indices in [0, {n})"
                )
        t = self.triangles
        if np.any((t[:, 0] == t[:, 1]) | (t[:, 1] == t[:, 2]) | (t[:, 0] == t[:, 2])):
            k = int(np.argmax((t[:, 0] == t[:, 1]) | (t[:, 1] == t[:, 2]) | (t[:, 0] == t[:, 2])))
            raise ValueError(f"mesh.triangles[{k}] = {t[k].tolist()}: a triangle repeats a vertex")
        areas = self.pattern_triangle_areas()
        tiny = 1e-6 * self.spacing**2
        if np.any(areas <= tiny):
            k = int(np.argmin(areas))
            raise ValueError(
                f"mesh.triangles[{k}] = {t[k].tolist()} has area {areas[k]:.3g} m^2: expected a "
                f"non-degenerate triangle (area > {tiny:.3g} m^2)"
            )
        for name in ("stretch", "shear", "bend"):
            pairs = getattr(self, name)
            if pairs.size:
                d = self.rest_lengths(pairs)
                if np.any(d <= 1e-9):
                    k = int(np.argmin(d))
                    raise ValueError(
                        f"mesh.{name}[{k}] = {pairs[k].tolist()} has rest length {d[k]:.3g} m: "
                        f"expected > 0"
                    )
        if not (self.spacing > 0 and np.isfinite(self.spacing)):
            raise ValueError(f"mesh.spacing = {self.spacing}: expected a positive length")
        object.__setattr__(self, "flat_area", float(areas[self.front_triangles()].sum()))

    @property
    def num_particles(self) -> int:
        return int(self.pattern.shape[0])

    def rest_lengths(self, pairs: npt.NDArray[np.int32]) -> npt.NDArray[np.float64]:
        """Pattern distances of (K, 2) particle pairs."""
        return np.linalg.norm(self.pattern[pairs[:, 0]] - self.pattern[pairs[:, 1]], axis=1)

    def pattern_triangle_areas(self) -> npt.NDArray[np.float64]:
        p = self.pattern[self.triangles]
        e1, e2 = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]
        return 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])

    def front_triangles(self) -> npt.NDArray[np.bool_]:
        """Triangles of the front layer (every triangle of a single-layer cloth)."""
        return ~np.any(self.layer[self.triangles] == BACK, axis=1)

    def lumped_masses(self, areal_density: float) -> npt.NDArray[np.float64]:
        """(N,) particle masses in kg: a third of each adjacent triangle's fabric."""
        m = np.zeros(self.num_particles)
        share = self.pattern_triangle_areas() * areal_density / 3.0
        for k in range(3):
            np.add.at(m, self.triangles[:, k], share)
        if np.any(m <= 0):
            i = int(np.argmin(m))
            raise ValueError(f"mesh particle {i} belongs to no triangle: every particle needs mass")
        return m

    def neighbours(self) -> tuple[npt.NDArray[np.int32], npt.NDArray[np.int32]]:
        """CSR (offsets (N+1,), indices) of each particle's stretch and shear neighbours."""
        pairs = np.concatenate([self.stretch, self.shear]) if self.shear.size else self.stretch
        both = np.concatenate([pairs, pairs[:, ::-1]])
        order = np.lexsort((both[:, 1], both[:, 0]))
        both = both[order]
        counts = np.bincount(both[:, 0], minlength=self.num_particles)
        offsets = np.zeros(self.num_particles + 1, dtype=np.int32)
        np.cumsum(counts, out=offsets[1:])
        return offsets, both[:, 1].astype(np.int32)

    def particle_exclusions(self) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64]]:
        """CSR (offsets (N+1,), sorted indices) of the particles that never collide with each
        particle in the particle contact model: those at most two stretch/shear edges away
        (they touch it through the sheet; at a seam, the front and back particles beside a
        shared seam particle)."""
        off, idx = self.neighbours()
        off = off.astype(np.int64)
        idx = idx.astype(np.int64)
        n = self.num_particles
        deg = np.diff(off)
        src = np.repeat(np.arange(n), deg)  # one-hop edges (src, idx)
        # Two hops: every edge (i, j) expanded by j's neighbours.
        reps = deg[idx]
        i2 = np.repeat(src, reps)
        starts = np.repeat(off[idx], reps)
        within = np.arange(len(i2)) - np.repeat(np.cumsum(reps) - reps, reps)
        k2 = idx[starts + within]
        a = np.concatenate([src, i2])
        b = np.concatenate([idx, k2])
        keep = a != b
        key = np.unique(a[keep] * n + b[keep])
        a, b = key // n, key % n
        offsets = np.zeros(n + 1, np.int64)
        np.cumsum(np.bincount(a, minlength=n), out=offsets[1:])
        return offsets, b.astype(np.int64)

    def collision_exclusions(self) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64]]:
        """CSR (offsets (T+1,), indices) of the particles that never collide with each triangle:
        its vertices and their stretch and shear neighbours (they touch it through the sheet)."""
        off, idx = self.neighbours()
        groups = []
        for tri in self.triangles:
            groups.append(
                np.unique(np.concatenate([tri] + [idx[off[q] : off[q + 1]] for q in tri]))
            )
        counts = np.array([len(g) for g in groups], dtype=np.int64)
        offsets = np.zeros(len(groups) + 1, dtype=np.int64)
        np.cumsum(counts, out=offsets[1:])
        return offsets, np.concatenate(groups).astype(np.int64)

    @classmethod
    def from_triangles(
        cls,
        vertices: npt.ArrayLike,
        triangles: npt.ArrayLike,
        spacing: float | None = None,
    ) -> ClothMesh:
        """A single-layer cloth from any flat triangle mesh ((N, 2) or (N, 3) with z = 0).

        Stretch constraints on every edge; bend constraints between the two vertices opposite
        each interior edge. Raises ValueError on NaN vertices, bad indices or degenerate
        triangles, naming the offending entry.
        """
        v = np.asarray(vertices, dtype=np.float64)
        t = np.asarray(triangles)
        if v.ndim != 2 or v.shape[1] not in (2, 3):
            raise ValueError(f"vertices has shape {v.shape}: expected (N, 2) or (N, 3)")
        if t.ndim != 2 or t.shape[1] != 3 or not np.issubdtype(t.dtype, np.integer):
            raise ValueError(
                f"triangles has shape {t.shape} and dtype {t.dtype}: expected (T, 3) ints"
            )
        check_finite("vertices", v)
        if t.size and (t.min() < 0 or t.max() >= len(v)):
            bad = int(t.min()) if t.min() < 0 else int(t.max())
            raise ValueError(
                f"triangles refers to particle {bad}: expected indices in [0, {len(v)})"
            )
        t = t.astype(np.int32)
        pattern = v[:, :2].copy()
        rest = np.zeros((len(v), 3))
        rest[:, :2] = pattern
        edges: dict[tuple[int, int], list[int]] = {}
        for tri in t.tolist():
            for a, b, c in (
                (tri[0], tri[1], tri[2]),
                (tri[1], tri[2], tri[0]),
                (tri[2], tri[0], tri[1]),
            ):
                edges.setdefault((min(a, b), max(a, b)), []).append(c)
        stretch = np.array(sorted(edges), dtype=np.int32).reshape(-1, 2)
        bend = np.array(
            [(o[0], o[1]) for o in edges.values() if len(o) == 2 and o[0] != o[1]], dtype=np.int32
        ).reshape(-1, 2)
        if spacing is None:
            lengths = np.linalg.norm(pattern[stretch[:, 0]] - pattern[stretch[:, 1]], axis=1)
            spacing = float(np.median(lengths)) if len(lengths) else 0.0
        return cls(
            pattern=pattern,
            rest=rest,
            triangles=t,
            stretch=stretch,
            shear=np.zeros((0, 2), np.int32),
            bend=bend,
            layer=np.zeros(len(v), np.int8),
            spacing=spacing,
        )


def grid_mesh(
    cells: npt.NDArray[np.bool_],
    spacing: float,
    seam: npt.NDArray[np.bool_] | None = None,
    thickness: float = 0.0,
) -> ClothMesh:
    """A cloth made of the grid cells where ``cells`` (ny, nx) is True.

    Single layer when ``seam`` is None. Otherwise two panels of the same outline (front on top,
    back below, ``thickness`` apart) whose vertices where ``seam`` (ny + 1, nx + 1) is True are
    shared: the panels are sewn there and open everywhere else. Row j of the grid lies at
    pattern y = (j - ny / 2) * spacing, column i at x = (i - nx / 2) * spacing.
    """
    cells = np.asarray(cells, dtype=bool)
    if cells.ndim != 2 or cells.sum() < 1:
        raise ValueError(
            f"cells has shape {cells.shape} with {int(cells.sum())} cells: "
            f"expected a 2D mask with cells"
        )
    ny, nx = cells.shape
    used = np.zeros((ny + 1, nx + 1), bool)
    used[:-1, :-1] |= cells
    used[1:, :-1] |= cells
    used[:-1, 1:] |= cells
    used[1:, 1:] |= cells
    layers = 1 if seam is None else 2
    if seam is not None:
        seam = np.asarray(seam, dtype=bool) & used
    jj, ii = np.meshgrid(np.arange(ny + 1), np.arange(nx + 1), indexing="ij")
    xy = np.stack([(ii - nx / 2.0) * spacing, (jj - ny / 2.0) * spacing], axis=-1)

    index = np.full((layers, ny + 1, nx + 1), -1, np.int64)
    pattern_rows: list[npt.NDArray[np.float64]] = []
    z_rows: list[npt.NDArray[np.float64]] = []
    layer_rows: list[npt.NDArray[np.int8]] = []
    count = 0
    for lay in range(layers):
        take = used.copy()
        if lay == 1:
            take &= ~seam  # seam vertices already exist in the front layer
        n = int(take.sum())
        index[lay][take] = np.arange(count, count + n)
        count += n
        pattern_rows.append(xy[take])
        if layers == 1:
            z_rows.append(np.zeros(n))
            layer_rows.append(np.full(n, FRONT, np.int8))
        elif lay == 0:
            on_seam = seam[take]
            z_rows.append(np.where(on_seam, 0.5 * thickness, thickness))
            layer_rows.append(np.where(on_seam, SEAM, FRONT).astype(np.int8))
        else:
            z_rows.append(np.zeros(n))
            layer_rows.append(np.full(n, BACK, np.int8))
    if layers == 2:
        index[1][seam] = index[0][seam]
    pattern = np.concatenate(pattern_rows)
    rest = np.concatenate([pattern, np.concatenate(z_rows)[:, None]], axis=1)

    is_seam = np.concatenate(layer_rows) == SEAM
    tris: list[npt.NDArray[np.int64]] = []
    stretch: list[npt.NDArray[np.int64]] = []
    shear: list[npt.NDArray[np.int64]] = []
    bend: list[npt.NDArray[np.int64]] = []
    cj, ci = np.nonzero(cells)
    # Edges that belong to at least one cell.
    h_edge = np.zeros((ny + 1, nx), bool)
    h_edge[:-1] |= cells
    h_edge[1:] |= cells
    v_edge = np.zeros((ny, nx + 1), bool)
    v_edge[:, :-1] |= cells
    v_edge[:, 1:] |= cells
    for lay in range(layers):
        idx = index[lay]
        a, b = idx[cj, ci], idx[cj, ci + 1]
        c, d = idx[cj + 1, ci + 1], idx[cj + 1, ci]
        # Alternate the split diagonal in a checkerboard so the sheet has no handedness.
        flip = (ci + cj) % 2 == 1
        t1 = np.where(flip[:, None], np.stack([a, b, d], 1), np.stack([a, b, c], 1))
        t2 = np.where(flip[:, None], np.stack([b, c, d], 1), np.stack([a, c, d], 1))
        t = np.concatenate([t1, t2])
        if lay == 1:
            t = t[:, ::-1]  # the back panel's outside faces down
            t = t[~np.all(is_seam[t], axis=1)]  # would duplicate a front triangle
        tris.append(t)
        shear.append(np.stack([a, c], 1))
        shear.append(np.stack([b, d], 1))
        hj, hi = np.nonzero(h_edge)
        stretch.append(np.stack([idx[hj, hi], idx[hj, hi + 1]], 1))
        vj, vi = np.nonzero(v_edge)
        stretch.append(np.stack([idx[vj, vi], idx[vj + 1, vi]], 1))
        bj, bi = np.nonzero(h_edge[:, :-1] & h_edge[:, 1:])
        bend.append(np.stack([idx[bj, bi], idx[bj, bi + 2]], 1))
        bj, bi = np.nonzero(v_edge[:-1, :] & v_edge[1:, :])
        bend.append(np.stack([idx[bj, bi], idx[bj + 2, bi]], 1))

    def unique_pairs(parts: list[npt.NDArray[np.int64]]) -> npt.NDArray[np.int32]:
        p = np.concatenate(parts)
        p = np.sort(p, axis=1)
        p = np.unique(p, axis=0)
        return p[p[:, 0] != p[:, 1]].astype(np.int32)

    return ClothMesh(
        pattern=pattern,
        rest=rest,
        triangles=np.concatenate(tris).astype(np.int32),
        stretch=unique_pairs(stretch),
        shear=unique_pairs(shear),
        bend=unique_pairs(bend),
        layer=np.concatenate(layer_rows),
        spacing=float(spacing),
    )

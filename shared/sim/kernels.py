"""Compiled (numba) kernels of the cloth-and-air simulator. Called through ``ClothSim``.

One frame of one cloth runs on one thread: ``step_batch`` hands whole cloths to threads with
``prange``, so a batch is as deterministic as a single cloth and a cloth's trajectory does not
depend on what else is in its batch. Everything is float64 and lives in flat arrays; cloth ``c``
owns particles ``p_range[c, 0]:p_range[c, 1]``, constraints ``k_range[c]`` and triangles
``t_range[c]``.

Per frame: blower motion and the air stream (one swept pass per frame against the cloth's
triangles, giving per-vertex forces held for the frame), then ``substeps`` XPBD substeps:
gripper interpolation, explicit forces (gravity, air, user forces, drag through still air),
one Gauss-Seidel pass over the distance constraints, self-collision against a Verlet candidate
list (rebuilt when a particle has moved its allowance, half the margin, or in the particle
model more for the fastest few, see ``_allowances``): particle-triangle pairs with their sides
(``IP_SELF_COLLISION`` 1) or particle-particle pairs (2, FleX's model), table contact with
Coulomb friction, velocity update.
"""

from __future__ import annotations

import math
from collections import namedtuple

import numba as nb
import numpy as np
from llvmlite import ir
from numba.core import cgutils
from numba.core import types as nbtypes
from numba.extending import intrinsic

# Indices into the float parameter vector ``fp`` of step_batch.
FP_DT, FP_GRAVITY, FP_DAMPING, FP_DRAG, FP_FRICTION, FP_SELF_FRICTION = 0, 1, 2, 3, 4, 5
FP_TABLE, FP_MAX_SPEED = 6, 7
FP_AIR_THRUST, FP_AIR_SPEED, FP_AIR_SIGMA, FP_AIR_LIFE, FP_AIR_RADIUS = 8, 9, 10, 11, 12
FP_AIR_E_CLOTH, FP_AIR_KEEP_T, FP_AIR_E_TABLE, FP_AIR_STEP_M, FP_AIR_STEP_RAD = 13, 14, 15, 16, 17
FP_MARGIN = 18
NUM_FP = 19
# Indices into the int parameter vector ``ip``.
IP_SUBSTEPS, IP_ITERATIONS, IP_SELF_COLLISION, IP_AIR_EMIT, IP_AIR_BOUNCES = 0, 1, 2, 3, 4
NUM_IP = 5

# Per-cloth statistics written by step_batch (``stats[c, k]``).
ST_REBUILDS, ST_PAIRS, ST_OVERFLOW, ST_AIR_ALIVE, ST_AIR_HITS = 0, 1, 2, 3, 4
ST_FRAMES, ST_BAD = 5, 6
"""ST_FRAMES: frames the last step_batch call ran for the cloth; ST_BAD: particles non-finite
or beyond MAX_EXTENT after its last frame."""
ST_PROFILE = 7
"""First of the section clocks' columns (``PROFILE_SECTIONS``, filled only when PROFILE)."""
PROFILE_SECTIONS = (
    "air",
    "drag",
    "rebuild_test",
    "broad_phase",
    "predict",
    "constraints",
    "contacts",
    "table_velocity",
)
"""The sections of a frame the section clock times (``dextairity bench profile``)."""
NUM_ST = ST_PROFILE + len(PROFILE_SECTIONS)
PROFILE = False
"""Compile-time switch of the section clock: False here (its code is folded away); the
profiling benchmark compiles a copy of this module with it True."""
# What stopped a cloth in step_batch (``status[c]``).
OK, DIVERGED, OVERFLOWED = 0, 1, 2
MAX_EXTENT = 10.0
"""A particle this far (m) from the cell's origin has been flung out by a divergence."""

State = namedtuple(
    "State",
    "active x v xp x_build w f_ext f_air f_drag tri_plane ci cj crest calpha k_range tri t_range "
    "p_range excl_off excl pexcl_off pexcl pin_g pin_off grip_from grip_to grip_start grip_goal "
    "thickness spacing pair_p pair_t pair_side n_pairs rebuild allow fp ip air_x air_v air_life "
    "air_head blower_on nozzle nozzle_target seed frame stats status overflow_seen",
)
"""Every array of a batch's state, passed to step_batch as one value (ClothSim owns them)."""

_HASH_X, _HASH_Y, _HASH_Z = 73856093, 19349663, 83492791


@intrinsic
def _rdtsc(typingctx):
    """The CPU's time-stamp counter (LLVM's readcyclecounter): ticks at a constant rate."""

    def codegen(context, builder, signature, args):
        fnty = ir.FunctionType(ir.IntType(64), [])
        fn = cgutils.get_or_insert_function(builder.module, fnty, "llvm.readcyclecounter")
        return builder.call(fn, [])

    return nbtypes.int64(), codegen


@nb.njit(cache=True)
def clock() -> int:
    """The time-stamp counter, from Python (to find its rate)."""
    return _rdtsc()


@nb.njit(cache=True, inline="always")
def _lap(stats, c, section, t):
    """Charge the ticks since ``t`` to ``section`` of cloth c; the counter now."""
    now = _rdtsc()
    stats[c, ST_PROFILE + section] += now - t
    return now


FAST = {"nsz", "arcp", "contract", "afn", "reassoc"}
"""Fast-math flags of the hot kernels: fused multiply-adds, reciprocals, reassociation; not
``nnan``/``ninf``, so NaN checks (divergence) keep working."""


@nb.njit(cache=True, inline="always")
def _hash(ix: int, iy: int, iz: int, mask: int) -> int:
    return ((ix * _HASH_X) ^ (iy * _HASH_Y) ^ (iz * _HASH_Z)) & mask


@nb.njit(cache=True)
def _splitmix(state: np.uint64) -> np.uint64:
    z = state + np.uint64(0x9E3779B97F4A7C15)
    z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return z ^ (z >> np.uint64(31))


@nb.njit(cache=True)
def _uniform(seed: np.uint64, counter: np.uint64) -> float:
    """A uniform in (0, 1) that depends only on (seed, counter): reproducible, order-free."""
    r = _splitmix(seed ^ _splitmix(counter))
    return (float(r >> np.uint64(11)) + 0.5) * (1.0 / 9007199254740992.0)


@nb.njit(cache=True)
def _pow2_at_least(n: int) -> int:
    p = 64
    while p < n:
        p *= 2
    return p


@nb.njit(cache=True, inline="always", fastmath=FAST)
def _point_triangle_dist2(p0, p1, p2, a0, a1, a2, b0, b1, b2, c0, c1, c2):
    """Squared distance from point p to triangle abc (Ericson, Real-Time Collision Detection)."""
    ab0, ab1, ab2 = b0 - a0, b1 - a1, b2 - a2
    ac0, ac1, ac2 = c0 - a0, c1 - a1, c2 - a2
    ap0, ap1, ap2 = p0 - a0, p1 - a1, p2 - a2
    d1 = ab0 * ap0 + ab1 * ap1 + ab2 * ap2
    d2 = ac0 * ap0 + ac1 * ap1 + ac2 * ap2
    if d1 <= 0.0 and d2 <= 0.0:
        return ap0 * ap0 + ap1 * ap1 + ap2 * ap2
    bp0, bp1, bp2 = p0 - b0, p1 - b1, p2 - b2
    d3 = ab0 * bp0 + ab1 * bp1 + ab2 * bp2
    d4 = ac0 * bp0 + ac1 * bp1 + ac2 * bp2
    if d3 >= 0.0 and d4 <= d3:
        return bp0 * bp0 + bp1 * bp1 + bp2 * bp2
    vc = d1 * d4 - d3 * d2
    if vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0:
        t = d1 / (d1 - d3)
        q0, q1, q2 = ap0 - t * ab0, ap1 - t * ab1, ap2 - t * ab2
        return q0 * q0 + q1 * q1 + q2 * q2
    cp0, cp1, cp2 = p0 - c0, p1 - c1, p2 - c2
    d5 = ab0 * cp0 + ab1 * cp1 + ab2 * cp2
    d6 = ac0 * cp0 + ac1 * cp1 + ac2 * cp2
    if d6 >= 0.0 and d5 <= d6:
        return cp0 * cp0 + cp1 * cp1 + cp2 * cp2
    vb = d5 * d2 - d1 * d6
    if vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0:
        t = d2 / (d2 - d6)
        q0, q1, q2 = ap0 - t * ac0, ap1 - t * ac1, ap2 - t * ac2
        return q0 * q0 + q1 * q1 + q2 * q2
    va = d3 * d6 - d5 * d4
    if va <= 0.0 and (d4 - d3) >= 0.0 and (d5 - d6) >= 0.0:
        t = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        q0 = bp0 - t * (c0 - b0)
        q1 = bp1 - t * (c1 - b1)
        q2 = bp2 - t * (c2 - b2)
        return q0 * q0 + q1 * q1 + q2 * q2
    den = 1.0 / (va + vb + vc)
    v = vb * den
    w = vc * den
    q0 = ap0 - ab0 * v - ac0 * w
    q1 = ap1 - ab1 * v - ac1 * w
    q2 = ap2 - ab2 * v - ac2 * w
    return q0 * q0 + q1 * q1 + q2 * q2


@nb.njit(cache=True)
def _tri_cells(x, a, b, d, inflate, inv):
    """Integer cell range (lo0, lo1, lo2, hi0, hi1, hi2) of a triangle's inflated box."""
    lo0 = int(math.floor((min(x[a, 0], x[b, 0], x[d, 0]) - inflate) * inv))
    lo1 = int(math.floor((min(x[a, 1], x[b, 1], x[d, 1]) - inflate) * inv))
    lo2 = int(math.floor((min(x[a, 2], x[b, 2], x[d, 2]) - inflate) * inv))
    hi0 = int(math.floor((max(x[a, 0], x[b, 0], x[d, 0]) + inflate) * inv))
    hi1 = int(math.floor((max(x[a, 1], x[b, 1], x[d, 1]) + inflate) * inv))
    hi2 = int(math.floor((max(x[a, 2], x[b, 2], x[d, 2]) + inflate) * inv))
    return lo0, lo1, lo2, hi0, hi1, hi2


@nb.njit(cache=True)
def _tri_hash(x, tri, t0, t1, inflate, cell):
    """Spatial hash of triangles t0:t1 by their boxes inflated by ``inflate``.

    Returns (start, entries, mask): the triangles in bucket h are entries[start[h]:start[h+1]].
    """
    inv = 1.0 / cell
    n_ins = 0
    for t in range(t0, t1):
        lo0, lo1, lo2, hi0, hi1, hi2 = _tri_cells(x, tri[t, 0], tri[t, 1], tri[t, 2], inflate, inv)
        n_ins += (hi0 - lo0 + 1) * (hi1 - lo1 + 1) * (hi2 - lo2 + 1)
    size = _pow2_at_least(2 * n_ins)
    mask = size - 1
    start = np.zeros(size + 1, np.int64)
    for t in range(t0, t1):
        lo0, lo1, lo2, hi0, hi1, hi2 = _tri_cells(x, tri[t, 0], tri[t, 1], tri[t, 2], inflate, inv)
        for i0 in range(lo0, hi0 + 1):
            for i1 in range(lo1, hi1 + 1):
                for i2 in range(lo2, hi2 + 1):
                    start[_hash(i0, i1, i2, mask) + 1] += 1
    for k in range(size):
        start[k + 1] += start[k]
    fill = start[:-1].copy()
    entries = np.empty(n_ins, np.int32)
    for t in range(t0, t1):
        lo0, lo1, lo2, hi0, hi1, hi2 = _tri_cells(x, tri[t, 0], tri[t, 1], tri[t, 2], inflate, inv)
        for i0 in range(lo0, hi0 + 1):
            for i1 in range(lo1, hi1 + 1):
                for i2 in range(lo2, hi2 + 1):
                    h = _hash(i0, i1, i2, mask)
                    entries[fill[h]] = t
                    fill[h] += 1
    return start, entries, mask


@nb.njit(cache=True)
def colour_order(ci, cj, k0, k1, n_particles):
    """An order of constraints k0:k1 in which consecutive constraints share no particle as
    far as possible: greedy colouring (a constraint takes the smallest colour neither of its
    particles has yet; colours beyond 63 share the last), then by colour, stable. Gauss-Seidel
    in that order has independent neighbours to overlap (measured: 14% fewer ns per
    constraint than the meshes' row order, the same convergence)."""
    used = np.zeros(n_particles, np.int64)
    colour = np.empty(k1 - k0, np.int64)
    for k in range(k0, k1):
        taken = used[ci[k]] | used[cj[k]]
        col = 0
        while col < 63 and (taken >> col) & 1:
            col += 1
        colour[k - k0] = col
        used[ci[k]] |= 1 << col
        used[cj[k]] |= 1 << col
    return k0 + np.argsort(colour, kind="mergesort")


@nb.njit(cache=True)
def _tri_grid(x, tri, t0, t1, inflate, cell):
    """Triangles t0:t1 counting-sorted into a dense grid of cells of ``cell`` (absolute cell
    coordinates floor(x / cell), as the hash uses) spanning their boxes inflated by
    ``inflate``: the triangles of cell (i0, i1, i2) are entries[start[k]:start[k + 1]] with
    k = ((i0 - lo0) * n1 + (i1 - lo1)) * n2 + (i2 - lo2), in increasing triangle order.
    Returns (start, entries, lo0, lo1, lo2, n0, n1, n2); n0 = 0 when the grid would be too
    large (a cloth spread over a huge box: then use the hash)."""
    inv = 1.0 / cell
    nt = t1 - t0
    box = np.empty((nt, 6), np.int64)  # each triangle's cell range, computed once
    lo0 = lo1 = lo2 = 1 << 40
    hi0 = hi1 = hi2 = -(1 << 40)
    n_ins = 0
    for t in range(t0, t1):
        a0, a1, a2, b0, b1, b2 = _tri_cells(x, tri[t, 0], tri[t, 1], tri[t, 2], inflate, inv)
        r = t - t0
        box[r, 0], box[r, 1], box[r, 2], box[r, 3], box[r, 4], box[r, 5] = a0, a1, a2, b0, b1, b2
        lo0, lo1, lo2 = min(lo0, a0), min(lo1, a1), min(lo2, a2)
        hi0, hi1, hi2 = max(hi0, b0), max(hi1, b1), max(hi2, b2)
        n_ins += (b0 - a0 + 1) * (b1 - a1 + 1) * (b2 - a2 + 1)
    n0, n1, n2 = hi0 - lo0 + 1, hi1 - lo1 + 1, hi2 - lo2 + 1
    if nt <= 0 or n0 * n1 * n2 > 16 * n_ins + 4096:
        return np.zeros(1, np.int64), np.zeros(0, np.int32), 0, 0, 0, 0, 0, 0
    start = np.zeros(n0 * n1 * n2 + 1, np.int64)
    for r in range(nt):
        for i0 in range(box[r, 0], box[r, 3] + 1):
            for i1 in range(box[r, 1], box[r, 4] + 1):
                k = ((i0 - lo0) * n1 + (i1 - lo1)) * n2 - lo2 + 1
                for i2 in range(box[r, 2], box[r, 5] + 1):
                    start[k + i2] += 1
    for k in range(n0 * n1 * n2):
        start[k + 1] += start[k]
    fill = start[:-1].copy()
    entries = np.empty(n_ins, np.int32)
    for r in range(nt):
        for i0 in range(box[r, 0], box[r, 3] + 1):
            for i1 in range(box[r, 1], box[r, 4] + 1):
                k = ((i0 - lo0) * n1 + (i1 - lo1)) * n2 - lo2
                for i2 in range(box[r, 2], box[r, 5] + 1):
                    entries[fill[k + i2]] = t0 + r
                    fill[k + i2] += 1
    return start, entries, lo0, lo1, lo2, n0, n1, n2


# --------------------------------------------------------------------------------------------
# Self-collision candidates: particle i near triangle t of the same cloth (not incident to i
# nor to its neighbours), with the side of t that i is on.
# --------------------------------------------------------------------------------------------
@nb.njit(cache=True, inline="always")
def _count_rebuild(c, n, overflow, n_pairs, stats):
    """A rebuilt candidate list of n pairs (``overflow`` more did not fit): its length and the
    statistics."""
    n_pairs[c] = n
    stats[c, ST_REBUILDS] += 1
    stats[c, ST_PAIRS] = n
    stats[c, ST_OVERFLOW] += overflow


@nb.njit(cache=True)
def _particle_grid(x, p0, p1, cell):
    """Particles p0:p1 counting-sorted into a dense grid of cells of ``cell`` (coarser for a
    cloth spread over a huge box) over their bounding box, z the fastest index.

    Returns (lo0, lo1, lo2, inv, g0, g1, g2, pcell, pstart, psorted, rank, sx): the box's low
    corner, 1 / the cell side, the grid's size, each particle's cell (local index), the
    particles of cell k at sorted slots pstart[k]:pstart[k + 1], the particle at each slot,
    each particle's slot (local index) and the positions in slot order (so the particles of a
    column of cells are one contiguous run of memory).
    """
    np_ = p1 - p0
    lo0 = lo1 = lo2 = 1e30
    hi0 = hi1 = hi2 = -1e30
    for i in range(p0, p1):
        lo0, hi0 = min(lo0, x[i, 0]), max(hi0, x[i, 0])
        lo1, hi1 = min(lo1, x[i, 1]), max(hi1, x[i, 1])
        lo2, hi2 = min(lo2, x[i, 2]), max(hi2, x[i, 2])
    # Bound the grid's size: a cloth spread over a huge box just gets coarser cells.
    while ((hi0 - lo0) / cell + 1) * ((hi1 - lo1) / cell + 1) * (
        (hi2 - lo2) / cell + 1
    ) > 8 * np_ + 4096:
        cell *= 1.5
    inv = 1.0 / cell
    g0 = int((hi0 - lo0) * inv) + 1
    g1 = int((hi1 - lo1) * inv) + 1
    g2 = int((hi2 - lo2) * inv) + 1
    ncell = g0 * g1 * g2
    pcell = np.empty(np_, np.int64)
    pstart = np.zeros(ncell + 1, np.int64)
    for i in range(np_):
        k = (
            min(int((x[p0 + i, 0] - lo0) * inv), g0 - 1) * g1
            + min(int((x[p0 + i, 1] - lo1) * inv), g1 - 1)
        ) * g2 + min(int((x[p0 + i, 2] - lo2) * inv), g2 - 1)
        pcell[i] = k
        pstart[k + 1] += 1
    for k in range(ncell):
        pstart[k + 1] += pstart[k]
    pfill = pstart[:-1].copy()
    psorted = np.empty(np_, np.int64)
    rank = np.empty(np_, np.int64)
    for i in range(np_):
        q = pfill[pcell[i]]
        psorted[q] = p0 + i
        rank[i] = q
        pfill[pcell[i]] += 1
    sx = np.empty((np_, 3))
    for q in range(np_):
        i = psorted[q]
        sx[q, 0], sx[q, 1], sx[q, 2] = x[i, 0], x[i, 1], x[i, 2]
    return lo0, lo1, lo2, inv, g0, g1, g2, pcell, pstart, psorted, rank, sx


@nb.njit(cache=True, fastmath=FAST)
def _rebuild_pairs(
    c, x, tri, t_range, p_range, excl_off, excl, radius, pair_p, pair_t, pair_side, n_pairs, stats
):
    """Candidate (particle, triangle) pairs closer than ``radius``.

    Particles are counting-sorted into a dense grid (cells of ``radius``) over the cloth's
    bounding box with z the fastest index, their positions copied in that order, so the
    particles of a column of cells are one contiguous run of memory. Each triangle marks its own
    vertices and their neighbours (``excl``: they touch it through the sheet) as seen, then
    reads, for every (x, y) cell under its box inflated by ``radius``, the run of cells the box
    spans in z, and keeps the particles there that are off its plane and beyond each of its
    edges' lines by less than ``radius`` (one branch for the four tests: most candidates fail
    one of them, unpredictably which) and within ``radius`` of it.
    """
    p0, p1 = p_range[c, 0], p_range[c, 1]
    t0, t1 = t_range[c, 0], t_range[c, 1]
    np_ = p1 - p0
    lo0, lo1, lo2, inv, g0, g1, g2, _pcell, pstart, psorted, rank, sx = _particle_grid(
        x, p0, p1, radius
    )
    seen = np.full(np_, -1, np.int64)  # by sorted slot
    cap = pair_p.shape[1]
    n = 0
    overflow = 0
    r2max = radius * radius
    for t in range(t0, t1):
        a, b, d = tri[t, 0], tri[t, 1], tri[t, 2]
        a0, a1, a2 = x[a, 0], x[a, 1], x[a, 2]
        b0, b1, b2 = x[b, 0], x[b, 1], x[b, 2]
        d0, d1, d2 = x[d, 0], x[d, 1], x[d, 2]
        c0lo = max(int((min(a0, b0, d0) - radius - lo0) * inv), 0)
        c1lo = max(int((min(a1, b1, d1) - radius - lo1) * inv), 0)
        c2lo = max(int((min(a2, b2, d2) - radius - lo2) * inv), 0)
        c0hi = min(int((max(a0, b0, d0) + radius - lo0) * inv), g0 - 1)
        c1hi = min(int((max(a1, b1, d1) + radius - lo1) * inv), g1 - 1)
        c2hi = min(int((max(a2, b2, d2) + radius - lo2) * inv), g2 - 1)
        if c0hi < c0lo or c1hi < c1lo or c2hi < c2lo:
            continue
        # The triangle's unit normal and its edges' in-plane outward normals (a->b, b->d,
        # d->a: edge x normal).
        e10, e11, e12 = b0 - a0, b1 - a1, b2 - a2
        e20, e21, e22 = d0 - a0, d1 - a1, d2 - a2
        n0 = e11 * e22 - e12 * e21
        n1 = e12 * e20 - e10 * e22
        n2 = e10 * e21 - e11 * e20
        ln = math.sqrt(n0 * n0 + n1 * n1 + n2 * n2)
        if ln < 1e-14:
            continue  # degenerate now: no candidates this time
        n0, n1, n2 = n0 / ln, n1 / ln, n2 / ln
        u0, u1, u2 = e11 * n2 - e12 * n1, e12 * n0 - e10 * n2, e10 * n1 - e11 * n0
        f0, f1, f2 = d0 - b0, d1 - b1, d2 - b2
        v0, v1, v2 = f1 * n2 - f2 * n1, f2 * n0 - f0 * n2, f0 * n1 - f1 * n0
        z0, z1, z2 = e22 * n1 - e21 * n2, e20 * n2 - e22 * n0, e21 * n0 - e20 * n1
        lu = math.sqrt(u0 * u0 + u1 * u1 + u2 * u2)
        lv = math.sqrt(v0 * v0 + v1 * v1 + v2 * v2)
        lz = math.sqrt(z0 * z0 + z1 * z1 + z2 * z2)
        if lu < 1e-12 or lv < 1e-12 or lz < 1e-12:
            continue
        u0, u1, u2 = u0 / lu, u1 / lu, u2 / lu
        v0, v1, v2 = v0 / lv, v1 / lv, v2 / lv
        z0, z1, z2 = z0 / lz, z1 / lz, z2 / lz
        for q in range(excl_off[t], excl_off[t + 1]):
            seen[rank[excl[q] - p0]] = t
        for k0 in range(c0lo, c0hi + 1):
            for k1 in range(c1lo, c1hi + 1):
                kb = (k0 * g1 + k1) * g2
                for q in range(pstart[kb + c2lo], pstart[kb + c2hi + 1]):
                    if seen[q] == t:
                        continue
                    xi0, xi1, xi2 = sx[q, 0], sx[q, 1], sx[q, 2]
                    r0, r1, r2 = xi0 - a0, xi1 - a1, xi2 - a2
                    s = n0 * r0 + n1 * r1 + n2 * r2
                    # Off the plane, or farther than radius beyond an edge's line: not within
                    # radius of the triangle.
                    ea = u0 * r0 + u1 * r1 + u2 * r2
                    eb = v0 * (xi0 - b0) + v1 * (xi1 - b1) + v2 * (xi2 - b2)
                    ec = z0 * r0 + z1 * r1 + z2 * r2
                    if max(abs(s), ea, eb, ec) > radius:
                        continue
                    if (
                        _point_triangle_dist2(xi0, xi1, xi2, a0, a1, a2, b0, b1, b2, d0, d1, d2)
                        > r2max
                    ):
                        continue
                    if n >= cap:
                        overflow += 1
                        continue
                    pair_p[c, n] = psorted[q]
                    pair_t[c, n] = t
                    pair_side[c, n] = 1.0 if s >= 0.0 else -1.0
                    n += 1
    _count_rebuild(c, n, overflow, n_pairs, stats)


@nb.njit(cache=True, inline="always")
def _tangential(m0, m1, m2, n0, n1, n2):
    """The part of the relative motion m across the unit normal n, and its length (for the
    contacts' Coulomb friction)."""
    mn = m0 * n0 + m1 * n1 + m2 * n2
    m0 -= mn * n0
    m1 -= mn * n1
    m2 -= mn * n2
    return m0, m1, m2, math.sqrt(m0 * m0 + m1 * m1 + m2 * m2)


@nb.njit(cache=True, fastmath=FAST)
def _solve_self_collision(c, x, xp, w, tri, thickness, mu, pair_p, pair_t, pair_side, n_pairs):
    for k in range(n_pairs[c]):
        i = pair_p[c, k]
        t = pair_t[c, k]
        a, b, d = tri[t, 0], tri[t, 1], tri[t, 2]
        e10, e11, e12 = xp[b, 0] - xp[a, 0], xp[b, 1] - xp[a, 1], xp[b, 2] - xp[a, 2]
        e20, e21, e22 = xp[d, 0] - xp[a, 0], xp[d, 1] - xp[a, 1], xp[d, 2] - xp[a, 2]
        n0 = e11 * e22 - e12 * e21
        n1 = e12 * e20 - e10 * e22
        n2 = e10 * e21 - e11 * e20
        ln = math.sqrt(n0 * n0 + n1 * n1 + n2 * n2)
        if ln < 1e-14:
            continue
        n0 /= ln
        n1 /= ln
        n2 /= ln
        r0, r1, r2 = xp[i, 0] - xp[a, 0], xp[i, 1] - xp[a, 1], xp[i, 2] - xp[a, 2]
        dist = r0 * n0 + r1 * n1 + r2 * n2
        side = pair_side[c, k]
        if side * dist >= thickness:
            continue  # clear, on its own side (the usual case): no contact, no side change
        # Barycentric coordinates of the particle's projection onto the triangle's plane.
        q0, q1, q2 = r0 - dist * n0, r1 - dist * n1, r2 - dist * n2
        d00 = e10 * e10 + e11 * e11 + e12 * e12
        d01 = e10 * e20 + e11 * e21 + e12 * e22
        d11 = e20 * e20 + e21 * e21 + e22 * e22
        d20 = q0 * e10 + q1 * e11 + q2 * e12
        d21 = q0 * e20 + q1 * e21 + q2 * e22
        den = d00 * d11 - d01 * d01
        if den <= 0.0:
            continue
        bv = (d11 * d20 - d01 * d21) / den
        bw = (d00 * d21 - d01 * d20) / den
        bu = 1.0 - bv - bw
        if bu < -0.05 or bv < -0.05 or bw < -0.05:
            # Outside the triangle's prism: no contact, and the particle may change sides.
            pair_side[c, k] = 1.0 if dist >= 0.0 else -1.0
            continue
        sd = side * dist
        # A particle found on the wrong side (sd < 0: it went through this substep) goes back
        # at most one thickness per projection. Undone in full, a dense clump's pass-through
        # (measured 20-40 mm deep) pushes it through the next layers in the same sweep: their
        # pairs turn wrong-side in turn (5 -> 12,000 per frame in 35 frames, then overflow).
        # Ordinary contacts (0 <= sd < thickness) are not affected.
        cval = max(sd - thickness, -thickness)
        wi, wa, wb, wd = w[i], w[a], w[b], w[d]
        wsum = wi + bu * bu * wa + bv * bv * wb + bw * bw * wd
        if wsum <= 0.0:
            continue
        # No vertex moves farther than the depth (or, below, the slip) being removed: the
        # linearised projection moves vertex k by w_k |b_k| / wsum of it, which stays below 1
        # whenever the particle itself can move (masses within 4x: every ordinary contact).
        # Only a contact that the movable vertices can barely reach (a held particle against
        # a triangle whose other vertices are held too, so the one free vertex has a near-zero
        # or negative weight) would move that vertex by depth / b, metres for a 0.4 mm
        # penetration, which the velocity update turns into tens of m/s; such a contact is
        # resolved over several substeps instead.
        weff = max(wsum, wi, wa * abs(bu), wb * abs(bv), wd * abs(bw))
        lam = -cval / weff
        g0, g1, g2 = side * n0 * lam, side * n1 * lam, side * n2 * lam
        xp[i, 0] += wi * g0
        xp[i, 1] += wi * g1
        xp[i, 2] += wi * g2
        xp[a, 0] -= wa * bu * g0
        xp[a, 1] -= wa * bu * g1
        xp[a, 2] -= wa * bu * g2
        xp[b, 0] -= wb * bv * g0
        xp[b, 1] -= wb * bv * g1
        xp[b, 2] -= wb * bv * g2
        xp[d, 0] -= wd * bw * g0
        xp[d, 1] -= wd * bw * g1
        xp[d, 2] -= wd * bw * g2
        if mu <= 0.0:
            continue
        # Coulomb friction on the relative tangential motion during this substep.
        m0 = (xp[i, 0] - x[i, 0]) - (
            bu * (xp[a, 0] - x[a, 0]) + bv * (xp[b, 0] - x[b, 0]) + bw * (xp[d, 0] - x[d, 0])
        )
        m1 = (xp[i, 1] - x[i, 1]) - (
            bu * (xp[a, 1] - x[a, 1]) + bv * (xp[b, 1] - x[b, 1]) + bw * (xp[d, 1] - x[d, 1])
        )
        m2 = (xp[i, 2] - x[i, 2]) - (
            bu * (xp[a, 2] - x[a, 2]) + bv * (xp[b, 2] - x[b, 2]) + bw * (xp[d, 2] - x[d, 2])
        )
        m0, m1, m2, lt = _tangential(m0, m1, m2, n0, n1, n2)
        if lt <= 1e-15:
            continue
        f = min(1.0, mu * (-cval) / lt) / weff
        xp[i, 0] -= wi * f * m0
        xp[i, 1] -= wi * f * m1
        xp[i, 2] -= wi * f * m2
        xp[a, 0] += wa * bu * f * m0
        xp[a, 1] += wa * bu * f * m1
        xp[a, 2] += wa * bu * f * m2
        xp[b, 0] += wb * bv * f * m0
        xp[b, 1] += wb * bv * f * m1
        xp[b, 2] += wb * bv * f * m2
        xp[d, 0] += wd * bw * f * m0
        xp[d, 1] += wd * bw * f * m1
        xp[d, 2] += wd * bw * f * m2


FAST_SHARE = 0.08
"""The share of a cloth's particles, the fastest relative to its mean velocity, whose
allowances may exceed half the margin (``_allowances``). Ad hoc, on a held xlarge-rect at 1
cm in the jet (the blow steps' 3,000 frames of one 5-step episode): 3.75 rebuilds a frame with
none, 2.58 with 2 %, 2.18 with 8 %, 2.34 with 15 % (docs/simulator.md, "Third round")."""
ALLOW_CAP = 3.0
"""The largest allowance, in half-margins."""


@nb.njit(cache=True)
def _allowances(v, p0, p1, a0, allow):
    """Each particle's allowance: how far (m) it may move from the centre of the slow
    particles' motions before the candidate list must be rebuilt; returns the largest.

    With one allowance for all (``a0``, half the margin) the fastest few particles (a flapping
    corner) set how often the list is rebuilt. Here the ``FAST_SHARE`` fastest relative to the
    mean velocity get allowances in proportion to their speed, so that they use theirs up
    about when the slowest of them (the share's threshold speed) uses ``a0``, up to
    ``ALLOW_CAP`` x ``a0``; the rest keep ``a0``."""
    np_ = p1 - p0
    m0 = m1 = m2 = 0.0
    for i in range(p0, p1):
        m0 += v[i, 0]
        m1 += v[i, 1]
        m2 += v[i, 2]
    m0, m1, m2 = m0 / np_, m1 / np_, m2 / np_
    u2 = np.empty(np_)
    for i in range(p0, p1):
        d0, d1, d2 = v[i, 0] - m0, v[i, 1] - m1, v[i, 2] - m2
        u2[i - p0] = d0 * d0 + d1 * d1 + d2 * d2
    k = np_ - 1 - int(FAST_SHARE * np_)
    amax = a0
    if k < 0 or k >= np_ - 1:
        allow[p0:p1] = a0
        return amax
    thr2 = np.partition(u2, k)[k]
    cap = ALLOW_CAP * a0
    for i in range(p0, p1):
        a = a0
        w2 = u2[i - p0]
        if w2 > thr2:
            a = cap if thr2 <= 0.0 else min(a0 * math.sqrt(w2 / thr2), cap)
        allow[i] = a
        amax = max(amax, a)
    return amax


@nb.njit(cache=True, inline="always")
def _cell_and_marks(q, p0, pcell, psorted, g1, g2, pexcl_off, pexcl, mark):
    """The particle at sorted slot q: its index and its cell's (x, y, z) grid coordinates, with
    its sheet neighbours (within two edges) marked as its own in ``mark``."""
    i = psorted[q]
    k = pcell[i - p0]
    for e in range(pexcl_off[i], pexcl_off[i + 1]):
        mark[pexcl[e] - p0] = i
    return i, k // (g1 * g2), (k // g2) % g1, k % g2


@nb.njit(cache=True, fastmath=FAST)
def _rebuild_pp(c, x, p_range, pexcl_off, pexcl, thick, a0, allow, amax, pair_p, pair_t):
    """Candidate particle pairs (i, j) closer than ``thick`` + their allowances (``allow``), not
    within two sheet edges.

    Particles are counting-sorted into a dense grid of cells of ``thick`` + 2 ``a0`` (z
    fastest) and their positions copied in that order. Each particle at the least allowance
    (``a0``: the slow ones) reads the 3 x 3 columns of cells around its own, three cells tall,
    and keeps the later slow particles within that distance; each faster particle reads the
    cells within ``thick`` + its allowance + ``amax`` (the largest) all round and keeps the
    particles within ``thick`` + both allowances that are slow or later fast ones.

    Returns the pairs' count and how many more did not fit.
    """
    p0, p1 = p_range[c, 0], p_range[c, 1]
    np_ = p1 - p0
    radius = thick + 2.0 * a0
    _, _, _, inv, g0, g1, g2, pcell, pstart, psorted, _, sx = _particle_grid(x, p0, p1, radius)
    cap = pair_p.shape[1]
    n = 0
    overflow = 0
    r2 = radius * radius
    mark = np.full(np_, -1, np.int64)  # mark[j - p0] == i: j is within two sheet edges of i
    # Positions by coordinate (each a contiguous run per column of cells) and a scratch list
    # of the candidates within reach: the distance pass has no branch, so it vectorises.
    sx0 = np.ascontiguousarray(sx[:, 0])
    sx1 = np.ascontiguousarray(sx[:, 1])
    sx2 = np.ascontiguousarray(sx[:, 2])
    near = np.empty(np_, np.int64)
    n_fast = 0
    for q in range(np_):
        if allow[psorted[q]] > a0:
            n_fast += 1
            continue  # its pairs come from the fast particles' pass below
        i, k0, k1, k2 = _cell_and_marks(q, p0, pcell, psorted, g1, g2, pexcl_off, pexcl, mark)
        x0, x1, x2 = sx0[q], sx1[q], sx2[q]
        # Each pair once: the later particle in sorted order. Sorted slots run through the
        # columns in order, so only the columns from this one on (and, in this one, the slots
        # after q) can hold later particles.
        for b0 in range(k0, min(k0 + 2, g0)):
            for b1 in range(max(k1 - 1, 0), min(k1 + 2, g1)):
                if b0 == k0 and b1 < k1:
                    continue
                kb = (b0 * g1 + b1) * g2
                lo = pstart[kb + max(k2 - 1, 0)]
                if b0 == k0 and b1 == k1:
                    lo = q + 1
                nn = 0
                for m in range(lo, pstart[kb + min(k2 + 1, g2 - 1) + 1]):
                    d0, d1, d2 = sx0[m] - x0, sx1[m] - x1, sx2[m] - x2
                    near[nn] = m
                    nn += d0 * d0 + d1 * d1 + d2 * d2 < r2
                for h in range(nn):
                    j = psorted[near[h]]
                    if mark[j - p0] == i or allow[j] > a0:
                        continue  # within two sheet edges of i, or fast (found by j)
                    if n >= cap:
                        overflow += 1
                        continue
                    pair_p[c, n] = i
                    pair_t[c, n] = j
                    n += 1
    if n_fast:
        for q in range(np_):
            ai = allow[psorted[q]]
            if ai <= a0:
                continue
            i, k0, k1, k2 = _cell_and_marks(q, p0, pcell, psorted, g1, g2, pexcl_off, pexcl, mark)
            x0, x1, x2 = sx0[q], sx1[q], sx2[q]
            reach = thick + ai + amax
            nc = int(reach * inv) + 1
            z_lo, z_hi = max(k2 - nc, 0), min(k2 + nc, g2 - 1)
            for b0 in range(max(k0 - nc, 0), min(k0 + nc + 1, g0)):
                for b1 in range(max(k1 - nc, 0), min(k1 + nc + 1, g1)):
                    kb = (b0 * g1 + b1) * g2
                    for m in range(pstart[kb + z_lo], pstart[kb + z_hi + 1]):
                        j = psorted[m]
                        aj = allow[j]
                        if j == i or (aj > a0 and m < q) or mark[j - p0] == i:
                            continue  # itself, a fast particle that found this pair, a neighbour
                        d0, d1, d2 = sx0[m] - x0, sx1[m] - x1, sx2[m] - x2
                        rr = thick + ai + aj
                        if d0 * d0 + d1 * d1 + d2 * d2 >= rr * rr:
                            continue
                        if n >= cap:
                            overflow += 1
                            continue
                        pair_p[c, n] = i
                        pair_t[c, n] = j
                        n += 1
    return n, overflow


@nb.njit(cache=True, fastmath=FAST)
def _solve_pp(c, x, xp, w, dist, mu, pair_p, pair_t, n_pairs):
    """Particle contact: pairs closer than ``dist`` pushed apart along their line (mass
    weighted), with Coulomb friction on their relative tangential motion this substep."""
    for k in range(n_pairs[c]):
        i = pair_p[c, k]
        j = pair_t[c, k]
        d0, d1, d2 = xp[i, 0] - xp[j, 0], xp[i, 1] - xp[j, 1], xp[i, 2] - xp[j, 2]
        l2 = d0 * d0 + d1 * d1 + d2 * d2
        if l2 >= dist * dist or l2 < 1e-24:
            continue
        wi, wj = w[i], w[j]
        ws = wi + wj
        if ws <= 0.0:
            continue
        ln = math.sqrt(l2)
        pen = dist - ln
        n0, n1, n2 = d0 / ln, d1 / ln, d2 / ln
        lam = pen / ws
        xp[i, 0] += wi * lam * n0
        xp[i, 1] += wi * lam * n1
        xp[i, 2] += wi * lam * n2
        xp[j, 0] -= wj * lam * n0
        xp[j, 1] -= wj * lam * n1
        xp[j, 2] -= wj * lam * n2
        if mu <= 0.0:
            continue
        m0 = (xp[i, 0] - x[i, 0]) - (xp[j, 0] - x[j, 0])
        m1 = (xp[i, 1] - x[i, 1]) - (xp[j, 1] - x[j, 1])
        m2 = (xp[i, 2] - x[i, 2]) - (xp[j, 2] - x[j, 2])
        m0, m1, m2, lt = _tangential(m0, m1, m2, n0, n1, n2)
        if lt <= 1e-15:
            continue
        f = min(1.0, mu * pen / lt) / ws
        xp[i, 0] -= wi * f * m0
        xp[i, 1] -= wi * f * m1
        xp[i, 2] -= wi * f * m2
        xp[j, 0] += wj * f * m0
        xp[j, 1] += wj * f * m1
        xp[j, 2] += wj * f * m2


# --------------------------------------------------------------------------------------------
# Air: particles that carry momentum, swept against the cloth's triangles and the table.
# --------------------------------------------------------------------------------------------
@nb.njit(cache=True)
def _move_blower(c, nozzle, target, step_m, step_rad):
    dx = target[c, 0] - nozzle[c, 0]
    dy = target[c, 1] - nozzle[c, 1]
    dz = target[c, 2] - nozzle[c, 2]
    dl = math.sqrt(dx * dx + dy * dy + dz * dz)
    s = 1.0 if dl <= step_m else step_m / dl
    nozzle[c, 0] += s * dx
    nozzle[c, 1] += s * dy
    nozzle[c, 2] += s * dz
    for k in range(3, 5):
        da = target[c, k] - nozzle[c, k]
        nozzle[c, k] += max(-step_rad, min(step_rad, da))


@nb.njit(cache=True, fastmath=FAST)
def _ray_triangle(o0, o1, o2, d0, d1, d2, a0, a1, a2, b0, b1, b2, c0, c1, c2):
    """Moller-Trumbore: (t, u, v) of the segment o + t d, t in [0, 1], or t = -1 for a miss."""
    e10, e11, e12 = b0 - a0, b1 - a1, b2 - a2
    e20, e21, e22 = c0 - a0, c1 - a1, c2 - a2
    p0 = d1 * e22 - d2 * e21
    p1 = d2 * e20 - d0 * e22
    p2 = d0 * e21 - d1 * e20
    det = e10 * p0 + e11 * p1 + e12 * p2
    if abs(det) < 1e-18:
        return -1.0, 0.0, 0.0
    inv = 1.0 / det
    s0, s1, s2 = o0 - a0, o1 - a1, o2 - a2
    u = (s0 * p0 + s1 * p1 + s2 * p2) * inv
    if u < 0.0 or u > 1.0:
        return -1.0, 0.0, 0.0
    q0 = s1 * e12 - s2 * e11
    q1 = s2 * e10 - s0 * e12
    q2 = s0 * e11 - s1 * e10
    v = (d0 * q0 + d1 * q1 + d2 * q2) * inv
    if v < 0.0 or u + v > 1.0:
        return -1.0, 0.0, 0.0
    t = (e20 * q0 + e21 * q1 + e22 * q2) * inv
    if t < 0.0 or t > 1.0:
        return -1.0, 0.0, 0.0
    return t, u, v


@nb.njit(cache=True, fastmath=FAST)
def _triangle_planes(x, tri, t0, t1, out):
    """Each triangle's plane at positions ``x``: its unnormalised normal (b - a) x (d - a) in
    out[t, :3] (twice its area long) and the offset n . a in out[t, 3]; computed once a frame,
    read by the air's path test and the drag of still air."""
    for t in range(t0, t1):
        a, b, d = tri[t, 0], tri[t, 1], tri[t, 2]
        e10, e11, e12 = x[b, 0] - x[a, 0], x[b, 1] - x[a, 1], x[b, 2] - x[a, 2]
        e20, e21, e22 = x[d, 0] - x[a, 0], x[d, 1] - x[a, 1], x[d, 2] - x[a, 2]
        n0 = e11 * e22 - e12 * e21
        n1 = e12 * e20 - e10 * e22
        n2 = e10 * e21 - e11 * e20
        out[t, 0], out[t, 1], out[t, 2] = n0, n1, n2
        out[t, 3] = n0 * x[a, 0] + n1 * x[a, 1] + n2 * x[a, 2]


@nb.njit(cache=True, fastmath=FAST)
def _air_frame(
    c,
    x,
    v,
    tri,
    tri_plane,
    t_range,
    f_air,
    fp,
    ip,
    spacing,
    air_x,
    air_v,
    air_life,
    air_head,
    blower_on,
    nozzle,
    seed,
    frame,
    stats,
):
    dt = fp[FP_DT]
    n_emit = ip[IP_AIR_EMIT]
    cap = air_x.shape[1]
    speed = fp[FP_AIR_SPEED]
    # Each particle carries the momentum J dt / n_emit, so the nozzle's momentum flux is J.
    m_air = fp[FP_AIR_THRUST] * dt / (n_emit * speed)
    if blower_on[c]:
        px, py, pz, yaw, pitch = (
            nozzle[c, 0],
            nozzle[c, 1],
            nozzle[c, 2],
            nozzle[c, 3],
            nozzle[c, 4],
        )
        ax0 = -math.sin(yaw) * math.cos(pitch)
        ax1 = math.cos(yaw) * math.cos(pitch)
        ax2 = math.sin(pitch)
        # Two unit vectors perpendicular to the axis.
        u0, u1, u2 = math.cos(yaw), math.sin(yaw), 0.0
        w0 = ax1 * u2 - ax2 * u1
        w1 = ax2 * u0 - ax0 * u2
        w2 = ax0 * u1 - ax1 * u0
        sig = fp[FP_AIR_SIGMA]
        rad = fp[FP_AIR_RADIUS]
        for k in range(n_emit):
            ctr = np.uint64(frame[c]) * np.uint64(4 * n_emit + 4) + np.uint64(4 * k)
            g1 = _uniform(seed[c], ctr)
            g2 = _uniform(seed[c], ctr + np.uint64(1))
            g3 = _uniform(seed[c], ctr + np.uint64(2))
            g4 = _uniform(seed[c], ctr + np.uint64(3))
            # Box-Muller: two Gaussian angles about the axis.
            rr = math.sqrt(-2.0 * math.log(g1))
            th1 = sig * rr * math.cos(2.0 * math.pi * g2)
            th2 = sig * rr * math.sin(2.0 * math.pi * g2)
            d0 = ax0 + math.tan(th1) * u0 + math.tan(th2) * w0
            d1 = ax1 + math.tan(th1) * u1 + math.tan(th2) * w1
            d2 = ax2 + math.tan(th1) * u2 + math.tan(th2) * w2
            dl = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
            rho = rad * math.sqrt(g3)
            phi = 2.0 * math.pi * g4
            slot = air_head[c]
            air_head[c] = (slot + 1) % cap
            # Emission is spread over the frame: particle k left (k + 0.5) / n_emit dt ago.
            lag = (k + 0.5) / n_emit * dt
            air_v[c, slot, 0] = speed * d0 / dl
            air_v[c, slot, 1] = speed * d1 / dl
            air_v[c, slot, 2] = speed * d2 / dl
            air_x[c, slot, 0] = (
                px + rho * (math.cos(phi) * u0 + math.sin(phi) * w0) - air_v[c, slot, 0] * lag
            )
            air_x[c, slot, 1] = (
                py + rho * (math.cos(phi) * u1 + math.sin(phi) * w1) - air_v[c, slot, 1] * lag
            )
            air_x[c, slot, 2] = (
                pz + rho * (math.cos(phi) * u2 + math.sin(phi) * w2) - air_v[c, slot, 2] * lag
            )
            air_life[c, slot] = fp[FP_AIR_LIFE]
    alive = 0
    for s in range(cap):
        if air_life[c, s] > 0.0:
            alive += 1
    stats[c, ST_AIR_ALIVE] = alive
    if alive == 0:
        return
    # Triangle hash over the cloth as it stands at the start of the frame.
    t0, t1 = t_range[c, 0], t_range[c, 1]
    cell = max(2.0 * spacing, 0.03)
    inv = 1.0 / cell
    # A dense grid of the triangles (no hash collisions to test), or the hash for a cloth
    # spread over a box too large for one.
    start, entries, g0, g1, g2, gn0, gn1, gn2 = _tri_grid(x, tri, t0, t1, 1e-6, cell)
    mask = 0
    if gn0 == 0:
        start, entries, mask = _tri_hash(x, tri, t0, t1, 1e-6, cell)
    stamp = np.full(t1 - t0, -1, np.int64)
    # Each triangle's plane (``tri_plane``, this frame's): a path whose ends lie strictly on
    # one side of it cannot hit the triangle, and most candidates are rejected by that test
    # before the full ray-triangle test.
    pl = tri_plane
    e_cloth = fp[FP_AIR_E_CLOTH]
    keep_t = fp[FP_AIR_KEEP_T]
    e_table = fp[FP_AIR_E_TABLE]
    bounces = ip[IP_AIR_BOUNCES]
    hits = 0
    query = 0
    for s in range(cap):
        if air_life[c, s] <= 0.0:
            continue
        # A new particle has flown only part of this frame (its emission lag).
        remaining = dt
        o0, o1, o2 = air_x[c, s, 0], air_x[c, s, 1], air_x[c, s, 2]
        vv0, vv1, vv2 = air_v[c, s, 0], air_v[c, s, 1], air_v[c, s, 2]
        for _bounce in range(bounces):
            if remaining <= 0.0:
                break
            d0, d1, d2 = vv0 * remaining, vv1 * remaining, vv2 * remaining
            best_t = 2.0
            best_tri = -1
            best_u = 0.0
            best_v = 0.0
            if d2 < 0.0 and o2 + d2 < 0.0:
                best_t = -o2 / d2 if o2 > 0.0 else 0.0
            seg = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
            pieces = max(1, int(math.ceil(seg / (0.5 * cell))))
            query += 1
            for pc in range(pieces):
                ta = pc / pieces
                tb = (pc + 1) / pieces
                if ta > best_t:
                    break
                lo0 = int(math.floor((o0 + min(ta * d0, tb * d0)) * inv))
                hi0 = int(math.floor((o0 + max(ta * d0, tb * d0)) * inv))
                lo1 = int(math.floor((o1 + min(ta * d1, tb * d1)) * inv))
                hi1 = int(math.floor((o1 + max(ta * d1, tb * d1)) * inv))
                lo2 = int(math.floor((o2 + min(ta * d2, tb * d2)) * inv))
                hi2 = int(math.floor((o2 + max(ta * d2, tb * d2)) * inv))
                if gn0 > 0:  # the dense grid covers cells g.. g + gn - 1 only
                    lo0, hi0 = max(lo0, g0), min(hi0, g0 + gn0 - 1)
                    lo1, hi1 = max(lo1, g1), min(hi1, g1 + gn1 - 1)
                    lo2, hi2 = max(lo2, g2), min(hi2, g2 + gn2 - 1)
                for i0 in range(lo0, hi0 + 1):
                    for i1 in range(lo1, hi1 + 1):
                        for i2 in range(lo2, hi2 + 1):
                            if gn0 > 0:
                                h = ((i0 - g0) * gn1 + (i1 - g1)) * gn2 + (i2 - g2)
                            else:
                                h = _hash(i0, i1, i2, mask)
                            for e in range(start[h], start[h + 1]):
                                t = entries[e]
                                if stamp[t - t0] == query:
                                    continue
                                stamp[t - t0] = query
                                sa = pl[t, 0] * o0 + pl[t, 1] * o1 + pl[t, 2] * o2 - pl[t, 3]
                                sb = sa + pl[t, 0] * d0 + pl[t, 1] * d1 + pl[t, 2] * d2
                                if (sa > 0.0 and sb > 0.0) or (sa < 0.0 and sb < 0.0):
                                    continue
                                a, b, d = tri[t, 0], tri[t, 1], tri[t, 2]
                                th, uu, vv = _ray_triangle(
                                    o0,
                                    o1,
                                    o2,
                                    d0,
                                    d1,
                                    d2,
                                    x[a, 0],
                                    x[a, 1],
                                    x[a, 2],
                                    x[b, 0],
                                    x[b, 1],
                                    x[b, 2],
                                    x[d, 0],
                                    x[d, 1],
                                    x[d, 2],
                                )
                                if th >= 0.0 and th < best_t:
                                    best_t, best_tri, best_u, best_v = th, t, uu, vv
            if best_t > 1.0:
                o0 += d0
                o1 += d1
                o2 += d2
                remaining = 0.0
                break
            h0, h1, h2 = o0 + best_t * d0, o1 + best_t * d1, o2 + best_t * d2
            remaining *= 1.0 - best_t
            if best_tri < 0:
                # Table: bounce with restitution e_table on the normal component.
                vv2 = -e_table * vv2
                o0, o1, o2 = h0, h1, 1e-6
                continue
            hits += 1
            a, b, d = tri[best_tri, 0], tri[best_tri, 1], tri[best_tri, 2]
            ba = 1.0 - best_u - best_v
            bb, bd = best_u, best_v
            c0 = ba * v[a, 0] + bb * v[b, 0] + bd * v[d, 0]
            c1 = ba * v[a, 1] + bb * v[b, 1] + bd * v[d, 1]
            c2 = ba * v[a, 2] + bb * v[b, 2] + bd * v[d, 2]
            e10, e11, e12 = x[b, 0] - x[a, 0], x[b, 1] - x[a, 1], x[b, 2] - x[a, 2]
            e20, e21, e22 = x[d, 0] - x[a, 0], x[d, 1] - x[a, 1], x[d, 2] - x[a, 2]
            n0 = e11 * e22 - e12 * e21
            n1 = e12 * e20 - e10 * e22
            n2 = e10 * e21 - e11 * e20
            ln = math.sqrt(n0 * n0 + n1 * n1 + n2 * n2)
            n0, n1, n2 = n0 / ln, n1 / ln, n2 / ln
            r0, r1, r2 = vv0 - c0, vv1 - c1, vv2 - c2
            rn = r0 * n0 + r1 * n1 + r2 * n2
            if rn > 0.0:
                n0, n1, n2, rn = -n0, -n1, -n2, -rn  # n faces the incoming particle
            t0v, t1v, t2v = r0 - rn * n0, r1 - rn * n1, r2 - rn * n2
            nr0 = keep_t * t0v - e_cloth * rn * n0
            nr1 = keep_t * t1v - e_cloth * rn * n1
            nr2 = keep_t * t2v - e_cloth * rn * n2
            # The momentum the particle loses is what the cloth gains, over this frame.
            j0 = m_air * (r0 - nr0) / dt
            j1 = m_air * (r1 - nr1) / dt
            j2 = m_air * (r2 - nr2) / dt
            f_air[a, 0] += ba * j0
            f_air[a, 1] += ba * j1
            f_air[a, 2] += ba * j2
            f_air[b, 0] += bb * j0
            f_air[b, 1] += bb * j1
            f_air[b, 2] += bb * j2
            f_air[d, 0] += bd * j0
            f_air[d, 1] += bd * j1
            f_air[d, 2] += bd * j2
            vv0, vv1, vv2 = nr0 + c0, nr1 + c1, nr2 + c2
            o0, o1, o2 = h0 + 1e-5 * n0, h1 + 1e-5 * n1, h2 + 1e-5 * n2
        air_x[c, s, 0], air_x[c, s, 1], air_x[c, s, 2] = o0, o1, o2
        air_v[c, s, 0], air_v[c, s, 1], air_v[c, s, 2] = vv0, vv1, vv2
        life = air_life[c, s] - dt
        if abs(o0) > 3.0 or abs(o1) > 3.0 or o2 > 3.0 or o2 < -0.01:
            life = 0.0
        air_life[c, s] = life
    stats[c, ST_AIR_HITS] = hits


# --------------------------------------------------------------------------------------------
# The cloth step.
# --------------------------------------------------------------------------------------------
@nb.njit(cache=True, fastmath=FAST)
def _step_cloth(c, s):
    """One frame of cloth c of the batch state ``s`` (see the module docstring)."""
    x, v, xp, x_build, w = s.x, s.v, s.xp, s.x_build, s.w
    f_ext, f_air, f_drag, tri_plane = s.f_ext, s.f_air, s.f_drag, s.tri_plane
    ci, cj, crest, calpha, k_range = s.ci, s.cj, s.crest, s.calpha, s.k_range
    tri, t_range, p_range = s.tri, s.t_range, s.p_range
    excl_off, excl, pexcl_off, pexcl = s.excl_off, s.excl, s.pexcl_off, s.pexcl
    pin_g, pin_off, grip_from, grip_to = s.pin_g, s.pin_off, s.grip_from, s.grip_to
    thickness, spacing = s.thickness, s.spacing
    pair_p, pair_t, pair_side, n_pairs, rebuild, allow = (
        s.pair_p,
        s.pair_t,
        s.pair_side,
        s.n_pairs,
        s.rebuild,
        s.allow,
    )
    fp, ip = s.fp, s.ip
    air_x, air_v, air_life, air_head = s.air_x, s.air_v, s.air_life, s.air_head
    blower_on, nozzle, nozzle_target = s.blower_on, s.nozzle, s.nozzle_target
    seed, frame, stats = s.seed, s.frame, s.stats
    p0, p1 = p_range[c, 0], p_range[c, 1]
    k0, k1 = k_range[c, 0], k_range[c, 1]
    t0, t1 = t_range[c, 0], t_range[c, 1]
    dt = fp[FP_DT]
    n_sub = ip[IP_SUBSTEPS]
    h = dt / n_sub
    inv_h2 = 1.0 / (h * h)
    g = fp[FP_GRAVITY]
    damp = math.exp(-fp[FP_DAMPING] * h)
    drag = 0.5 * fp[FP_DRAG]  # 0.5 rho C_d
    mu = fp[FP_FRICTION]
    mu_self = fp[FP_SELF_FRICTION]
    table = fp[FP_TABLE]
    vmax = fp[FP_MAX_SPEED]
    thick = thickness[c]
    margin = fp[FP_MARGIN] * thick
    radius = thick + margin

    tick = 0
    if PROFILE:
        tick = _rdtsc()
    _move_blower(c, nozzle, nozzle_target, fp[FP_AIR_STEP_M], fp[FP_AIR_STEP_RAD])
    _triangle_planes(x, tri, t0, t1, tri_plane)
    for i in range(p0, p1):
        f_air[i, 0] = 0.0
        f_air[i, 1] = 0.0
        f_air[i, 2] = 0.0
    _air_frame(
        c,
        x,
        v,
        tri,
        tri_plane,
        t_range,
        f_air,
        fp,
        ip,
        spacing[c],
        air_x,
        air_v,
        air_life,
        air_head,
        blower_on,
        nozzle,
        seed,
        frame,
        stats,
    )

    if PROFILE:
        tick = _lap(stats, c, 0, tick)
    # Drag of still air on each triangle's motion normal to itself, once per frame, capped so
    # that it can at most stop (never reverse) the triangle's normal motion within the frame.
    for i in range(p0, p1):
        f_drag[i, 0] = 0.0
        f_drag[i, 1] = 0.0
        f_drag[i, 2] = 0.0
    if drag > 0.0:
        for t in range(t0, t1):
            a, b, d = tri[t, 0], tri[t, 1], tri[t, 2]
            n0, n1, n2 = tri_plane[t, 0], tri_plane[t, 1], tri_plane[t, 2]
            ln = math.sqrt(n0 * n0 + n1 * n1 + n2 * n2)
            if ln < 1e-14:
                continue
            area = 0.5 * ln
            n0, n1, n2 = n0 / ln, n1 / ln, n2 / ln
            vn = (
                (v[a, 0] + v[b, 0] + v[d, 0]) * n0
                + (v[a, 1] + v[b, 1] + v[d, 1]) * n1
                + (v[a, 2] + v[b, 2] + v[d, 2]) * n2
            ) / 3.0
            f = drag * area * abs(vn) * vn / 3.0
            for q in (a, b, d):
                if w[q] > 0.0:
                    # A vertex shares ~6 triangles: each may remove a sixth of its speed.
                    fq = -min(abs(f), abs(vn) / (6.0 * w[q] * dt))
                    fq = fq if f > 0.0 else -fq
                    f_drag[q, 0] += fq * n0
                    f_drag[q, 1] += fq * n1
                    f_drag[q, 2] += fq * n2

    # The frame's total external force per particle (f_drag holds it from here on), and the
    # speed limit squared: the substeps read one array and take a square root only to clamp.
    for i in range(p0, p1):
        f_drag[i, 0] = f_ext[i, 0] + f_air[i, 0] + f_drag[i, 0]
        f_drag[i, 1] = f_ext[i, 1] + f_air[i, 1] + f_drag[i, 1]
        f_drag[i, 2] = f_ext[i, 2] + f_air[i, 2] + f_drag[i, 2]
    vmax2 = vmax * vmax
    hg = h * g
    # The box of all particles' motions since the candidate list was built (see the rebuild
    # test below): computed by the velocity pass of the previous substep (or here, first).
    lo0 = lo1 = lo2 = 1e30
    hi0 = hi1 = hi2 = -1e30
    # Only the particles at the least allowance (half the margin) count (the fast few, with
    # wider allowances, would pull the centre their way and use up the slow ones').
    a_slow = 0.5 * margin
    if ip[IP_SELF_COLLISION] and not rebuild[c]:
        for i in range(p0, p1):
            if allow[i] > a_slow:
                continue
            dx0 = x[i, 0] - x_build[i, 0]
            dx1 = x[i, 1] - x_build[i, 1]
            dx2 = x[i, 2] - x_build[i, 2]
            lo0, hi0 = min(lo0, dx0), max(hi0, dx0)
            lo1, hi1 = min(lo1, dx1), max(hi1, dx1)
            lo2, hi2 = min(lo2, dx2), max(hi2, dx2)

    if PROFILE:
        tick = _lap(stats, c, 1, tick)
    for sub in range(n_sub):
        alpha = (sub + 1.0) / n_sub
        if ip[IP_SELF_COLLISION]:
            if not rebuild[c]:
                # The candidate list depends only on relative positions: rebuild once some
                # particle's motion since the build is its allowance away from the centre of
                # the box of the slow particles' motions. Every pair closer than the contact
                # distance plus both allowances is in the list, so no pair left out can have
                # closed to contact while each particle is within its allowance of one common
                # centre. The box's centre, not the mean motion: when one edge flutters and the
                # rest is still, it halves the largest deviation.
                m0, m1, m2 = 0.5 * (lo0 + hi0), 0.5 * (lo1 + hi1), 0.5 * (lo2 + hi2)
                for i in range(p0, p1):
                    dx0 = x[i, 0] - x_build[i, 0] - m0
                    dx1 = x[i, 1] - x_build[i, 1] - m1
                    dx2 = x[i, 2] - x_build[i, 2] - m2
                    if dx0 * dx0 + dx1 * dx1 + dx2 * dx2 > allow[i] * allow[i]:
                        rebuild[c] = True
                        break
            if PROFILE:
                tick = _lap(stats, c, 2, tick)
            if rebuild[c]:
                if ip[IP_SELF_COLLISION] == 2:
                    amax = _allowances(v, p0, p1, a_slow, allow)
                    n, over = _rebuild_pp(
                        c, x, p_range, pexcl_off, pexcl, thick, a_slow, allow, amax, pair_p, pair_t
                    )
                    if over and amax > a_slow:
                        # The fast particles' wider reach overflowed the list: all at a_slow.
                        allow[p0:p1] = a_slow
                        n, over = _rebuild_pp(
                            c, x, p_range, pexcl_off, pexcl, thick, a_slow, allow, a_slow, pair_p,
                            pair_t,
                        )  # fmt: skip
                    _count_rebuild(c, n, over, n_pairs, stats)
                else:
                    allow[p0:p1] = a_slow
                    _rebuild_pairs(
                        c,
                        x,
                        tri,
                        t_range,
                        p_range,
                        excl_off,
                        excl,
                        radius,
                        pair_p,
                        pair_t,
                        pair_side,
                        n_pairs,
                        stats,
                    )
                for i in range(p0, p1):
                    x_build[i, 0] = x[i, 0]
                    x_build[i, 1] = x[i, 1]
                    x_build[i, 2] = x[i, 2]
                rebuild[c] = False
            if PROFILE:
                tick = _lap(stats, c, 3, tick)
        # Predict.
        for i in range(p0, p1):
            gi = pin_g[i]
            if gi >= 0:
                for k in range(3):
                    xp[i, k] = (
                        grip_from[c, gi, k]
                        + alpha * (grip_to[c, gi, k] - grip_from[c, gi, k])
                        + pin_off[i, k]
                    )
                continue
            wi = w[i]
            if wi == 0.0:
                xp[i, 0], xp[i, 1], xp[i, 2] = x[i, 0], x[i, 1], x[i, 2]
                continue
            hw = h * wi
            v0 = (v[i, 0] + hw * f_drag[i, 0]) * damp
            v1 = (v[i, 1] + hw * f_drag[i, 1]) * damp
            v2 = (v[i, 2] + (hg + hw * f_drag[i, 2])) * damp
            sp2 = v0 * v0 + v1 * v1 + v2 * v2
            if sp2 > vmax2:
                sc = vmax / math.sqrt(sp2)
                v0, v1, v2 = v0 * sc, v1 * sc, v2 * sc
            v[i, 0], v[i, 1], v[i, 2] = v0, v1, v2
            xp[i, 0] = x[i, 0] + h * v0
            xp[i, 1] = x[i, 1] + h * v1
            xp[i, 2] = x[i, 2] + h * v2
        if PROFILE:
            tick = _lap(stats, c, 4, tick)
        # Distance constraints (XPBD, one Gauss-Seidel sweep per iteration).
        for _it in range(ip[IP_ITERATIONS]):
            for k in range(k0, k1):
                i, j = ci[k], cj[k]
                wi, wj = w[i], w[j]
                ws = wi + wj
                if ws == 0.0:
                    continue
                d0 = xp[i, 0] - xp[j, 0]
                d1 = xp[i, 1] - xp[j, 1]
                d2 = xp[i, 2] - xp[j, 2]
                ln = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
                if ln < 1e-12:
                    continue
                dl = (ln - crest[k]) / (ln * (ws + calpha[k] * inv_h2))
                xp[i, 0] -= wi * dl * d0
                xp[i, 1] -= wi * dl * d1
                xp[i, 2] -= wi * dl * d2
                xp[j, 0] += wj * dl * d0
                xp[j, 1] += wj * dl * d1
                xp[j, 2] += wj * dl * d2
            if PROFILE:
                tick = _lap(stats, c, 5, tick)
            if ip[IP_SELF_COLLISION] == 2:
                _solve_pp(c, x, xp, w, thick, mu_self, pair_p, pair_t, n_pairs)
            elif ip[IP_SELF_COLLISION]:
                _solve_self_collision(
                    c, x, xp, w, tri, thick, mu_self, pair_p, pair_t, pair_side, n_pairs
                )
            if PROFILE:
                tick = _lap(stats, c, 6, tick)
        # Table contact with Coulomb friction (the tangential move is cut by mu x depth), the
        # velocity update, and the box of the motions since the build for the next rebuild
        # test, in one pass.
        inv_h = 1.0 / h
        lo0 = lo1 = lo2 = 1e30
        hi0 = hi1 = hi2 = -1e30
        for i in range(p0, p1):
            if w[i] != 0.0:
                depth = table - xp[i, 2]
                if depth > 0.0:
                    xp[i, 2] = table
                    m0 = xp[i, 0] - x[i, 0]
                    m1 = xp[i, 1] - x[i, 1]
                    lt = math.sqrt(m0 * m0 + m1 * m1)
                    if lt > 0.0:
                        f = min(1.0, mu * depth / lt)
                        xp[i, 0] -= f * m0
                        xp[i, 1] -= f * m1
            q0, q1, q2 = xp[i, 0], xp[i, 1], xp[i, 2]
            v[i, 0] = (q0 - x[i, 0]) * inv_h
            v[i, 1] = (q1 - x[i, 1]) * inv_h
            v[i, 2] = (q2 - x[i, 2]) * inv_h
            x[i, 0], x[i, 1], x[i, 2] = q0, q1, q2
            if allow[i] > a_slow:
                continue
            dx0 = q0 - x_build[i, 0]
            dx1 = q1 - x_build[i, 1]
            dx2 = q2 - x_build[i, 2]
            lo0, hi0 = min(lo0, dx0), max(hi0, dx0)
            lo1, hi1 = min(lo1, dx1), max(hi1, dx1)
            lo2, hi2 = min(lo2, dx2), max(hi2, dx2)
        if PROFILE:
            tick = _lap(stats, c, 7, tick)
    frame[c] += 1


@nb.njit(cache=True)
def _frame_status(c, s) -> int:
    """After a frame: OVERFLOWED when its self-collision pairs overflowed the list (only a
    cloth in runaway motion packs that many layers that close), DIVERGED when a particle is
    non-finite or beyond MAX_EXTENT, else OK; the count of such particles in ST_BAD."""
    bad = 0
    for i in range(s.p_range[c, 0], s.p_range[c, 1]):
        for k in range(3):
            xi = s.x[i, k]
            if not (abs(xi) <= MAX_EXTENT):  # also NaN
                bad += 1
                break
    s.stats[c, ST_BAD] = bad
    overflowed = s.stats[c, ST_OVERFLOW] > s.overflow_seen[c]
    s.overflow_seen[c] = s.stats[c, ST_OVERFLOW]  # (a caller may zero the stats)
    if overflowed:
        return OVERFLOWED
    return DIVERGED if bad else OK


@nb.njit(cache=True)
def _max_speed(c, s) -> float:
    m = 0.0
    for i in range(s.p_range[c, 0], s.p_range[c, 1]):
        v2 = s.v[i, 0] * s.v[i, 0] + s.v[i, 1] * s.v[i, 1] + s.v[i, 2] * s.v[i, 2]
        m = max(m, v2)
    return math.sqrt(m)


@nb.njit(cache=True, parallel=True)
def step_batch(s, frames, moving, stop_speed):
    """Advance every active cloth by up to ``frames`` frames (fp[FP_DT] seconds each), each
    cloth on its own thread. ``moving``: the grippers move in straight lines from
    ``grip_start`` to ``grip_goal`` over the frames (frame f's target: start + (f + 1) /
    frames x (goal - start)); else they go to ``grip_to`` in the first frame and stay.
    ``stop_speed`` > 0: a cloth stops once its fastest particle is slower than it. A cloth
    that diverges stops there (``status``). ``stats[c, ST_FRAMES]``: the frames it ran."""
    active, status, stats = s.active, s.status, s.stats
    grip_from, grip_to, grip_start, grip_goal = s.grip_from, s.grip_to, s.grip_start, s.grip_goal
    for c in nb.prange(active.shape[0]):
        stats[c, ST_FRAMES] = 0
        if not active[c] or status[c] != OK:
            continue
        for f in range(frames):
            if moving:
                a = (f + 1) / frames
                for g in range(grip_to.shape[1]):
                    for k in range(3):
                        grip_to[c, g, k] = grip_start[c, g, k] + a * (
                            grip_goal[c, g, k] - grip_start[c, g, k]
                        )
            _step_cloth(c, s)
            for g in range(grip_to.shape[1]):
                for k in range(3):
                    grip_from[c, g, k] = grip_to[c, g, k]
            stats[c, ST_FRAMES] += 1
            st = _frame_status(c, s)
            if st != OK:
                status[c] = st
                break
            if stop_speed > 0.0 and _max_speed(c, s) < stop_speed:
                break

"""The simulator's physics, each test a scene that would look wrong if the physics were wrong."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from shared.sim import scenes
from shared.sim.assets import dress, rectangle, tshirt
from shared.sim.cloth import ClothSim
from shared.sim.config import AirConfig, SimConfig
from shared.sim.coverage import CoverageMeter
from shared.sim.crumple import crumple
from shared.sim.mesh import BACK, FRONT, SEAM

pytestmark = pytest.mark.slow
METER = CoverageMeter()


def coverage(sim: ClothSim, c: int = 0) -> float:
    return METER.coverage(sim.positions(c), sim.triangles(c), sim.assets[c].flat_area)


def edge_strain(sim: ClothSim, c: int = 0, tension_only: bool = False) -> np.ndarray:
    mesh = sim.assets[c].mesh
    x = sim.positions(c)
    d = np.linalg.norm(x[mesh.stretch[:, 0]] - x[mesh.stretch[:, 1]], axis=1)
    e = d / sim.stretch_rest_lengths(c) - 1.0
    return np.maximum(e, 0.0) if tension_only else np.abs(e)


def close_pairs(sim: ClothSim, c: int, dist: float, hops: int = 3) -> int:
    """Particle pairs closer than ``dist`` that are more than ``hops`` mesh edges apart."""
    mesh = sim.assets[c].mesh
    x = sim.positions(c)
    n = len(x)
    adj = [set() for _ in range(n)]
    for i, j in np.concatenate([mesh.stretch, mesh.shear]):
        adj[i].add(j)
        adj[j].add(i)
    d = np.linalg.norm(x[:, None, :] - x[None, :, :], axis=-1)
    ii, jj = np.nonzero(np.triu(d < dist, 1))
    count = 0
    for i, j in zip(ii, jj, strict=True):
        ring, seen = {i}, {i}
        for _ in range(hops):
            ring = {k for r in ring for k in adj[r]} - seen
            seen |= ring
        count += j not in seen
    return count


def test_flat_drop_settles_flat() -> None:
    sim = ClothSim([rectangle(0.9, 0.7), rectangle(0.45, 0.45, resolution=40)])
    for c in range(2):
        x = sim.positions(c).copy()
        x[:, 2] += 0.15
        sim.set_positions(c, x)
    sim.step(150)
    for c in range(2):
        assert sim.positions(c)[:, 2].max() < 0.01  # on the table
        assert 0.98 <= coverage(sim, c) <= 1.02
        assert edge_strain(sim, c).mean() < 0.02
        assert sim.kinetic_speed(c) < 0.05


CONTACTS = ["triangle", "particle"]


@pytest.mark.parametrize("contact", CONTACTS)
def test_cloth_falling_onto_itself_does_not_interpenetrate(contact: str) -> None:
    a = rectangle(0.6, 0.6, resolution=30)
    thick = ClothSim([a], SimConfig(contact=contact)).thickness[0]
    counts = {}
    for collide in (True, False):
        sim = ClothSim([a], SimConfig(self_collision=collide, contact=contact))
        crumple(sim, [5])
        counts[collide] = close_pairs(sim, 0, 0.5 * thick)
    assert counts[True] == 0
    assert counts[False] > 5  # the check would see it: without self-collision layers overlap


@pytest.mark.parametrize("contact", CONTACTS)
def test_same_seed_same_positions_bit_for_bit(contact: str) -> None:
    a, b = rectangle(0.5, 0.4, resolution=24), tshirt(2, resolution=24)
    cfg = SimConfig(contact=contact)
    alone = ClothSim([b], cfg, seeds=[7])
    crumple(alone, [7])
    batch = ClothSim([a, b], cfg, seeds=[3, 7])
    crumple(batch, [3, 7])
    again = ClothSim([a, b], cfg, seeds=[3, 7])
    crumple(again, [3, 7])
    assert np.array_equal(batch.positions(0), again.positions(0))
    assert np.array_equal(batch.positions(1), again.positions(1))
    assert np.array_equal(alone.positions(0), batch.positions(1))  # the batch does not matter
    other = ClothSim([b], cfg, seeds=[8])
    crumple(other, [8])
    assert not np.allclose(other.positions(0), alone.positions(0))


def test_two_pinned_corners_lift_the_cloth_and_release_drops_it() -> None:
    sim = ClothSim([rectangle(0.8, 0.8, resolution=40)])
    idx = scenes.near_corners(sim, 0)
    x = sim.positions(0)
    for g, i in enumerate(idx):
        assert sim.grasp(0, g, x[i], radius=0.03) >= 1
    y = float(x[idx[0], 1])
    scenes.move_grippers(sim, 0, {0: (-0.4, y, 1.2), 1: (0.4, y, 1.2)}, speed=0.8)
    sim.step(100)
    z = sim.positions(0)[:, 2]
    assert z.min() > 0.2  # all of it hangs in the air
    assert z.max() == pytest.approx(1.2, abs=0.02)
    # One XPBD iteration per substep stretches the edges right at the pins most (known,
    # local); the cloth as a whole keeps its length.
    strain = edge_strain(sim, tension_only=True)
    assert np.percentile(strain, 99) < 0.08 and strain.max() < 0.3
    for g in range(2):
        sim.release(0, g)
        assert sim.holding(0, g) == 0
    sim.step(70)
    assert sim.positions(0)[:, 2].max() < 0.45  # falling
    sim.step(80)
    assert sim.positions(0)[:, 2].max() < 0.1  # on the table


def test_the_point_grip_holds_one_particle_of_each_layer_between_its_fingers() -> None:
    """SimConfig.grip: "point" holds, of each layer within the radius, the particle nearest the
    fingers; "patch" every particle within it."""
    counts = {}
    for grip in ("point", "patch"):
        sim = ClothSim([rectangle(0.3, 0.3, resolution=20)], SimConfig(grip=grip))
        x = sim.positions(0)
        centre = int(np.argmin(np.linalg.norm(x[:, :2], axis=1)))
        flat = sim.grasp(0, 0, x[centre], radius=0.03)
        sim.release(0, 0)
        scenes.fold_in_half(sim, 0, settle_frames=30)
        x = sim.positions(0)
        corner = scenes.near_corners(sim, 0)[0]
        folded = sim.grasp(0, 0, x[corner] + (0, 0, 0.005), radius=0.03)
        held = np.nonzero(sim.pin_g == 0)[0]
        counts[grip] = (flat, folded, held)
    flat, folded, held = counts["point"]
    assert flat == 1 and folded == 2
    pattern = sim.assets[0].mesh.pattern
    assert abs(pattern[held[0], 1] - pattern[held[1], 1]) > 0.25  # near edge and far edge
    assert counts["patch"][0] >= 9 and counts["patch"][1] > 4  # several per layer


@pytest.mark.parametrize("grip", ["point", "patch"])
def test_a_cloth_hung_from_a_point_grip_pivots_about_it(grip: str) -> None:
    """Lifted by one corner, the cloth hangs with that corner's edges pointing down when the
    grip is a point; a patch grip holds the corner's plate level, as it was grasped."""
    sim = ClothSim([rectangle(0.4, 0.4, resolution=20)], SimConfig(grip=grip))
    x = sim.positions(0)
    corner = int(scenes.near_corners(sim, 0)[0])
    sim.grasp(0, 0, x[corner], radius=0.03)
    top = x[corner] + (0.0, 0.0, 0.8)
    scenes.move_grippers(sim, 0, {0: tuple(top)}, speed=0.5)
    sim.step(150)
    x = sim.positions(0)
    assert x[:, 2].min() > 0.1  # all of it in the air
    off, nbr = sim.assets[0].mesh.neighbours()
    drop = (
        top[2] - x[nbr[off[corner] : off[corner + 1]], 2]
    )  # how far below the grip its neighbours hang
    spacing = float(sim.spacing[0])
    if grip == "point":
        assert drop.min() > 0.5 * spacing
    else:
        assert np.abs(drop).max() < 0.2 * spacing


def test_a_grasp_through_touching_layers_stays_calm() -> None:
    """Grippers that close on two touching layers hold particles against triangles whose other
    vertices they hold too; such a contact must not fling the triangle's one free vertex (its
    projection moved that vertex by depth / barycentric weight: 30-170 m/s here, and the
    episodes' divergence in the jet started from it)."""
    sim = ClothSim([rectangle(0.3, 0.3, resolution=20)], SimConfig(grip="patch"))
    scenes.fold_in_half(sim, 0, gap=0.9 * float(sim.thickness[0]), settle_frames=30)
    x = sim.positions(0)
    for g, i in enumerate(scenes.near_corners(sim, 0)):
        assert sim.grasp(0, g, x[i], radius=0.03) > 3  # both layers
    start = [sim.gripper_position(0, g) for g in range(2)]
    speeds = []
    targets = {g: (start[g][0], start[g][1], 0.15) for g in range(2)}
    scenes.move_grippers(sim, 0, targets, 0.5, on_frame=lambda: speeds.append(sim.kinetic_speed(0)))
    for _ in range(100):
        sim.step()
        speeds.append(sim.kinetic_speed(0))
    assert max(speeds) < 3.0  # m/s; lifted at 0.5 m/s, it swings at ~1 m/s at most


def _blow_half_folded(yaw: float, contact: str = "triangle") -> tuple[float, float]:
    sim = ClothSim([rectangle(0.9, 0.9, resolution=40)], SimConfig(contact=contact))
    return scenes.blow_half_folded(sim, 0, yaw=yaw)


@pytest.mark.parametrize("contact", CONTACTS)
def test_blower_unfolds_a_half_folded_cloth(contact: str) -> None:
    before, after = _blow_half_folded(yaw=0.0, contact=contact)
    assert before < 0.55
    assert after > before + scenes.FOLD_OPENS


def test_blower_unfolds_a_looser_fold_held_by_its_bottom_layer() -> None:
    """A cloth ten times as easy to bend settles with its top layer's free corners near the
    held ones; the scene holds the bottom layer only, and the jet turns the top one over."""
    cfg = SimConfig(contact="triangle")
    cfg = replace(cfg, bending_rigidity=0.1 * cfg.bending_rigidity)
    sim = ClothSim([rectangle(0.9, 0.9, resolution=40)], cfg)
    before, after = scenes.blow_half_folded(sim, 0)
    assert before < 0.55
    assert after > before + scenes.FOLD_OPENS


def test_blower_unfolds_the_rectangles_paper_crumpled_model() -> None:
    """The model whose rectangles crumple as the paper's (bending x0.03 at 64 a side, the
    particle contact; docs/simulator.md, "Crumpled starts") is still opened by the jet; at 40
    a side the same fabric is not (why the finer mesh goes with it)."""
    cfg = SimConfig(contact="particle")
    cfg = replace(cfg, bending_rigidity=0.03 * cfg.bending_rigidity)
    gains = {}
    for res in (64, 40):
        before, after = scenes.blow_half_folded(
            ClothSim([rectangle(0.9, 0.9, resolution=res)], cfg), 0
        )
        assert before < 0.55
        gains[res] = after - before
    assert gains[64] > scenes.FOLD_OPENS > gains[40]


@pytest.mark.parametrize("contact", CONTACTS)
def test_blower_aimed_away_does_nothing(contact: str) -> None:
    before, after = _blow_half_folded(yaw=math.pi, contact=contact)
    assert abs(after - before) < scenes.AWAY_CHANGES


@pytest.mark.parametrize("contact", [*CONTACTS, "off"])
def test_a_folded_cloth_pressed_hard_keeps_its_layers_apart(contact: str) -> None:
    """The top layer of a folded cloth pushed down at 30 g for half a second stays on the bottom
    layer, never through it to the table (and without self-collision it does go through)."""
    cfg = SimConfig(
        self_collision=contact != "off", contact="triangle" if contact == "off" else contact
    )
    sim = ClothSim([rectangle(0.5, 0.5, resolution=24)], cfg)
    scenes.fold_in_half(sim, 0)
    top = sim.assets[0].mesh.pattern[:, 1] > 0.05  # the folded-over half, off the crease
    sim.f_ext[: len(top)][top, 2] = -30.0 * 9.81 * sim.mass[: len(top)][top]
    sim.step(50)
    z = sim.positions(0)[:, 2] - sim.config.table_offset
    lowest = float(z[top].min())
    if contact == "off":
        assert lowest < 0.002  # through the bottom layer onto the table
    else:
        assert lowest > 0.5 * float(sim.thickness[0])
        assert np.abs(sim.velocities(0)).max() < 1.0  # pressed flat and calm, not jittering


def _jet_force(distance: float, tilt_deg: float = 0.0, speed: float = 5.0, frames: int = 60):
    """Mean air force (N) on a 1.6 m pinned square sheet facing a horizontal jet."""
    sheet = rectangle(1.6, 1.6, resolution=48)
    air = AirConfig(thrust_n=1.0, exit_speed=speed, lifetime=max(0.3, 3 * distance / speed))
    sim = ClothSim([sheet], SimConfig(self_collision=False), air)
    p = sheet.mesh.pattern
    t = math.radians(tilt_deg)
    # Vertical sheet in the x-z plane at y = distance, turned by ``tilt`` about z.
    x = np.stack([p[:, 0] * math.cos(t), distance + p[:, 0] * math.sin(t), 1.0 + p[:, 1]], 1)
    sim.set_positions(0, x)
    sim.w[:] = 0.0  # pinned everywhere: a rigid plate
    sim.set_blower(0, on=True, position=(0.0, 0.0, 1.0), yaw=0.0, pitch=0.0, snap=True)
    sim.step(int(math.ceil(2 * distance / (speed * sim.config.dt))) + 5)
    total = np.zeros(3)
    escaped = 0
    for _ in range(frames):
        sim.step()
        total += sim.air_force(0).sum(axis=0)
        a = sim.air_particles(0)
        normal = np.array([-math.sin(t), math.cos(t), 0.0])
        escaped += int(((a - [0, distance, 1.0]) @ normal > 0.01).sum())
    return total / frames, escaped


@pytest.mark.parametrize("distance", [0.2, 0.6])
def test_jet_on_a_large_plate_pushes_with_its_thrust(distance: float) -> None:
    force, escaped = _jet_force(distance)
    assert force[1] == pytest.approx(1.0, rel=0.2)
    assert escaped == 0


def test_jet_never_pushes_more_than_twice_its_thrust() -> None:
    for tilt in (0.0, 30.0, 60.0, 80.0):
        force, _ = _jet_force(0.4, tilt_deg=tilt, frames=30)
        assert np.linalg.norm(force) <= 2.0


def test_fast_air_cannot_pass_through_the_cloth() -> None:
    force, escaped = _jet_force(0.3, speed=50.0, frames=30)  # 10 x the default speed
    assert escaped == 0
    assert force[1] == pytest.approx(1.0, rel=0.2)


@pytest.mark.parametrize("contact", CONTACTS)
@pytest.mark.parametrize("make", [tshirt, dress])
def test_garment_layers_stay_sewn_after_a_crumple(make, contact: str) -> None:
    asset = make(4, resolution=32)
    sim = ClothSim([asset], SimConfig(contact=contact))
    crumple(sim, [4])
    mesh = asset.mesh
    strain = edge_strain(sim, tension_only=True)
    at_seam = (mesh.layer[mesh.stretch] == SEAM).any(axis=1)
    # No seam tore open. (A particle squeezed between two layers in a fold tighter than two
    # collision thicknesses can keep one edge stretched: the percentile, not the max.)
    assert np.percentile(strain, 99) < 0.15
    assert np.median(strain[at_seam]) < 0.03 and np.percentile(strain[at_seam], 95) < 0.15
    # Every front particle stays near its back twin (same pattern point): the panels are sewn,
    # so the two layers cannot drift apart.
    x = sim.positions(0)
    front = np.nonzero(mesh.layer == FRONT)[0]
    back = np.nonzero(mesh.layer == BACK)[0]
    key = {tuple(np.round(mesh.pattern[i], 6)): i for i in back}
    pairs = [
        (i, key[tuple(np.round(mesh.pattern[i], 6))])
        for i in front
        if tuple(np.round(mesh.pattern[i], 6)) in key
    ]
    sep = np.array([np.linalg.norm(x[i] - x[j]) for i, j in pairs])
    garment = np.linalg.norm(np.ptp(mesh.pattern, axis=0))
    assert np.median(sep) < 0.5 * garment
    assert close_pairs(sim, 0, 0.5 * sim.thickness[0]) == 0


@pytest.mark.parametrize("contact", CONTACTS)
@pytest.mark.parametrize("make", [tshirt, dress])
def test_a_flat_garment_lies_still(make, contact: str) -> None:
    """A garment as built lies flat and still: its layers start apart by the contact distance
    (with the particle model they used to start 8 mm apart, inside each other's reach, and
    sprang up at 8-11 m/s, half a metre high)."""
    sim = ClothSim([make(4, resolution=32)], SimConfig(contact=contact))
    top = []
    for _ in range(30):
        sim.step()
        top.append(float(np.linalg.norm(sim.velocities(0), axis=1).max()))
    assert max(top) < 1.0  # m/s
    assert sim.positions(0)[:, 2].max() < 2.0 * float(sim.thickness[0]) + 0.01


def test_fine_cloth_in_the_jet_stays_calm() -> None:
    """A 64 x 64 folded cloth fluttering in the jet keeps plausible speeds and a complete
    collision list (a broad-phase variant with speed-sized margins exploded here in 5 frames)."""
    from shared.sim import kernels as K

    sim = ClothSim([rectangle(0.9, 0.9, resolution=64)])
    scenes.fold_in_half(sim, 0, settle_frames=0)
    scenes.hold_near_edge(sim, 0, height=0.10, width=0.82)
    scenes.aim_blower(sim, 0)
    fast = []
    for _ in range(100):
        sim.step()
        fast.append(float(np.percentile(np.linalg.norm(sim.v, axis=1), 99.9)))
    # m/s; the jet leaves the nozzle at 5 m/s. (A single particle can spike for a frame: see
    # docs/simulator.md, known limits; the exploding variant had hundreds above 10 m/s.)
    assert max(fast) < 10.0
    assert sim.stats[0, K.ST_OVERFLOW] == 0
    assert np.ptp(sim.positions(0)[:, 0]) < 0.95  # still a cloth, not a cloud


def _brute_force_pairs(sim: ClothSim, radius: float) -> set[tuple[int, int]]:
    """Every (particle, triangle) of cloth 0 within ``radius``, but a triangle's own vertices and
    their neighbours: the definition the broad phase must meet, by the exact distance alone."""
    from shared.sim import kernels as K

    x, tri = sim.x, sim.tri
    off, excl = sim._excl_off, sim._excl
    out = set()
    for t in range(len(tri)):
        a, b, d = tri[t]
        lo = np.minimum(np.minimum(x[a], x[b]), x[d]) - radius
        hi = np.maximum(np.maximum(x[a], x[b]), x[d]) + radius
        near = np.nonzero(np.all((x >= lo) & (x <= hi), axis=1))[0]
        skip = set(excl[off[t] : off[t + 1]].tolist())
        for i in near:
            if int(i) in skip:
                continue
            d2 = K._point_triangle_dist2(*x[i], *x[a], *x[b], *x[d])
            if d2 <= radius * radius:
                out.add((int(i), t))
    return out


def test_self_collision_candidates_are_exactly_the_pairs_within_reach() -> None:
    """The broad phase (grid, plane and edge-line tests, exclusions) finds every pair within two
    thicknesses of a crumpled, folded cloth and no other, each with the side it is on."""
    from shared.sim import kernels as K

    sim = ClothSim([rectangle(0.5, 0.5, resolution=20)], SimConfig(contact="triangle"), seeds=[3])
    scenes.fold_in_half(sim, 0, settle_frames=0)
    rng = np.random.default_rng(0)
    sim.set_positions(0, sim.positions(0) + rng.normal(0.0, 0.004, sim.positions(0).shape))
    sim.step(40)  # falls and crumples onto itself: contacts in many orientations
    radius = float(sim.thickness[0]) * (1.0 + sim.config.margin)
    args = (0, sim.x, sim.tri, sim.t_range, sim.p_range, sim._excl_off, sim._excl, radius)
    K._rebuild_pairs(*args, sim._pair_p, sim._pair_t, sim._pair_side, sim._n_pairs, sim.stats)
    n = int(sim._n_pairs[0])
    found = list(zip(sim._pair_p[0, :n].tolist(), sim._pair_t[0, :n].tolist(), strict=True))
    assert len(found) == len(set(found))  # no pair twice
    want = _brute_force_pairs(sim, radius)
    assert len(want) > 200  # the fold is in contact: the comparison means something
    assert set(found) == want
    # The side is the one the particle is on.
    for k, (i, t) in enumerate(found):
        a, b, d = sim.tri[t]
        nrm = np.cross(sim.x[b] - sim.x[a], sim.x[d] - sim.x[a])
        s = float(np.dot(sim.x[i] - sim.x[a], nrm))
        if abs(s) > 1e-12:
            assert sim._pair_side[0, k] == (1.0 if s >= 0 else -1.0)


@pytest.mark.parametrize("fast", [False, True])
def test_particle_contact_candidates_are_exactly_the_pairs_within_reach(fast: bool) -> None:
    """The particle model's broad phase finds every particle pair within the contact distance
    plus both particles' allowances (half a margin each, more for a few fast ones) on a
    crumpled fold but those within two sheet edges, once each, and no other."""
    from shared.sim import kernels as K

    sim = ClothSim([rectangle(0.5, 0.5, resolution=20)], SimConfig(contact="particle"), seeds=[3])
    scenes.fold_in_half(sim, 0, settle_frames=0)
    rng = np.random.default_rng(0)
    sim.set_positions(0, sim.positions(0) + rng.normal(0.0, 0.004, sim.positions(0).shape))
    sim.step(40)
    thick = float(sim.thickness[0])
    a0 = 0.5 * thick * sim.config.margin
    allow = np.full(len(sim.x), a0)
    if fast:  # a few particles with up to three times the allowance, as _allowances gives
        some = rng.choice(len(allow), 12, replace=False)
        allow[some] = a0 * rng.uniform(1.2, K.ALLOW_CAP, len(some))
    n, over = K._rebuild_pp(
        0, sim.x, sim.p_range, sim._pexcl_off, sim._pexcl, thick, a0, allow, allow.max(),
        sim._pair_p, sim._pair_t,
    )  # fmt: skip
    assert over == 0
    found = [tuple(sorted(p)) for p in zip(sim._pair_p[0, :n], sim._pair_t[0, :n], strict=True)]
    assert len(found) == len(set(found))  # no pair twice
    x = sim.positions(0)
    mesh = sim.assets[0].mesh
    adj = [set() for _ in range(len(x))]
    for i, j in np.concatenate([mesh.stretch, mesh.shear]):
        adj[i].add(int(j))
        adj[j].add(int(i))
    d = np.linalg.norm(x[:, None] - x[None], axis=-1)
    reach = thick + allow[:, None] + allow[None]
    want = set()
    for i, j in zip(*np.nonzero(np.triu(d < reach, 1)), strict=True):
        two_hops = adj[i] | {k for r in adj[i] for k in adj[r]}
        if int(j) not in two_hops:
            want.add((int(i), int(j)))
    assert len(want) > 200
    if fast:  # the fast particles' wider reach adds pairs the uniform one would not hold
        assert len(want - {p for p in want if d[p] < thick + 2 * a0}) > 10
    assert set(map(lambda p: (int(p[0]), int(p[1])), found)) == want

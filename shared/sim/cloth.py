"""ClothSim: a batch of independent cloths (each in its own world), with grippers and a blower.

Usage::

    sim = ClothSim([rectangle(0.9, 0.9), tshirt(seed=3)], SimConfig(), AirConfig())
    sim.step(100)                                    # 1 s: the cloths settle on the table
    sim.grasp(0, 0, point=(0.45, -0.45, 0.0))        # gripper 0 of cloth 0 pins what it touches
    for _ in range(30):
        sim.move_gripper(0, 0, sim.gripper_position(0, 0) + (0, 0, 0.01))
        sim.step()
    sim.set_blower(0, on=True, position=(0, -0.5, 0.03), yaw=0.0, pitch=np.radians(-10))
    sim.release(0, 0)

Every cloth of the batch lives in its own world (table at z = 0, its own grippers and blower);
``step`` advances all active cloths by one frame of ``SimConfig.dt`` on numba threads. A
cloth's trajectory depends only on its own inputs and seed, never on the rest of the batch.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numba
import numpy as np
import numpy.typing as npt

from shared.sim import kernels as K
from shared.sim.config import CONTACT_MODELS, AirConfig, SimConfig
from shared.sim.mesh import ClothMesh
from shared.validation import check_finite, check_range, check_shape

MAX_GRIPPERS = 3
PAIRS_PER_PARTICLE = 40


class SimulationDiverged(RuntimeError):
    """The solver produced non-finite or runaway positions: the state is unusable."""


MAX_EXTENT = K.MAX_EXTENT
"""A particle this far (m) from the cell's origin has been flung out by a divergence."""


@dataclass(frozen=True, eq=False)
class ClothAsset:
    """A cloth to simulate: its mesh, fabric and colour."""

    name: str
    """What it is: 'rect', 'tshirt', 'dress', ..."""
    mesh: ClothMesh
    """Particles, triangles and constraints in the pattern frame."""
    areal_density: float
    """Fabric mass per area in kg/m^2 (real cloths: ~0.1-0.3)."""
    color: tuple[int, int, int] = (200, 60, 60)
    """RGB of the fabric."""

    def __post_init__(self) -> None:
        check_range("ClothAsset.areal_density", self.areal_density, lo=0.0, lo_open=True, hi=5.0)
        if len(self.color) != 3 or any(not 0 <= int(ch) <= 255 for ch in self.color):
            raise ValueError(f"ClothAsset.color = {self.color}: expected three ints in [0, 255]")

    @property
    def flat_area(self) -> float:
        """Top-down area of the fully unfolded cloth in m^2."""
        return self.mesh.flat_area

    @property
    def mass(self) -> float:
        """Total mass in kg (both layers of a garment)."""
        return float(self.mesh.pattern_triangle_areas().sum() * self.areal_density)


class ClothSim:
    """A batch of cloths stepped together; see the module docstring."""

    def __init__(
        self,
        assets: Sequence[ClothAsset],
        config: SimConfig | None = None,
        air: AirConfig | None = None,
        seeds: Sequence[int] | None = None,
    ) -> None:
        if len(assets) < 1:
            raise ValueError("assets is empty: expected at least one ClothAsset")
        self.config = config or SimConfig()
        self.air = air or AirConfig()
        self.assets = list(assets)
        nc = len(self.assets)
        seeds = list(range(nc)) if seeds is None else list(seeds)
        if len(seeds) != nc:
            raise ValueError(f"seeds has {len(seeds)} entries: expected one per asset ({nc})")
        cfg = self.config

        counts = [a.mesh.num_particles for a in self.assets]
        self.p_range = np.zeros((nc, 2), np.int64)
        self.p_range[:, 1] = np.cumsum(counts)
        self.p_range[1:, 0] = self.p_range[:-1, 1]
        n = int(self.p_range[-1, 1])

        xs, ms, tris, ci, cj, crest, calpha, excl_off, excl = [], [], [], [], [], [], [], [0], []
        pexcl_off, pexcl = [0], []
        self.k_range = np.zeros((nc, 2), np.int64)
        self.t_range = np.zeros((nc, 2), np.int64)
        k_total = t_total = 0
        for c, asset in enumerate(self.assets):
            mesh, off = asset.mesh, int(self.p_range[c, 0])
            nt, np_c = len(mesh.triangles), mesh.num_particles
            alpha_s, alpha_h, alpha_b = cfg.compliances(mesh.spacing)
            layout = self._flat_layout(mesh.rest, mesh.spacing)
            xs.append(layout)
            ms.append(mesh.lumped_masses(asset.areal_density))
            tris.append(mesh.triangles.astype(np.int64) + off)
            for pairs, alpha in (
                (mesh.stretch, alpha_s),
                (mesh.shear, alpha_h),
                (mesh.bend, alpha_b),
            ):
                ci.append(pairs[:, 0].astype(np.int64) + off)
                cj.append(pairs[:, 1].astype(np.int64) + off)
                rest = mesh.rest_lengths(pairs)
                if cfg.contact == "particle":
                    # A seam joins layers laid out a contact distance apart: its edges are as
                    # long as that layout makes them (else they would start stretched).
                    span = np.linalg.norm(layout[pairs[:, 0]] - layout[pairs[:, 1]], axis=1)
                    rest = np.maximum(rest, span)
                crest.append(rest)
                calpha.append(np.full(len(pairs), alpha))
            nk = len(mesh.stretch) + len(mesh.shear) + len(mesh.bend)
            self.k_range[c] = (k_total, k_total + nk)
            k_total += nk
            self.t_range[c] = (t_total, t_total + len(mesh.triangles))
            t_total += len(mesh.triangles)
            # Exclusions only for the contact model in use (the other's lists stay empty).
            none = np.zeros(0, np.int64)
            tri_model = cfg.contact == "triangle"
            o, idx = (
                mesh.collision_exclusions() if tri_model else (np.zeros(nt + 1, np.int64), none)
            )
            excl_off.extend((o[1:] + excl_off[-1]).tolist())
            excl.append(idx + off)
            o, idx = (
                (np.zeros(np_c + 1, np.int64), none) if tri_model else mesh.particle_exclusions()
            )
            pexcl_off.extend((o[1:] + pexcl_off[-1]).tolist())
            pexcl.append(idx + off)

        self.x = np.ascontiguousarray(np.concatenate(xs))
        self.v = np.zeros_like(self.x)
        self._xp = np.zeros_like(self.x)
        self._x_build = np.full_like(self.x, 1e9)
        self.mass = np.concatenate(ms)
        self._w_base = 1.0 / self.mass
        self.w = self._w_base.copy()
        self.f_ext = np.zeros_like(self.x)
        self.f_air = np.zeros_like(self.x)
        self._f_drag = np.zeros_like(self.x)
        self.tri = np.ascontiguousarray(np.concatenate(tris))
        self._tri_plane = np.zeros((len(self.tri), 4))
        """Each triangle's plane this frame (kernels._triangle_planes): air and drag read it."""
        self._ci, self._cj = np.concatenate(ci), np.concatenate(cj)
        self._crest, self._calpha = np.concatenate(crest), np.concatenate(calpha)
        # Each cloth's constraints in an order whose neighbours share no particle (kernels.
        # colour_order); the solver runs them in it. ``_k_pos`` maps them back.
        order = np.concatenate(
            [K.colour_order(self._ci, self._cj, int(a), int(b), n) for a, b in self.k_range]
        )
        self._ci, self._cj = self._ci[order], self._cj[order]
        self._crest, self._calpha = self._crest[order], self._calpha[order]
        # The kernels index with unsigned copies: numba checks a signed index for wraparound
        # (a negative index counts from the end) at every access, ~20% of the solver's time.
        self._ci_u, self._cj_u = self._ci.astype(np.uint32), self._cj.astype(np.uint32)
        self._tri_u = self.tri.astype(np.uint32)
        self._k_pos = np.argsort(order)
        """Where constraint k of the meshes' order (stretch, shear, bend per cloth) is now."""
        self._excl_off = np.asarray(excl_off, np.int64)
        self._excl = np.concatenate(excl)
        self._pexcl_off = np.asarray(pexcl_off, np.int64)
        self._pexcl = np.concatenate(pexcl)
        self.pin_g = np.full(n, -1, np.int64)
        self._nbr_cache: dict[int, tuple[npt.NDArray[np.int32], npt.NDArray[np.int32]]] = {}
        self._pin_off = np.zeros_like(self.x)
        self._grip_from = np.zeros((nc, MAX_GRIPPERS, 3))
        self._grip_to = np.zeros((nc, MAX_GRIPPERS, 3))
        self._grip_start = np.zeros((nc, MAX_GRIPPERS, 3))
        self._grip_goal = np.zeros((nc, MAX_GRIPPERS, 3))
        self.spacing = np.array([a.mesh.spacing for a in self.assets])
        if cfg.contact == "triangle":
            # Keep the collision distance below half the spacing: neighbouring triangles of one
            # sheet must never count as touching.
            self.thickness = np.minimum(cfg.thickness, 0.45 * self.spacing)
        else:
            # Particles must not slip through another layer's lattice.
            self.thickness = np.maximum(cfg.thickness, cfg.particle_contact * self.spacing)
        cap = PAIRS_PER_PARTICLE * max(counts)
        self._pair_p = np.zeros((nc, cap), np.int64)
        self._pair_t = np.zeros((nc, cap), np.int64)
        self._pair_side = np.zeros((nc, cap))
        self._n_pairs = np.zeros(nc, np.int64)
        self._rebuild = np.ones(nc, np.bool_)
        self._allow = np.zeros(n)
        self.active = np.ones(nc, np.bool_)
        self.stats = np.zeros((nc, K.NUM_ST), np.int64)
        self._overflow_seen = np.zeros(nc, np.int64)
        self._status = np.zeros(nc, np.int64)

        air = self.air
        acap = air.capacity(cfg.dt)
        self._air_x = np.zeros((nc, acap, 3))
        self._air_v = np.zeros((nc, acap, 3))
        self._air_life = np.zeros((nc, acap))
        self._air_head = np.zeros(nc, np.int64)
        self.blower_on = np.zeros(nc, np.bool_)
        self._nozzle = np.zeros((nc, 5))
        self._nozzle_target = np.zeros((nc, 5))
        self._seed = np.array([np.uint64(s % (1 << 63)) for s in seeds], dtype=np.uint64)
        self.frame = np.zeros(nc, np.int64)
        self.revision = 0
        """Counts changes of the particles' state (frames stepped, positions set): a cached
        view of the state is current while it is unchanged."""

        self._fp = np.zeros(K.NUM_FP)
        self._fp[K.FP_DT] = cfg.dt
        self._fp[K.FP_GRAVITY] = cfg.gravity
        self._fp[K.FP_DAMPING] = cfg.damping
        self._fp[K.FP_DRAG] = cfg.air_density * cfg.drag_coefficient
        self._fp[K.FP_FRICTION] = cfg.friction
        self._fp[K.FP_SELF_FRICTION] = cfg.self_friction
        self._fp[K.FP_TABLE] = cfg.table_offset
        self._fp[K.FP_MAX_SPEED] = cfg.max_speed
        self._fp[K.FP_MARGIN] = cfg.margin
        self._fp[K.FP_AIR_THRUST] = air.thrust_n
        self._fp[K.FP_AIR_SPEED] = air.exit_speed
        self._fp[K.FP_AIR_SIGMA] = air.angular_sigma
        self._fp[K.FP_AIR_LIFE] = air.lifetime
        self._fp[K.FP_AIR_RADIUS] = 0.5 * air.nozzle_diameter
        self._fp[K.FP_AIR_E_CLOTH] = air.cloth_restitution
        self._fp[K.FP_AIR_KEEP_T] = air.cloth_tangential_keep
        self._fp[K.FP_AIR_E_TABLE] = air.table_restitution
        self._fp[K.FP_AIR_STEP_M] = air.max_step_m
        self._fp[K.FP_AIR_STEP_RAD] = air.max_step_rad
        self._ip = np.zeros(K.NUM_IP, np.int64)
        self._ip[K.IP_SUBSTEPS] = cfg.substeps
        self._ip[K.IP_ITERATIONS] = cfg.iterations
        self._ip[K.IP_SELF_COLLISION] = CONTACT_MODELS[cfg.contact] if cfg.self_collision else 0
        self._ip[K.IP_AIR_EMIT] = air.particles_per_step
        self._ip[K.IP_AIR_BOUNCES] = air.max_bounces
        self._state = K.State(
            self.active, self.x, self.v, self._xp, self._x_build, self.w, self.f_ext,
            self.f_air, self._f_drag, self._tri_plane, self._ci_u, self._cj_u, self._crest,
            self._calpha, self.k_range, self._tri_u, self.t_range, self.p_range,
            self._excl_off, self._excl, self._pexcl_off, self._pexcl, self.pin_g,
            self._pin_off, self._grip_from, self._grip_to, self._grip_start, self._grip_goal,
            self.thickness, self.spacing, self._pair_p, self._pair_t, self._pair_side,
            self._n_pairs, self._rebuild, self._allow, self._fp, self._ip, self._air_x, self._air_v,
            self._air_life, self._air_head, self.blower_on, self._nozzle, self._nozzle_target,
            self._seed, self.frame, self.stats, self._status, self._overflow_seen,
        )  # fmt: skip
        """The arrays the kernels step (views of the attributes above: never rebind them)."""

    def _flat_layout(
        self, rest: npt.NDArray[np.float64], spacing: float
    ) -> npt.NDArray[np.float64]:
        """A mesh's rest layout on the table. With the particle contact the layers of a garment
        (laid out a few mm apart) are spread to the contact distance, so that they do not start
        inside each other's reach (they would spring apart at ~10 m/s)."""
        x = rest.copy()
        top = float(x[:, 2].max())
        if self.config.contact == "particle" and top > 0.0:
            gap = max(self.config.thickness, self.config.particle_contact * spacing)
            x[:, 2] *= max(1.0, 1.05 * gap / top)
        x[:, 2] += self.config.table_offset
        return x

    def stretch_rest_lengths(self, c: int) -> npt.NDArray[np.float64]:
        """Rest lengths (m) of cloth c's stretch constraints, in ``mesh.stretch`` order: the
        pattern's edge lengths (with the particle contact, a seam edge spans the layers' gap)."""
        self._cloth(c)
        k0 = int(self.k_range[c, 0])
        return self._crest[self._k_pos[k0 : k0 + len(self.assets[c].mesh.stretch)]]

    def flat_layout(self, c: int) -> npt.NDArray[np.float64]:
        """(N_c, 3) cloth c laid flat on the table as built (its layers apart by the contact
        distance); crumples start from it."""
        mesh = self.assets[c].mesh
        return self._flat_layout(mesh.rest, mesh.spacing)

    # ---------------------------------------------------------------- state
    @property
    def num_cloths(self) -> int:
        return len(self.assets)

    def _cloth(self, c: int) -> slice:
        if not (isinstance(c, int | np.integer) and 0 <= c < self.num_cloths):
            raise ValueError(f"cloth = {c!r}: expected an index in [0, {self.num_cloths})")
        return slice(int(self.p_range[c, 0]), int(self.p_range[c, 1]))

    def positions(self, c: int) -> npt.NDArray[np.float64]:
        """(N_c, 3) particle positions of cloth c (a view: do not write; use set_positions)."""
        return self.x[self._cloth(c)]

    def velocities(self, c: int) -> npt.NDArray[np.float64]:
        """(N_c, 3) particle velocities of cloth c (a view)."""
        return self.v[self._cloth(c)]

    def triangles(self, c: int) -> npt.NDArray[np.int64]:
        """(T_c, 3) triangles of cloth c, indexing positions(c)."""
        return self.tri[self.t_range[c, 0] : self.t_range[c, 1]] - self.p_range[c, 0]

    def set_positions(self, c: int, x: npt.ArrayLike, v: npt.ArrayLike | None = None) -> None:
        """Teleport cloth c's particles (velocities zero unless given)."""
        sl = self._cloth(c)
        x = np.asarray(x, np.float64)
        check_shape("positions", x, (sl.stop - sl.start, 3))
        check_finite("positions", x)
        vel = np.zeros_like(x) if v is None else np.asarray(v, np.float64)
        check_shape("velocities", vel, (sl.stop - sl.start, 3))
        check_finite("velocities", vel)
        self.x[sl] = x
        self.v[sl] = vel
        self._rebuild[c] = True
        self._status[c] = K.OK  # a valid state again, whatever the last one was
        self.revision += 1

    def relax(self, c: int, frames: int = 10) -> None:
        """Let cloth c's constraints and contacts settle without gaining speed.

        Steps only cloth c for ``frames`` frames with its velocities zeroed after each, so that
        a hand-made configuration (a fold, a garment laid out) loses its inconsistencies
        without turning them into motion.
        """
        self._cloth(c)
        was = self.active.copy()
        self.active[:] = False
        self.active[c] = True
        try:
            for _ in range(int(frames)):
                self.step()
                self.v[self._cloth(c)] = 0.0
        finally:
            self.active[:] = was

    def set_external_force(self, c: int, force: npt.ArrayLike | None) -> None:
        """Per-particle external force (N_c, 3) in N on cloth c, held until changed; None clears."""
        sl = self._cloth(c)
        if force is None:
            self.f_ext[sl] = 0.0
            return
        f = np.asarray(force, np.float64)
        if f.shape == (3,):
            f = np.broadcast_to(f, (sl.stop - sl.start, 3))
        check_shape("force", f, (sl.stop - sl.start, 3))
        check_finite("force", f)
        self.f_ext[sl] = f

    def air_force(self, c: int) -> npt.NDArray[np.float64]:
        """(N_c, 3) force in N the air put on each particle during the last frame."""
        return self.f_air[self._cloth(c)]

    def kinetic_speed(self, c: int) -> float:
        """Largest particle speed of cloth c in m/s."""
        return float(np.sqrt((self.velocities(c) ** 2).sum(axis=1)).max())

    def set_active(self, c: int, active: bool) -> None:
        """Freeze (False) or resume (True) cloth c: a frozen cloth is not stepped at all."""
        self._cloth(c)
        self.active[c] = bool(active)
        if active:
            self._status[c] = K.OK  # the caller vouches for its state; the next step checks it

    # ---------------------------------------------------------------- grippers
    def _gripper(self, g: int) -> int:
        if not (isinstance(g, int | np.integer) and 0 <= g < MAX_GRIPPERS):
            raise ValueError(f"gripper = {g!r}: expected an index in [0, {MAX_GRIPPERS})")
        return int(g)

    def grasp(self, c: int, g: int, point: npt.ArrayLike, radius: float = 0.03) -> int:
        """Close gripper g of cloth c at ``point`` and hold the fabric within ``radius``.

        What it holds depends on ``SimConfig.grip``: ``"point"``, of each layer within the
        radius the particle nearest ``point`` (a particle is on another layer than a held one
        when the sheet does not join them within about the radius); ``"patch"``, every
        particle within the radius. When none lies within the radius but the nearest is
        within 2 x radius, that one is held (a gripper closing on fabric catches the nearest
        fold). Returns how many particles are held (0: the grasp missed, nothing is held).
        """
        sl = self._cloth(c)
        g = self._gripper(g)
        p = np.asarray(point, np.float64)
        check_shape("point", p, (3,))
        check_finite("point", p)
        check_range("radius", radius, lo=0.0, lo_open=True, hi=0.5)
        self.release(c, g)
        d = np.linalg.norm(self.x[sl] - p, axis=1)
        held = np.nonzero(d <= radius)[0]
        if held.size == 0 and d.min() <= 2 * radius:
            held = np.array([int(np.argmin(d))])
        free = held[self.pin_g[sl][held] < 0]  # a particle belongs to one gripper at a time
        if self.config.grip == "point" and free.size > 1:
            free = self._one_per_layer(c, free[np.argsort(d[free], kind="stable")], radius)
        idx = free + sl.start
        self.pin_g[idx] = g
        self._pin_off[idx] = self.x[idx] - p
        self.w[idx] = 0.0
        self._grip_from[c, g] = p
        self._grip_to[c, g] = p
        return int(free.size)

    def _one_per_layer(
        self, c: int, nearest_first: npt.NDArray[np.int64], radius: float
    ) -> npt.NDArray[np.int64]:
        """Of cloth c's particles (local indices, nearest first), the first of each layer: a
        particle is on the layer of a kept one when the sheet joins them within
        max(2, round(radius / spacing) + 1) stretch/shear edges."""
        off, nbr = self._neighbours(c)
        hops = max(2, round(radius / float(self.spacing[c])) + 1)
        keep: list[int] = []
        covered: set[int] = set()
        for i in nearest_first.tolist():
            if i in covered:
                continue
            keep.append(i)
            front = [i]
            covered.add(i)
            for _ in range(hops):
                nxt = [int(j) for q in front for j in nbr[off[q] : off[q + 1]] if j not in covered]
                covered.update(nxt)
                front = nxt
        return np.array(keep, np.int64)

    def _neighbours(self, c: int) -> tuple[npt.NDArray[np.int32], npt.NDArray[np.int32]]:
        """Cloth c's stretch/shear neighbour lists (CSR, local indices), built once."""
        if c not in self._nbr_cache:
            self._nbr_cache[c] = self.assets[c].mesh.neighbours()
        return self._nbr_cache[c]

    def move_gripper(self, c: int, g: int, target: npt.ArrayLike) -> None:
        """Where gripper g of cloth c is at the end of the next frame (linear in between)."""
        self._cloth(c)
        g = self._gripper(g)
        t = np.asarray(target, np.float64)
        check_shape("target", t, (3,))
        check_finite("target", t)
        self._grip_to[c, g] = t

    def gripper_position(self, c: int, g: int) -> npt.NDArray[np.float64]:
        """Where gripper g of cloth c is now."""
        self._cloth(c)
        return self._grip_from[c, self._gripper(g)].copy()

    def holding(self, c: int, g: int) -> int:
        """How many particles gripper g of cloth c holds."""
        sl = self._cloth(c)
        return int((self.pin_g[sl] == self._gripper(g)).sum())

    def release(self, c: int, g: int) -> None:
        """Open gripper g of cloth c; the particles it held fly on with its velocity."""
        sl = self._cloth(c)
        g = self._gripper(g)
        idx = np.nonzero(self.pin_g[sl] == g)[0] + sl.start
        self.pin_g[idx] = -1
        self.w[idx] = self._w_base[idx]

    # ---------------------------------------------------------------- blower
    def set_blower(
        self,
        c: int,
        on: bool | None = None,
        position: npt.ArrayLike | None = None,
        yaw: float | None = None,
        pitch: float | None = None,
        snap: bool = False,
    ) -> None:
        """Switch the blower of cloth c and/or set the nozzle pose it moves to.

        The nozzle moves smoothly toward the pose (at most ``AirConfig.max_step_m`` and
        ``max_step_rad`` per frame) unless ``snap``, which puts it there at once. ``yaw`` (rad)
        turns the jet about z from +y toward -x; ``pitch`` (rad, negative = down) tilts it.
        """
        self._cloth(c)
        if position is not None:
            p = np.asarray(position, np.float64)
            check_shape("position", p, (3,))
            check_finite("position", p)
            self._nozzle_target[c, :3] = p
        if yaw is not None:
            check_range("yaw", yaw, lo=-2 * math.pi, hi=2 * math.pi)
            self._nozzle_target[c, 3] = yaw
        if pitch is not None:
            check_range("pitch", pitch, lo=-math.pi / 2, hi=math.pi / 2)
            self._nozzle_target[c, 4] = pitch
        if snap:
            self._nozzle[c] = self._nozzle_target[c]
        if on is not None:
            self.blower_on[c] = bool(on)

    def nozzle_pose(self, c: int) -> npt.NDArray[np.float64]:
        """Current nozzle pose of cloth c: (x, y, z, yaw, pitch)."""
        self._cloth(c)
        return self._nozzle[c].copy()

    def air_particles(self, c: int) -> npt.NDArray[np.float64]:
        """(A, 3) positions of the live air particles of cloth c."""
        self._cloth(c)
        return self._air_x[c][self._air_life[c] > 0.0].copy()

    def clear_air(self, c: int) -> None:
        """Remove every air particle of cloth c (the blower's switch is unchanged)."""
        self._cloth(c)
        self._air_life[c] = 0.0

    # ---------------------------------------------------------------- stepping
    def step(self, frames: int = 1) -> None:
        """Advance every active cloth by ``frames`` frames of SimConfig.dt (one compiled call:
        the grippers stay where ``move_gripper`` put them)."""
        self._run(int(frames), False, 0.0)

    def move_grippers_linear(self, c: int, targets: dict[int, npt.ArrayLike], frames: int) -> None:
        """Move grippers of cloth c in straight lines to ``targets`` ({gripper: xyz}) over
        ``frames`` frames (frame f's target: start + f / frames x (target - start)); the other
        grippers stay. Steps every active cloth (one compiled call)."""
        self._cloth(c)
        check_range("frames", frames, lo=1)
        self._grip_start[:] = self._grip_from
        self._grip_goal[:] = self._grip_from
        for g, t in targets.items():
            g = self._gripper(g)
            p = np.asarray(t, np.float64)
            check_shape("target", p, (3,))
            check_finite("target", p)
            self._grip_goal[c, g] = p
        self._run(int(frames), True, 0.0)

    def settle(self, max_frames: int, speed: float) -> int:
        """Step until every active cloth's fastest particle is slower than ``speed`` m/s, at
        most ``max_frames`` frames (each cloth stops on its own); the frames cloth 0 ran."""
        check_range("speed", speed, lo=0.0, lo_open=True)
        self._run(int(max_frames), False, float(speed))
        return int(self.stats[0, K.ST_FRAMES])

    def _run(self, frames: int, moving: bool, stop_speed: float) -> None:
        if frames <= 0:
            return
        K.step_batch(self._state, frames, moving, stop_speed)
        self.revision += 1
        self._check_diverged()

    def _check_diverged(self) -> None:
        """Raise SimulationDiverged for a cloth the last step stopped (its pair list
        overflowed, or a particle went non-finite or flung out), and freeze it: no
        observation, coverage or label is ever computed from such a state."""
        for c in np.nonzero(self._status)[0]:
            c = int(c)
            if not self.active[c]:
                continue
            self.active[c] = False
            if self._status[c] == K.OVERFLOWED:
                raise SimulationDiverged(
                    f"cloth {c} diverged at frame {int(self.frame[c])}: its self-collision "
                    f"pairs overflowed the list ({self._pair_p.shape[1]} = "
                    f"{PAIRS_PER_PARTICLE} per particle) in runaway motion; the cloth is frozen"
                )
            lo, hi = (int(i) for i in self.p_range[c])
            raise SimulationDiverged(
                f"cloth {c} diverged at frame {int(self.frame[c])}: "
                f"{int(self.stats[c, K.ST_BAD])} of {hi - lo} particles non-finite or beyond "
                f"{MAX_EXTENT} m (blower {'on' if self.blower_on[c] else 'off'}); the cloth is "
                "frozen"
            )

    @staticmethod
    def set_threads(n: int) -> None:
        """Numba threads used to step the batch's cloths in parallel."""
        numba.set_num_threads(int(n))

"""Bags: two panels sewn on three sides, held open-mouth-up at the mouth's corners, and the air
inside them.

Usage::

    scene = BagScene(BAGS["bag-train"], seed=3)     # hung at a random grasp pose, settled
    scene.set_blower(BlowAction(p_y=-0.35, p_z=0.75, r_x=-0.5))
    scene.run(2.0)                                   # the jet on for 2 s
    scene.measure()                                  # side-camera area averaged over 2 s, m^2
    scene.is_open(area)                              # area >= the bag's threshold

The cell (the paper's Fig. 2c): the grippers hold the two mouth corners on a line along x,
the bag hangs below them, its front panel facing +y and its back panel -y; the blower arm moves
the nozzle in the y-z plane at x = 0 on the -y side (position p_y, p_z) and pitches it (r_x,
radians, 0 = blowing horizontally toward +y, negative = down). The side camera looks along -x
(the mouth edge-on: a closed bag is a sliver, an open one its full depth); the top camera's
depth image is the policy's input.

The air: the jet is the cloth task's momentum-carrying particles (``AirConfig``), which push
the panels they hit, inside the bag or outside. What a bag adds (``BagAirConfig``,
docs/simulator.md "Bags"):

- **Pressure** from a control-volume balance of the bag's inside with the mouth as its vent.
  The jet's air that crosses the mouth (its particles are tracked through the mouth's surface,
  each carrying its share of the jet's entrained volume flow Q(x) = Q0 max(1, 0.32 x / d),
  Q0 = sqrt(J A_nozzle / rho)) must either fill the growing volume or leave through the
  opening: Q_in = dV/dt + Q_out, Q_out = C_d A_mouth sqrt(2 |dp| / rho) sign(dp). Solved for
  dp (quasi-steady, filtered over ``time_constant``), capped by the jet's stagnation pressure
  at the mouth; dp acts on every triangle along its outward normal. A bag that grows faster
  than air arrives is sucked back; a collapsing one is slowed by the air it must push out.
- **Suction between nearly closed mouth panels**: where the two panels' mouth bands are closer
  than ``slit_gap``, flow through the slit lowers the static pressure there (Bernoulli: by the
  same |dp| that drives it, capped at ``max_suction``), plus the material's cling (a plastic
  film's static charge): the panels are pulled together, which is how "two layers stuck
  together" keeps a bag shut.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numba as nb
import numpy as np
import numpy.typing as npt

from shared.sim.cloth import ClothAsset, ClothSim
from shared.sim.config import AirConfig, RenderConfig, SimConfig
from shared.sim.mesh import BACK, FRONT, SEAM, grid_mesh
from shared.sim.render import Cameras
from shared.validation import check_range

BAG_SPACING = 0.02
"""Particle spacing of the simulated bags in m (a 0.37 x 0.41 m bag: 19 x 21 cells a panel)."""
GRASP_RADIUS = 0.025
"""The grippers pinch both layers within this radius of each mouth corner."""
GRASP_BOX = ((-0.10, 0.10), (0.53, 0.67))
"""The mouth's centre is drawn uniformly in this y-z box (m): the paper's 0.2 x 0.14 m."""
GRASP_SLACK = 0.03
"""The widest grip is the bag's width less this (m): the original code's 0.31-0.48 m grips
for 0.37-0.51 m bags; the grip is drawn in [widest - GRASP_SPREAD, widest]."""
GRASP_SPREAD = 0.05
"""The paper's epsilon: the grip spacing is drawn in [l - 0.05, l]."""
MAX_TILT = math.radians(30.0)
"""The grippers tilt the mouth about x by U(0, 30 deg), toward the blower's side (-y)."""
BLOW_BOX = ((-0.55, -0.25), (0.35, 0.95), (math.radians(-75.0), math.radians(15.0)))
"""The blower's action space: p_y, p_z (m) and r_x (rad) ranges (the paper's Fig. 2c, blue)."""
INFLOW_FED = 1e-3
"""m^3/s of jet air entering the mouth below which the bag counts as unfed (BagAir)."""
BAG_THRUST = 0.8
"""The bag cell's jet thrust in N: an inflator-class pump (~1100 L/min through a 2.5 cm
nozzle, U0 ~ 37 m/s: ../shared/reference/air-and-bag-notes.md), what a UR5 carries."""
SIDE_RENDER = RenderConfig(side_extent=(0.8, 0.8), side_resolution=(256, 256))
"""The side camera: 0.8 x 0.8 m (3.1 mm pixels) around the bag, looking along -x."""


# ----------------------------------------------------------------------------- the bags
@dataclass(frozen=True)
class BagSpec:
    """A bag of the paper's section V-C: size, mass and material."""

    name: str
    width: float
    """Width of the mouth edge in m (x)."""
    height: float
    """Depth from the mouth to the bottom seam in m."""
    mass: float
    """Total mass in kg (both panels)."""
    material: str
    """``cotton`` or ``plastic``."""
    color: tuple[int, int, int]

    def __post_init__(self) -> None:
        check_range(f"{self.name}.width", self.width, lo=0.1, hi=1.0)
        check_range(f"{self.name}.height", self.height, lo=0.1, hi=1.0)
        check_range(f"{self.name}.mass", self.mass, lo=0.001, hi=1.0)
        if self.material not in MATERIALS:
            raise ValueError(
                f"{self.name}.material = {self.material!r}: expected one of {list(MATERIALS)}"
            )

    @property
    def areal_density(self) -> float:
        """kg/m^2 of one panel's fabric."""
        return self.mass / (2.0 * self.width * self.height)


@dataclass(frozen=True)
class Material:
    """What a bag's fabric changes in the simulation."""

    bending_rigidity: float
    """N m (SimConfig.bending_rigidity)."""
    cling: float
    """Pa pulling nearly closed mouth panels together (static cling of a film; ~0 for cotton)."""
    self_friction: float
    """Panel-on-panel friction coefficient."""


MATERIALS = {
    # Thin cotton drapes (B ~ 1e-5 N m, the cloth default is a towel's 5e-5); a plastic
    # carrier bag is stiffer and clings (static), the paper's "two layers stuck together".
    "cotton": Material(bending_rigidity=1.5e-5, cling=0.0, self_friction=0.4),
    "plastic": Material(bending_rigidity=4e-5, cling=0.3, self_friction=0.25),
}

BAGS = {
    "bag-train": BagSpec("bag-train", 0.37, 0.41, 0.050, "cotton", (235, 232, 222)),
    "bag-small": BagSpec("bag-small", 0.37, 0.41, 0.073, "cotton", (200, 190, 170)),
    "bag-yellow": BagSpec("bag-yellow", 0.39, 0.43, 0.025, "plastic", (230, 200, 40)),
    "bag-blue": BagSpec("bag-blue", 0.51, 0.42, 0.051, "plastic", (40, 90, 200)),
}
"""The paper's training bag and its three test bags (Small, Medium = yellow, Large = blue)."""


def bag_spec(name: str) -> BagSpec:
    if name not in BAGS:
        raise ValueError(f"bag = {name!r}: expected one of {list(BAGS)}")
    return BAGS[name]


@dataclass(frozen=True, eq=False)
class BagTopology:
    """Where a bag's mouth is in its mesh (local particle indices)."""

    rim: npt.NDArray[np.int64]
    """The mouth's edge as a loop: the front panel's top row left to right, then the back's
    right to left (the two corners, on the side seams, once each)."""
    band_front: npt.NDArray[np.int64]
    """Front-panel particles of the mouth band (the top rows, corners excluded) ..."""
    band_back: npt.NDArray[np.int64]
    """... and the back-panel particle facing each (same pattern position)."""
    corners: npt.NDArray[np.int64]
    """The two mouth corners (left, right in pattern x)."""


def bag_asset(spec: BagSpec, spacing: float = BAG_SPACING) -> tuple[ClothAsset, BagTopology]:
    """The bag's mesh (``grid_mesh`` panels sewn along both sides and the bottom, open at the
    top: pattern +y is the mouth) and where its mouth is."""
    check_range("spacing", spacing, lo=0.005, hi=0.1)
    nx = max(4, round(spec.width / spacing))
    ny = max(4, round(spec.height / spacing))
    s = math.sqrt(spec.width * spec.height / (nx * ny))
    seam = np.zeros((ny + 1, nx + 1), bool)
    seam[:, 0] = seam[:, nx] = True
    seam[0, :] = True
    mesh = grid_mesh(np.ones((ny, nx), bool), s, seam=seam, thickness=0.008)
    asset = ClothAsset(
        name=spec.name, mesh=mesh, areal_density=spec.areal_density, color=spec.color
    )
    ii = np.rint(mesh.pattern[:, 0] / s + nx / 2.0).astype(np.int64)
    jj = np.rint(mesh.pattern[:, 1] / s + ny / 2.0).astype(np.int64)
    front = {}
    back = {}
    for k in range(mesh.num_particles):
        key = (int(jj[k]), int(ii[k]))
        if mesh.layer[k] in (FRONT, SEAM):
            front[key] = k
        if mesh.layer[k] in (BACK, SEAM):
            back[key] = k
    rim = [front[(ny, i)] for i in range(nx + 1)] + [back[(ny, i)] for i in range(nx - 1, 0, -1)]
    band_rows = max(1, round(0.04 / s))
    bf, bb = [], []
    for j in range(ny - band_rows, ny + 1):
        for i in range(1, nx):
            bf.append(front[(j, i)])
            bb.append(back[(j, i)])
    topo = BagTopology(
        rim=np.array(rim, np.int64),
        band_front=np.array(bf, np.int64),
        band_back=np.array(bb, np.int64),
        corners=np.array([front[(ny, 0)], front[(ny, nx)]], np.int64),
    )
    return asset, topo


# ------------------------------------------------------------------------------ the air
@dataclass(frozen=True)
class BagAirConfig:
    """The bag's air beyond the jet's particles (module docstring); each number measurable."""

    pressure: bool = True
    """The control-volume pressure (False: the jet's particles alone, for comparison)."""
    discharge_coefficient: float = 0.6
    """C_d of the mouth as an orifice (a sharp-edged opening: ~0.6)."""
    entrainment: float = 0.32
    """Q(x) / Q0 per nozzle diameter of distance (free round jet: 0.32; measured by traversing
    an anemometer across the jet at two distances and integrating)."""
    time_constant: float = 0.03
    """Seconds over which the pressure follows the balance (the air's inertia in the mouth)."""
    slit_gap: float = 0.015
    """Mouth panels closer than this (m) form a slit with suction."""
    max_suction: float = 90.0
    """Pa: the largest slit suction (Bernoulli at the slit's flow speed, ~12 m/s)."""

    def __post_init__(self) -> None:
        check_range(
            "BagAirConfig.discharge_coefficient", self.discharge_coefficient, lo=0.1, hi=1.0
        )
        check_range("BagAirConfig.entrainment", self.entrainment, lo=0.0, hi=2.0)
        check_range("BagAirConfig.time_constant", self.time_constant, lo=0.001, hi=1.0)
        check_range("BagAirConfig.slit_gap", self.slit_gap, lo=0.0, hi=0.1)
        check_range("BagAirConfig.max_suction", self.max_suction, lo=0.0, hi=1000.0)


@nb.njit(cache=True)
def _mouth_crossings(x0, x1, same, rim_x, centre, nozzle, q0, d, entrain):
    """Signed entrained flow (m^3/s x n_emit) of the air particles whose path x0 -> x1 this
    frame crossed the mouth's surface (a fan of triangles from ``centre`` to the rim loop,
    oriented out of the bag): + inward, - outward; and the count of inward crossings."""
    n_rim = rim_x.shape[0]
    flow = 0.0
    count = 0
    for p in range(x0.shape[0]):
        if not same[p]:
            continue
        o0, o1, o2 = x0[p, 0], x0[p, 1], x0[p, 2]
        e0, e1, e2 = x1[p, 0] - o0, x1[p, 1] - o1, x1[p, 2] - o2
        for k in range(n_rim):
            a0, a1, a2 = centre[0], centre[1], centre[2]
            b0, b1, b2 = rim_x[k, 0], rim_x[k, 1], rim_x[k, 2]
            kk = (k + 1) % n_rim
            c0, c1, c2 = rim_x[kk, 0], rim_x[kk, 1], rim_x[kk, 2]
            # Moller-Trumbore on the segment (t in [0, 1]).
            u0, u1, u2 = b0 - a0, b1 - a1, b2 - a2
            v0, v1, v2 = c0 - a0, c1 - a1, c2 - a2
            h0, h1, h2 = e1 * v2 - e2 * v1, e2 * v0 - e0 * v2, e0 * v1 - e1 * v0
            det = u0 * h0 + u1 * h1 + u2 * h2
            if abs(det) < 1e-14:
                continue
            inv = 1.0 / det
            s0, s1, s2 = o0 - a0, o1 - a1, o2 - a2
            bu = (s0 * h0 + s1 * h1 + s2 * h2) * inv
            if bu < 0.0 or bu > 1.0:
                continue
            q0_, q1_, q2_ = s1 * u2 - s2 * u1, s2 * u0 - s0 * u2, s0 * u1 - s1 * u0
            bv = (e0 * q0_ + e1 * q1_ + e2 * q2_) * inv
            if bv < 0.0 or bu + bv > 1.0:
                continue
            t = (v0 * q0_ + v1 * q1_ + v2 * q2_) * inv
            if t < 0.0 or t > 1.0:
                continue
            # The fan triangle's normal (u x v) points out of the bag: a path along it leaves.
            n0, n1, n2 = u1 * v2 - u2 * v1, u2 * v0 - u0 * v2, u0 * v1 - u1 * v0
            going_out = (e0 * n0 + e1 * n1 + e2 * n2) > 0.0
            px, py, pz = o0 + t * e0, o1 + t * e1, o2 + t * e2
            dist = math.sqrt((px - nozzle[0]) ** 2 + (py - nozzle[1]) ** 2 + (pz - nozzle[2]) ** 2)
            q = q0 * max(1.0, entrain * dist / d)
            if going_out:
                flow -= q
            else:
                flow += q
                count += 1
            break
    return flow, count


class BagAir:
    """The pressure and slit suction of one bag in a ``ClothSim`` (module docstring).

    Call ``before_frame`` and ``after_frame`` around every frame; the forces computed after
    frame k act during frame k + 1 (``ClothSim.set_external_force``).
    """

    def __init__(
        self, sim: ClothSim, c: int, topo: BagTopology, material: Material, config: BagAirConfig
    ) -> None:
        self.sim, self.c, self.topo, self.material, self.config = sim, c, topo, material, config
        self.tri = sim.triangles(c)
        air: AirConfig = sim.air
        a_noz = math.pi * (0.5 * air.nozzle_diameter) ** 2
        self.nozzle_d = max(air.nozzle_diameter, 1e-3)
        self.q0 = math.sqrt(air.thrust_n * max(a_noz, 1e-8) / sim.config.air_density)
        """The jet's volume flow at the nozzle, m^3/s (J = rho A U0^2, Q0 = A U0)."""
        self.u0 = self.q0 / max(a_noz, 1e-8)
        self.a_floor = max(a_noz, 1e-4)
        self.rho = sim.config.air_density
        mesh = sim.assets[c].mesh
        share = np.zeros(mesh.num_particles)
        for k in range(3):
            np.add.at(share, mesh.triangles[:, k], mesh.pattern_triangle_areas() / 3.0)
        self.band_area = 0.5 * (share[topo.band_front] + share[topo.band_back])
        self.dp = 0.0
        """Pa inside the bag over ambient (filtered)."""
        self.dp_target = 0.0
        self.q_in = 0.0
        self.q_in_mean = 0.0
        """The same over ``time_constant`` (what the balance uses)."""
        """m^3/s of the jet's air that crossed into the mouth last frame."""
        self.inflow_count = 0
        self.volume = self._volume(sim.positions(c))
        self.dvdt = 0.0
        self.mouth_area = 0.0
        self.suction = 0.0
        self._x0 = None
        self._life0 = None
        self.forced_dp: float | None = None
        """Hold this pressure (Pa) instead of the balance's (the threshold's calibration)."""

    # ------------------------------------------------------------------ geometry
    def _cap(self, x: npt.NDArray[np.float64]) -> tuple[npt.NDArray, npt.NDArray, float]:
        rim = x[self.topo.rim]
        centre = rim.mean(axis=0)
        a = rim - centre
        b = np.roll(rim, -1, axis=0) - centre
        vec = 0.5 * np.cross(a, b).sum(axis=0)
        return rim, centre, float(np.linalg.norm(vec))

    def _volume(self, x: npt.NDArray[np.float64]) -> float:
        """The inside's volume (m^3): the panels closed by the mouth's fan (divergence
        theorem; the mesh's triangles face out, the fan is oriented out of the mouth)."""
        t = self.tri
        v = float(np.einsum("ij,ij->i", x[t[:, 0]], np.cross(x[t[:, 1]], x[t[:, 2]])).sum())
        rim = x[self.topo.rim]
        centre = rim.mean(axis=0)
        nxt = np.roll(rim, -1, axis=0)
        v += float(np.einsum("j,ij->i", centre, np.cross(rim, nxt)).sum())
        return abs(v) / 6.0

    # ------------------------------------------------------------------ stepping
    def before_frame(self) -> None:
        s = self.sim
        self._x0 = s._air_x[self.c].copy()
        self._life0 = s._air_life[self.c].copy()

    def after_frame(self) -> None:
        s, c, cfg = self.sim, self.c, self.config
        dt = s.config.dt
        x = s.positions(c)
        rim, centre, area = self._cap(x)
        self.mouth_area = area
        vol = self._volume(x)
        dvdt_now = (vol - self.volume) / dt
        self.dvdt += (dvdt_now - self.dvdt) * min(1.0, dt / cfg.time_constant)
        self.volume = vol
        q_in, count = 0.0, 0
        if self._x0 is not None and (s.blower_on[c] or self._life0.max() > 0):
            life1 = s._air_life[c]
            same = (self._life0 > 0) & (life1 > 0) & (life1 < self._life0 - 0.5 * dt)
            if same.any():
                flow, count = _mouth_crossings(
                    self._x0, s._air_x[c], same, np.ascontiguousarray(rim), centre,
                    s.nozzle_pose(c)[:3], self.q0, self.nozzle_d, cfg.entrainment,
                )  # fmt: skip
                q_in = flow / s.air.particles_per_step
        self.q_in, self.inflow_count = q_in, count
        # The particles cross in bursts: the balance uses the inflow over the time constant.
        self.q_in_mean += (q_in - self.q_in_mean) * min(1.0, dt / cfg.time_constant)
        q_in = self.q_in_mean
        if not cfg.pressure and self.forced_dp is None:
            s.set_external_force(c, None)
            return
        a_eff = cfg.discharge_coefficient * max(area, self.a_floor)
        net = q_in - self.dvdt  # what must leave (+) or come in (-) through the mouth
        target = math.copysign(0.5 * self.rho * (net / a_eff) ** 2, net)
        # Never above the jet's stagnation pressure at the mouth (centreline U_c = 5.8 U0 d / x).
        dist = float(np.linalg.norm(centre - s.nozzle_pose(c)[:3]))
        u_c = min(self.u0, 5.8 * self.u0 * self.nozzle_d / max(dist, 1e-3))
        cap = 0.5 * self.rho * u_c * u_c if s.blower_on[c] else 0.5 * self.rho * (net / a_eff) ** 2
        self.dp_target = float(np.clip(target, -cap, cap))
        self.dp += (self.dp_target - self.dp) * min(1.0, dt / cfg.time_constant)
        # Without the jet's air coming in, the inside only resists its panels' motion (air
        # pushed out of or drawn into the mouth): it pushes out only while the volume shrinks
        # and pulls in only while it grows. A filtered pressure that outlived its flow would
        # pump the bag up by itself (it did, shaken: 0.12 m^2 of side area from nothing).
        if q_in < INFLOW_FED and self.dp * (q_in - dvdt_now) < 0.0:
            self.dp = 0.0
        if self.forced_dp is not None:
            self.dp = self.forced_dp
        f = self._pressure_forces(x, self.dp)
        self._add_suction(x, f)
        s.set_external_force(c, f)

    def _pressure_forces(self, x: npt.NDArray[np.float64], dp: float) -> npt.NDArray[np.float64]:
        t = self.tri
        n = 0.5 * np.cross(x[t[:, 1]] - x[t[:, 0]], x[t[:, 2]] - x[t[:, 0]]) * (dp / 3.0)
        f = np.zeros_like(x)
        for k in range(3):
            for j in range(3):
                f[:, j] += np.bincount(t[:, k], weights=n[:, j], minlength=len(x))
        return f

    def _add_suction(self, x: npt.NDArray[np.float64], f: npt.NDArray[np.float64]) -> None:
        cfg, topo = self.config, self.topo
        if cfg.slit_gap <= 0.0:
            self.suction = 0.0
            return
        d = x[topo.band_back] - x[topo.band_front]
        gap = np.linalg.norm(d, axis=1)
        w = np.clip(1.0 - gap / cfg.slit_gap, 0.0, 1.0)
        if not w.any():
            self.suction = 0.0
            return
        p = self.material.cling + min(cfg.max_suction, abs(self.dp))
        self.suction = float(p)
        pull = (w * p * self.band_area / np.maximum(gap, 1e-6))[:, None] * d
        np.add.at(f, topo.band_front, pull)
        np.add.at(f, topo.band_back, -pull)


# ------------------------------------------------------------------------------ the scene
@dataclass(frozen=True)
class GraspPose:
    """Where the grippers hold the mouth: its centre (y, z), the corners' spacing, the tilt."""

    y: float
    z: float
    spacing: float
    tilt: float
    """rad about x; positive turns the mouth toward -y (the blower)."""

    @staticmethod
    def draw(spec: BagSpec, rng: np.random.Generator) -> GraspPose:
        widest = spec.width - GRASP_SLACK
        return GraspPose(
            y=float(rng.uniform(*GRASP_BOX[0])),
            z=float(rng.uniform(*GRASP_BOX[1])),
            spacing=float(rng.uniform(widest - GRASP_SPREAD, widest)),
            tilt=float(rng.uniform(0.0, MAX_TILT)),
        )


@dataclass(frozen=True)
class BlowAction:
    """The bag task's blow: the nozzle at (x = 0, p_y, p_z), pitched by r_x (rad)."""

    p_y: float
    p_z: float
    r_x: float

    def __post_init__(self) -> None:
        for name, v, (lo, hi) in zip(("p_y", "p_z", "r_x"), self.as_tuple(), BLOW_BOX, strict=True):
            if not (math.isfinite(v) and lo - 1e-9 <= v <= hi + 1e-9):
                raise ValueError(
                    f"BlowAction.{name} = {v!r}: expected a value in [{lo:.3f}, {hi:.3f}]"
                )

    def as_tuple(self) -> tuple[float, float, float]:
        return (self.p_y, self.p_z, self.r_x)


@dataclass
class BagScene:
    """One bag held in the cell, its air and its cameras."""

    spec: BagSpec
    seed: int = 0
    pose: GraspPose | None = None
    air: BagAirConfig = field(default_factory=BagAirConfig)
    thrust_n: float = BAG_THRUST
    spacing: float = BAG_SPACING
    settle_s: float = 3.0
    """At most this long to settle after hanging (until slower than 2 cm/s)."""

    def __post_init__(self) -> None:
        rng = np.random.default_rng(self.seed)
        if self.pose is None:
            self.pose = GraspPose.draw(self.spec, rng)
        mat = MATERIALS[self.spec.material]
        self.material = mat
        self.asset, self.topo = bag_asset(self.spec, self.spacing)
        cfg = SimConfig(
            contact="triangle",
            bending_rigidity=mat.bending_rigidity,
            self_friction=mat.self_friction,
        )
        self.sim = ClothSim([self.asset], cfg, AirConfig(thrust_n=self.thrust_n), seeds=[self.seed])
        self.cameras = Cameras(SIDE_RENDER)
        self.time = 0.0
        self._hang()
        self.sim.settle(int(round(self.settle_s / cfg.dt)), 0.02)
        self.air_model = BagAir(self.sim, 0, self.topo, mat, self.air)

    def _hang(self) -> None:
        """Lay the bag out hanging from its mouth (the mouth's centre at the pose, tilted),
        pinch the corners through both layers, bring them to the pose's spacing."""
        sim, mesh, pose = self.sim, self.asset.mesh, self.pose
        top = float(mesh.pattern[:, 1].max())
        # pattern (px, py, pz) -> (x, y, z) = (-px, pz - t/2, py - top): a rotation, so the
        # triangles still face out of the bag.
        local = np.stack(
            [-mesh.pattern[:, 0], mesh.rest[:, 2] - 0.004, mesh.pattern[:, 1] - top], axis=1
        )
        c, s = math.cos(pose.tilt), math.sin(pose.tilt)
        # Tilt about x: the mouth's normal (+z) turns toward -y.
        rot = np.array([[1, 0, 0], [0, c, s], [0, -s, c]])
        x = local @ rot.T + np.array([0.0, pose.y, pose.z])
        sim.set_positions(0, x)
        sim.relax(0, 10)
        x = sim.positions(0)
        for g, k in enumerate(self.topo.corners):
            sim.grasp(0, g, x[k], radius=GRASP_RADIUS)
        half = 0.5 * pose.spacing
        targets = {}
        for g in range(2):
            p = sim.gripper_position(0, g)
            targets[g] = np.array([math.copysign(half, p[0]), p[1], p[2]])
        sim.move_grippers_linear(0, targets, 25)

    # ------------------------------------------------------------------ stepping
    def step(self, frames: int = 1) -> None:
        for _ in range(int(frames)):
            self.air_model.before_frame()
            self.sim.step(1)
            self.air_model.after_frame()
            self.time += self.sim.config.dt

    def run(self, seconds: float) -> None:
        self.step(int(round(seconds / self.sim.config.dt)))

    def set_blower(self, action: BlowAction | None, snap: bool = True) -> None:
        """The jet on at ``action``'s pose (None: off)."""
        if action is None:
            self.sim.set_blower(0, on=False)
            return
        self.sim.set_blower(
            0, on=True, position=(0.0, action.p_y, action.p_z), yaw=0.0, pitch=action.r_x,
            snap=snap,
        )  # fmt: skip

    # ------------------------------------------------------------------ cameras
    def side_mask(self) -> npt.NDArray[np.bool_]:
        x = self.sim.positions(0)
        return self.cameras.side(x, self.sim.triangles(0), self.spec.color).mask

    def side_area(self) -> float:
        """m^2 of bag the side camera sees now (largest connected blob, as the real metric)."""
        return side_area(self.side_mask(), self.cameras)

    def measure(self, seconds: float = 2.0, fps: float = 20.0) -> float:
        """The paper's reward: the side area averaged over ``seconds`` at ``fps`` (stepping)."""
        return float(np.mean(self.measure_series(seconds, fps)))

    def measure_series(self, seconds: float = 2.0, fps: float = 20.0) -> list[float]:
        """The side area (m^2) at every ``fps`` frame over ``seconds`` (stepping)."""
        every = max(1, int(round(1.0 / (fps * self.sim.config.dt))))
        n = max(1, int(round(seconds * fps)))
        areas = []
        for _ in range(n):
            self.step(every)
            areas.append(self.side_area())
        return areas


def side_area(mask: npt.NDArray[np.bool_], cameras: Cameras) -> float:
    """The real cell's metric on a side-camera mask: morphological close, the largest
    connected component, its area in m^2."""
    m = mask.astype(np.uint8)
    m = cv2.morphologyEx(m, cv2.MORPH_CLOSE, np.ones((5, 5), np.uint8))
    n, _labels, stats, _ = cv2.connectedComponentsWithStats(m, connectivity=8)
    if n <= 1:
        return 0.0
    largest = int(stats[1:, cv2.CC_STAT_AREA].max())
    (ew, eh), (w, h) = cameras.config.side_extent, cameras.config.side_resolution
    return largest * (ew / w) * (eh / h)


REFERENCE_PRESSURE = 10.0
"""Pa held inside a bag to measure its open side area (the threshold's calibration)."""
OPEN_FRACTION = 0.8
"""A bag counts as open when its side area reaches this fraction of its open area: nearly
fully open (docs/simulator.md, "Bags": how it was chosen)."""


def reference_pose(spec: BagSpec) -> GraspPose:
    """The middle of the grasp distribution: the box's centre, the middle spacing, no tilt."""
    widest = spec.width - GRASP_SLACK
    return GraspPose(
        y=0.5 * sum(GRASP_BOX[0]), z=0.5 * sum(GRASP_BOX[1]),
        spacing=widest - 0.5 * GRASP_SPREAD, tilt=0.0,
    )  # fmt: skip


_THRESHOLDS: dict[tuple[str, float], tuple[float, float]] = {}


def open_area(spec: BagSpec, spacing: float = BAG_SPACING) -> tuple[float, float]:
    """(closed, open) side areas in m^2 of ``spec`` at the reference pose: settled, then with
    ``REFERENCE_PRESSURE`` held inside for 1.5 s (no jet). Computed once per process."""
    key = (spec.name, spacing)
    if key not in _THRESHOLDS:
        scene = BagScene(spec, seed=0, pose=reference_pose(spec), spacing=spacing)
        closed = scene.side_area()
        scene.air_model.forced_dp = REFERENCE_PRESSURE
        scene.run(1.0)
        full = scene.measure(0.5)
        _THRESHOLDS[key] = (closed, full)
    return _THRESHOLDS[key]


def open_threshold(spec: BagSpec, spacing: float = BAG_SPACING) -> float:
    """The bag's per-bag area threshold (the paper's A-hat) in m^2: ``OPEN_FRACTION`` of its
    open area (``open_area``)."""
    return OPEN_FRACTION * open_area(spec, spacing)[1]

"""Simulator configuration: frozen dataclasses, validated on construction.

Usage::

    cfg = SimConfig(substeps=8)                 # cloth solver, contact, ambient air drag
    air = AirConfig(thrust_n=1.0)               # the blower's jet
    sim = ClothSim([asset], cfg, air)

Units are SI throughout (m, s, kg, N). World frame: x to the right, y forward (away from the
blower), z up; the table is the plane z = 0 and the workspace is the square |x|, |y| <= 0.55 m.

Stiffness. The paper quotes FleX stiffnesses stretch 0.8, bend 1.0, shear 0.9. In FleX those are
per-iteration relaxation weights s (the fraction of a constraint's error removed per solver
iteration), not material constants. We map them to XPBD compliances (m/N, the inverse of a
spring constant, independent of the time step):

* stretch and shear: ``alpha(s) = ALPHA_REF * (1 - s) / s`` with ALPHA_REF = 1e-3 m/N, which
  keeps FleX's order (shear stiffer than stretch) and sets the stretch family (s = 0.8) to a
  spring of 4 kN/m, the tensile stiffness of a woven cotton (E * t ~ 1-10 kN/m): practically
  inextensible under the cloth's own weight, as real cloth is.
* bend: skip-one distance springs. Their compliance cannot come from the same formula: at
  s = 1.0 it gives a rigid spring, and a cloth whose bend springs are rigid cannot fold (we
  measured a 180-degree fold springing open at 4 m/s). A skip-one spring of stiffness k over
  spacing L stores k L^2 theta^4 / 32 for a bend of theta; a fabric of bending rigidity B
  stores B theta^2 / 2 over the same patch; equal at theta = 1 rad for k = 16 B / L^2. So
  ``alpha_bend = L^2 / (16 * B * s_bend)``, with B = ``bending_rigidity`` and FleX's
  s_bend = 1.0 as a plain factor. Default B = 50 uN m: a cantilever bending length
  (B / (rho_A g))^(1/3) of 2.9 cm at 0.2 kg/m^2, a towel or a heavy cotton. With 10 uN m (a thin
  cotton sheet) the half-folded cloth of the air tests does not unfold at 2-3 N (measured
  0.48 -> 0.40-0.45); with 50 uN m it does (0.48 -> 0.70 at 2 N, 0.77 at 3 N): a limp cloth
  crumples under the jet instead of being carried by it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from shared.validation import check_range

ALPHA_REF = 1e-3
DEFAULT_RESOLUTION = 40
"""Particles along a cloth's longest edge: a 40 x 40 xlarge cloth has 23 mm between
particles. Everything shipped was trained and measured at 40."""
CONTACT_MODELS = {"triangle": 1, "particle": 2}
GRIP_MODELS = ("patch", "point")
"""Self-collision models and their codes in the kernels' ``IP_SELF_COLLISION``."""
MARGINS = {"triangle": 1.0, "particle": 1.5}
"""Each contact model's default Verlet margin (``SimConfig.margin``)."""


def flex_stiffness_to_compliance(s: float) -> float:
    """Map a FleX per-iteration stiffness s in (0, 1] to an XPBD compliance in m/N."""
    check_range("stiffness", s, lo=0.0, hi=1.0, lo_open=True)
    return ALPHA_REF * (1.0 - s) / s


def bend_compliance(spacing: float, bending_rigidity: float, s: float = 1.0) -> float:
    """Compliance (m/N) of a skip-one bend spring over particle ``spacing`` for a fabric of
    ``bending_rigidity`` B (N m), scaled by FleX's bend weight ``s``: L^2 / (16 B s)."""
    check_range("spacing", spacing, lo=0.0, lo_open=True)
    check_range("bending_rigidity", bending_rigidity, lo=0.0, lo_open=True)
    check_range("stiffness", s, lo=0.0, hi=1.0, lo_open=True)
    return spacing**2 / (16.0 * bending_rigidity * s)


@dataclass(frozen=True)
class SimConfig:
    """Cloth solver settings shared by every cloth of a batch."""

    dt: float = 0.01
    """Frame time step in s (one 'simulation step' of the paper: 150 frames = one 1.5 s blow)."""
    substeps: int = 8
    """XPBD substeps per frame, one constraint iteration each (small-steps XPBD)."""
    iterations: int = 1
    """Constraint iterations per substep."""
    gravity: float = -9.81
    """Gravity along z in m/s^2."""
    stretch_stiffness: float = 0.8
    """FleX-style stiffness of the stretch (grid edge) constraints, mapped to a compliance."""
    shear_stiffness: float = 0.9
    """FleX-style stiffness of the shear (cell diagonal) constraints."""
    bend_stiffness: float = 1.0
    """FleX-style weight of the bend (skip-one) constraints: scales the bending rigidity."""
    bending_rigidity: float = 5e-5
    """Fabric bending rigidity B in N m (thin cotton ~1e-5, towel or denim ~5e-5)."""
    damping: float = 0.5
    """Linear velocity damping in 1/s (numerical; physical damping comes from air drag)."""
    air_density: float = 1.2
    """Density of the ambient air in kg/m^3, for the drag on moving cloth."""
    drag_coefficient: float = 1.28
    """Flat-plate drag coefficient for the cloth's motion normal to itself through still air."""
    friction: float = 0.75
    """Cloth-table Coulomb friction coefficient (FleX dynamic friction 0.75)."""
    self_friction: float = 0.4
    """Cloth-cloth friction coefficient between touching layers."""
    thickness: float = 0.008
    """Self-collision distance between a particle and another layer's triangle, in m; capped at
    0.45 x the particle spacing so that neighbouring triangles of one sheet never collide. (The
    particle model's contact distance is ``particle_contact`` spacings, at least this.)"""
    collision_margin: float | None = None
    """Verlet margin of the self-collision candidate list, in collision distances: pairs
    within (1 + margin) distances are tracked, and the list is rebuilt once particles have
    moved half a margin away from the centre of the box of all their motions (in the particle
    model the fastest few, ``kernels.FAST_SHARE``, get up to three half-margins, and their
    pairs are tracked that much farther). None: the contact model's own (``margin``)."""
    table_offset: float = 0.003
    """Height of cloth particles resting on the table, in m (half a thick fabric)."""
    self_collision: bool = True
    """Self-collision on (the model: ``contact``)."""
    contact: str = "triangle"
    """Self-collision model. ``"triangle"``: particles against the other layers' triangles at
    ``thickness``, with the side each particle is on tracked (layers 8 mm apart, no
    pass-through). ``"particle"``: FleX's model (the paper's simulator), particles against
    particles at ``particle_contact`` spacings (layers one spacing apart: 23 mm at 40 x 40
    over 0.9 m); ~3x faster in the jet, coarser. See docs/simulator.md, "Contact models".
    The tasks' default (every command's ``--contact auto``) is ``catalog.task_contact``:
    particles for the rectangles, triangles for the garments."""
    particle_contact: float = 1.0
    """Contact distance of the ``"particle"`` model in particle spacings (at least
    ``thickness``). A particle meeting a sheet in the middle of a grid square is 0.71 spacing
    from its corners, so below ~0.72 one layer could slip through another's lattice; at 0.75
    the layers interlock (a fold held in the jet does not open), at 1.0 it opens."""
    grip: str = "patch"
    """What a closing gripper holds (``ClothSim.grasp``). ``"patch"``: every particle within
    the grasp radius, held rigidly (at the default resolution a plate of ~9 particles per
    layer, 4-6 cm across, that keeps the cloth's orientation at the grip: a corner lifted by
    it stays level). ``"point"``: of each layer of fabric within the radius, the one particle
    nearest the fingers (the original FleX gripper pins the nearest particle), about which
    the cloth pivots and twists as fabric does just past a clamp. docs/environment.md, "The
    gripper", compares them."""
    max_speed: float = 20.0
    """Particle speed cap in m/s (a guard against pathological inputs, far above real motion)."""

    def __post_init__(self) -> None:
        check_range("SimConfig.dt", self.dt, lo=1e-4, hi=0.05)
        check_range("SimConfig.substeps", self.substeps, lo=1, hi=200)
        check_range("SimConfig.iterations", self.iterations, lo=1, hi=50)
        check_range("SimConfig.gravity", self.gravity, lo=-50.0, hi=0.0)
        for name in ("stretch_stiffness", "shear_stiffness", "bend_stiffness"):
            check_range(f"SimConfig.{name}", getattr(self, name), lo=0.0, hi=1.0, lo_open=True)
        check_range("SimConfig.bending_rigidity", self.bending_rigidity, lo=1e-9, hi=1e-2)
        check_range("SimConfig.damping", self.damping, lo=0.0, hi=100.0)
        check_range("SimConfig.air_density", self.air_density, lo=0.0, hi=10.0)
        check_range("SimConfig.drag_coefficient", self.drag_coefficient, lo=0.0, hi=5.0)
        check_range("SimConfig.friction", self.friction, lo=0.0, hi=5.0)
        check_range("SimConfig.self_friction", self.self_friction, lo=0.0, hi=5.0)
        check_range("SimConfig.thickness", self.thickness, lo=0.0005, hi=0.05)
        if self.collision_margin is not None:
            check_range("SimConfig.collision_margin", self.collision_margin, lo=0.1, hi=10.0)
        check_range("SimConfig.table_offset", self.table_offset, lo=0.0, hi=0.05)
        check_range("SimConfig.max_speed", self.max_speed, lo=0.1, hi=1000.0)
        if self.contact not in CONTACT_MODELS:
            raise ValueError(
                f"SimConfig.contact = {self.contact!r}: expected one of {list(CONTACT_MODELS)}"
            )
        if self.grip not in GRIP_MODELS:
            raise ValueError(f"SimConfig.grip = {self.grip!r}: expected one of {list(GRIP_MODELS)}")
        check_range("SimConfig.particle_contact", self.particle_contact, lo=0.72, hi=2.0)

    @property
    def margin(self) -> float:
        """The Verlet margin in use: ``collision_margin``, or the contact model's default
        (1 for triangles; 1.5 for particles, whose list is cheap to hold but costly to rebuild,
        measured fastest in the blow scene)."""
        if self.collision_margin is not None:
            return self.collision_margin
        return MARGINS[self.contact]

    def compliances(self, spacing: float) -> tuple[float, float, float]:
        """(stretch, shear, bend) XPBD compliances in m/N for a cloth of particle ``spacing``."""
        return (
            flex_stiffness_to_compliance(self.stretch_stiffness),
            flex_stiffness_to_compliance(self.shear_stiffness),
            bend_compliance(spacing, self.bending_rigidity, self.bend_stiffness),
        )


@dataclass(frozen=True)
class AirConfig:
    """The blower's jet, modelled as a stream of momentum-carrying particles.

    Calibrate by thrust and spread, not by mass flow. The thrust J (N) is the jet's momentum
    flux: measure it by blowing the jet at normal incidence onto a plate (larger than the jet,
    >= 10 nozzle diameters away) standing on a kitchen scale: J = (scale reading) * g. The spread
    is the jet's half-velocity radius growth, r_1/2 = spread_rate * x (0.094-0.096 for a free
    round turbulent jet); measure it with an anemometer traversed across the jet at two
    distances. The exit speed only sets how fast momentum travels (it matters little at equal
    thrust); measure it with the anemometer at the nozzle.

    Each of ``particles_per_step`` particles emitted per frame carries the momentum
    ``thrust_n * dt / particles_per_step``, so the momentum flux out of the nozzle is exactly J
    whatever the particle count or speed. Directions are Gaussian around the nozzle axis with
    the angular spread that matches the jet's momentum-flux profile (a Gaussian of standard
    deviation 0.60 r_1/2 per axis).
    """

    thrust_n: float = 2.0
    """Jet thrust J in N. A 2.5 cm nozzle at 45 m/s gives rho A U^2 = 1.2 N; a small electric
    blower 2-5 N; a backpack leaf blower ~30 N. Measured here (half-folded 0.9 m cloth, the
    paper's pose): 1 N barely helps (0.48 -> 0.63 after placing), 2 N unfolds (0.70), 3 N more
    (0.77): the 1-3 N threshold a prototype found on a real-sized cloth."""
    exit_speed: float = 5.0
    """Speed of the air particles in m/s (the paper's sim: 5 m/s)."""
    spread_rate: float = 0.095
    """Half-velocity radius per distance, r_1/2 / x (free round jet: ~0.095)."""
    particles_per_step: int = 19
    """Particles emitted per frame (the paper's sim: 19, rings of 1 + 6 + 12)."""
    lifetime: float = 0.3
    """Seconds an air particle lives (1.5 m of travel at 5 m/s)."""
    nozzle_diameter: float = 0.025
    """Nozzle exit diameter in m; particles start uniformly over the exit disc."""
    cloth_restitution: float = 0.0
    """Fraction of the normal relative speed an air particle keeps on hitting cloth (a jet on a
    plate spreads along it: 0 gives a force of J at normal incidence)."""
    cloth_tangential_keep: float = 0.8
    """Fraction of the tangential relative speed kept on a cloth hit (the rest drags the cloth)."""
    table_restitution: float = 1.0
    """Fraction of the normal speed kept on hitting the table (1 = mirror bounce)."""
    max_bounces: int = 4
    """Hits resolved per particle per frame."""
    max_step_m: float = 0.005
    """Largest nozzle translation per frame in m (smooth motion: 5 mm)."""
    max_step_rad: float = 0.02
    """Largest nozzle rotation per frame in rad (smooth motion: 0.02 rad)."""

    def __post_init__(self) -> None:
        check_range("AirConfig.thrust_n", self.thrust_n, lo=0.0, hi=1000.0)
        check_range("AirConfig.exit_speed", self.exit_speed, lo=0.1, hi=500.0)
        check_range("AirConfig.spread_rate", self.spread_rate, lo=0.0, hi=1.0)
        check_range("AirConfig.particles_per_step", self.particles_per_step, lo=1, hi=1000)
        check_range("AirConfig.lifetime", self.lifetime, lo=0.01, hi=5.0)
        check_range("AirConfig.nozzle_diameter", self.nozzle_diameter, lo=0.0, hi=0.2)
        check_range("AirConfig.cloth_restitution", self.cloth_restitution, lo=0.0, hi=1.0)
        check_range("AirConfig.cloth_tangential_keep", self.cloth_tangential_keep, lo=0.0, hi=1.0)
        check_range("AirConfig.table_restitution", self.table_restitution, lo=0.0, hi=1.0)
        check_range("AirConfig.max_bounces", self.max_bounces, lo=1, hi=32)
        check_range("AirConfig.max_step_m", self.max_step_m, lo=0.0, lo_open=True, hi=1.0)
        check_range("AirConfig.max_step_rad", self.max_step_rad, lo=0.0, lo_open=True, hi=3.2)

    @property
    def angular_sigma(self) -> float:
        """Standard deviation (rad, per axis) of particle directions about the nozzle axis."""
        return math.atan(self.spread_rate / (2.0 * math.sqrt(math.log(2.0))))

    def capacity(self, dt: float) -> int:
        """Particles alive at most at once, per blower."""
        return self.particles_per_step * (int(math.ceil(self.lifetime / dt)) + 1)


@dataclass(frozen=True)
class RenderConfig:
    """Cameras. Orthographic, so that pixels map linearly to world coordinates."""

    resolution: int = 256
    """Pixels per side of the square top-down image."""
    workspace: float = 1.1
    """Side of the square workspace the top-down camera sees, in m."""
    camera_height: float = 2.0
    """Height of the top-down camera: depth = camera_height - z (the table: camera_height)."""
    side_extent: tuple[float, float] = (1.4, 0.7)
    """Width and height in m seen by the front and side cameras."""
    side_resolution: tuple[int, int] = (256, 128)
    """Width and height in pixels of the front and side images."""
    table_rgb: tuple[int, int, int] = (96, 96, 104)
    """Table colour (uniform, as the paper's background-substituted images)."""

    def __post_init__(self) -> None:
        check_range("RenderConfig.resolution", self.resolution, lo=16, hi=4096)
        check_range("RenderConfig.workspace", self.workspace, lo=0.1, hi=10.0)
        check_range("RenderConfig.camera_height", self.camera_height, lo=0.5, hi=20.0)


@dataclass(frozen=True)
class CoverageConfig:
    """The fixed world grid that coverage is measured on."""

    extent: float = 2.0
    """Side of the square grid (centred on the workspace) in m: wider than the workspace so
    that a cloth blown past the workspace's edge still counts what lies on the table."""
    cell: float = 0.004
    """Grid cell side in m (the real robot's heightmap: 4 mm pixels)."""

    def __post_init__(self) -> None:
        check_range("CoverageConfig.extent", self.extent, lo=0.2, hi=20.0)
        check_range("CoverageConfig.cell", self.cell, lo=0.0005, hi=0.05)

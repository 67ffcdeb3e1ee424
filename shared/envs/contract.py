"""The environment contract: what the simulated cell and the real cell both implement.

Usage::

    with UnfoldEnv(EnvConfig(task="xlarge-rect")) as env:    # or the robot bridge's cell
        obs = env.reset(seed=1_000_000)                      # crumpled (or reset by a person)
        act = Grasp(pixel=(128, 120), angle=0.3)
        why = env.check(act)                                 # None, or why it would be refused
        out = env.step(act)                                  # out.executed, out.observation ...
        for _ in range(4):
            out = env.step(Blow(px=0.0, rz=0.0))
        out = env.step(Place())

dm_env-like (STYLE.md): an environment has an observation spec and an action spec (the bounds
of every primitive's arguments live there, nowhere else), ``reset(seed)``, ``check(action)``
(the reason an action would be refused, before anything moves), ``step(action)`` (what was
actually executed, the observation after it, the reward's inputs and the seconds it took) and
``close()`` (idempotent; also on errors: use it as a context manager). Policies see
observations and the top camera's model (``camera``), never the simulator's state; the
reward (coverage) is one function of the top camera's table image and the cloth's flat area
(``shared.sim.coverage.coverage_from_mask``), the same for the simulator and the robot.

An action out of its spec's bounds (or NaN) raises ValueError naming the value; an action the
cell cannot execute (no grasp there, out of the arms' reach, the cloth is not held) is refused:
``step`` returns ``refused`` (the reason) and nothing moves. A cell that stops in the middle
of an action (a robot's protective or emergency stop, a lost controller) raises
``EpisodeInterrupted``: the episode cannot go on; the next ``reset`` recovers the cell (with
its operator) or raises naming what a person must do.
"""

from __future__ import annotations

import abc
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from shared.validation import check_finite, check_shape


class EpisodeInterrupted(RuntimeError):
    """The cell stopped in the middle of an action (see the module docstring); the message
    says what stopped and what was done (everything halted, the pump off)."""


# ------------------------------------------------------------------------------ actions
@dataclass(frozen=True)
class Grasp:
    """The edge-coincident dual-arm grasp through top-image pixel ``pixel`` (u, v) at image
    angle ``angle`` (rad; 0 = along +u): the line's outermost cloth points; then lift, stretch
    (front camera) and hold the cloth for the blows."""

    pixel: tuple[float, float]
    angle: float


@dataclass(frozen=True)
class Fling:
    """FlingBot's primitive: a dual-arm grasp, lift, stretch, fling, lay down, release. With
    ``width`` None the grasp is edge-coincident (FlingBot+); with ``width`` (m) it is
    FlingBot's: two points ``width`` apart through ``pixel`` at ``angle``."""

    pixel: tuple[float, float]
    angle: float
    width: float | None = None


@dataclass(frozen=True)
class Blow:
    """One blow step: the nozzle at the cell's blow pose shifted ``px`` m along x and turned
    ``rz`` rad about z; the air stays on until ``Place``."""

    px: float
    rz: float


@dataclass(frozen=True)
class Place:
    """Blower off; lay the held cloth down and release it."""


@dataclass(frozen=True)
class PickPlace:
    """Quasi-static single-arm pick at top-image pixel ``pick``, place at pixel ``place``."""

    pick: tuple[float, float]
    place: tuple[float, float]


@dataclass(frozen=True)
class BagBlow:
    """The bag task's blow (the paper's section IV-D): the nozzle at (x = 0, ``p_y``, ``p_z``)
    m in the bag cell's frame, pitched by ``r_x`` rad (negative: down); blow, then measure the
    side camera's area while still blowing; the blower is off afterwards."""

    p_y: float
    p_z: float
    r_x: float

    def as_tuple(self) -> tuple[float, float, float]:
        return (self.p_y, self.p_z, self.r_x)


@dataclass(frozen=True)
class Shake:
    """The bag task's baseline: rock the held bag back and forth (no air); the largest side
    area seen counts."""


Action = Grasp | Fling | Blow | Place | PickPlace | BagBlow | Shake
KINDS = {Grasp: "grasp", Fling: "fling", Blow: "blow", Place: "place", PickPlace: "pick",
         BagBlow: "bag-blow", Shake: "shake"}  # fmt: skip


def kind_of(action: Action) -> str:
    """The primitive: one of ``KINDS``' values (grasp, fling, blow, place, pick)."""
    return KINDS[type(action)]


# ------------------------------------------------------------------------------ specs
@dataclass(frozen=True)
class ArraySpec:
    """Shape and dtype of one array of an observation."""

    shape: tuple[int, ...]
    dtype: Any

    def validate(self, name: str, value: Any) -> None:
        a = np.asarray(value)
        check_shape(name, a, self.shape)
        if a.dtype != np.dtype(self.dtype):
            raise ValueError(f"{name} has dtype {a.dtype}: expected {np.dtype(self.dtype)}")


@dataclass(frozen=True)
class ObservationSpec:
    """What an observation holds: the top camera's image over the workspace."""

    rgb: ArraySpec
    depth: ArraySpec
    mask: ArraySpec
    coverage: tuple[float, float] = (0.0, 2.0)
    """Bounds of the coverage (above 1: the cloth's projection outgrew its flat area, folds
    seen at an angle or a stretch; in practice < 1.05)."""

    def validate(self, obs: Observation) -> None:
        self.rgb.validate("observation rgb", obs.rgb)
        self.depth.validate("observation depth", obs.depth)
        self.mask.validate("observation mask", obs.mask)
        lo, hi = self.coverage
        if not (math.isfinite(obs.coverage) and lo <= obs.coverage <= hi):
            raise ValueError(f"observation coverage = {obs.coverage}: expected in [{lo}, {hi}]")


@dataclass(frozen=True)
class ActionSpec:
    """The bounds of every primitive's arguments."""

    image: tuple[int, int]
    """(width, height) of the top image that pixels refer to."""
    blow_px: float
    """|p_x| of a blow, m."""
    blow_rz: float
    """|r_z| of a blow, rad."""
    fling_width: tuple[float, float] = (0.1, 1.2)
    """FlingBot's grasp width, m."""
    kinds: tuple[str, ...] = ("grasp", "fling", "blow", "place", "pick")
    """The primitives this environment has."""
    bag_box: tuple[tuple[float, float], ...] | None = None
    """A bag cell's blow bounds: (lo, hi) of p_y (m), p_z (m) and r_x (rad)."""

    def validate(self, action: Action) -> None:
        """Raise ValueError naming the argument, its value and its bounds."""
        if type(action) not in KINDS:
            raise ValueError(
                f"action = {action!r}: expected a Grasp, Fling, Blow, Place, PickPlace, BagBlow "
                "or Shake"
            )
        kind = kind_of(action)
        if kind not in self.kinds:
            raise ValueError(f"action {kind!r}: this environment has only {list(self.kinds)}")
        if isinstance(action, Grasp | Fling):
            self._pixel(f"{kind} pixel", action.pixel)
            check_finite(f"{kind} angle", action.angle)
            if isinstance(action, Fling) and action.width is not None:
                check_finite("fling width", action.width)
                lo, hi = self.fling_width
                if not lo <= action.width <= hi:
                    raise ValueError(
                        f"fling width = {action.width} m: expected within [{lo}, {hi}]"
                    )
        elif isinstance(action, Blow):
            check_finite("blow px", action.px)
            check_finite("blow rz", action.rz)
            if abs(action.px) > self.blow_px + 1e-12:
                raise ValueError(
                    f"blow px = {action.px}: expected within [-{self.blow_px}, {self.blow_px}] m"
                )
            if abs(action.rz) > self.blow_rz + 1e-12:
                d = math.degrees(self.blow_rz)
                raise ValueError(
                    f"blow rz = {action.rz} rad ({math.degrees(action.rz):.1f} deg): expected "
                    f"within [-{d:.0f}, {d:.0f}] deg"
                )
        elif isinstance(action, PickPlace):
            self._pixel("pick pixel", action.pick)
            self._pixel("place pixel", action.place)
        elif isinstance(action, BagBlow):
            for name, v, (lo, hi) in zip(("p_y", "p_z", "r_x"), action.as_tuple(),
                                         self.bag_box or (), strict=True):  # fmt: skip
                check_finite(f"bag-blow {name}", v)
                if not lo - 1e-9 <= v <= hi + 1e-9:
                    raise ValueError(f"bag-blow {name} = {v}: expected within [{lo:.3f}, {hi:.3f}]")

    def _pixel(self, name: str, p: Any) -> None:
        check_finite(name, p)
        if len(p) != 2:
            raise ValueError(f"{name} = {p!r}: expected (u, v)")
        w, h = self.image
        u, v = float(p[0]), float(p[1])
        if not (0 <= u < w and 0 <= v < h):
            raise ValueError(f"{name} = ({u}, {v}): expected inside the {w} x {h} image")

    def blow(self, a: npt.ArrayLike) -> Blow:
        """The blow of a normalised action ``a`` in [-1, 1]^2 (what the blow network scores)."""
        a = np.clip(np.asarray(a, np.float64), -1.0, 1.0)
        return Blow(float(a[0]) * self.blow_px, float(a[1]) * self.blow_rz)

    def blow_normalised(self, b: Blow) -> tuple[float, float]:
        """A blow's (p_x, r_z) in [-1, 1]^2."""
        return b.px / self.blow_px, b.rz / self.blow_rz

    def _bag_box(self) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
        if self.bag_box is None:
            raise ValueError("this environment has no bag blow (ActionSpec.bag_box is None)")
        box = np.asarray(self.bag_box, np.float64)
        return box[:, 0], box[:, 1]

    def bag_blow(self, a: npt.ArrayLike) -> BagBlow:
        """The bag blow of a normalised action ``a`` in [-1, 1]^3 (what the bag network
        scores): (p_y, p_z, r_x) spread over ``bag_box``."""
        lo, hi = self._bag_box()
        p = lo + (np.clip(np.asarray(a, np.float64), -1.0, 1.0) + 1.0) * 0.5 * (hi - lo)
        return BagBlow(float(p[0]), float(p[1]), float(p[2]))

    def bag_normalised(self, b: BagBlow | tuple[float, float, float]) -> npt.NDArray[np.float32]:
        """A bag blow's (p_y, p_z, r_x) in [-1, 1]^3."""
        lo, hi = self._bag_box()
        a = np.asarray(b.as_tuple() if isinstance(b, BagBlow) else b, np.float64)
        return (2.0 * (a - lo) / (hi - lo) - 1.0).astype(np.float32)


# ------------------------------------------------------------------------------ results
@dataclass(frozen=True)
class Observation:
    """What the top camera sees: the image over the workspace the policies act on, and the
    coverage (the reward's measure) from the camera's table image."""

    rgb: npt.NDArray[np.uint8]
    """(H, W, 3) top-down colour image."""
    depth: npt.NDArray[np.float32]
    """(H, W) distance from the top camera, m."""
    mask: npt.NDArray[np.bool_]
    """(H, W) cloth pixels."""
    coverage: float
    """The cloth's top-down area on the table over its flat area (1 = fully unfolded); a bag
    cell: the side camera's last measured bag area over the bag's open threshold (>= 1: open)."""


@dataclass(frozen=True)
class StepResult:
    """What ``step`` did."""

    observation: Observation
    """The top camera after the action (before it, when refused)."""
    refused: str = ""
    """Why the action was refused ("" when it was executed): nothing moved."""
    executed: dict[str, Any] = field(default_factory=dict)
    """The action as carried out: a grasp's two ``points`` (world, m) and its ``width`` after
    stretching; a blow's nozzle ``pose``; a pick's ``points``; a bag blow's or shake's side
    camera ``areas`` (m^2, at 20 fps) and the ``area`` they give (the mean; shake: the
    largest)."""
    coverage: float = 0.0
    """The reward's input: the coverage after the action (``observation.coverage``; a bag: its
    side area over its open threshold, >= 1 open)."""
    flat_area: float = 0.0
    """The cloth's flat area, m^2 (coverage = area on the table / flat_area; a bag: its open
    threshold, m^2 of side area)."""
    seconds: float = 0.0
    """How long the action took on the arms (or would take on the real ones), s."""

    @property
    def ok(self) -> bool:
        return not self.refused


class Environment(abc.ABC):
    """A cell that runs the cloth-unfolding primitives (see the module docstring)."""

    @property
    @abc.abstractmethod
    def task(self) -> str:
        """What the cloths are: a catalog family (``normal-rect`` ...) for the simulator, the
        cell's cloth for a robot."""

    @abc.abstractmethod
    def observation_spec(self) -> ObservationSpec: ...

    @abc.abstractmethod
    def action_spec(self) -> ActionSpec: ...

    @property
    @abc.abstractmethod
    def camera(self) -> Any:
        """The top camera's model: ``world_to_top_pixel``, ``top_pixel_to_world``,
        ``top_pixel_to_point(u, v, depth)``, ``top_pixel_size``, ``config.resolution``."""

    @abc.abstractmethod
    def reset(self, seed: int) -> Observation:
        """A new crumpled cloth (the simulator draws it from ``seed``; a robot cell asks its
        operator); its first observation."""

    @abc.abstractmethod
    def observe(self) -> Observation:
        """The top camera now."""

    @abc.abstractmethod
    def check(self, action: Action) -> str | None:
        """Why ``step(action)`` would be refused, or None if it would be executed. Nothing
        moves. Out-of-bounds actions raise ValueError (``action_spec().validate``)."""

    @abc.abstractmethod
    def step(self, action: Action) -> StepResult:
        """Execute ``action`` (or refuse it: ``StepResult.refused``, nothing moved)."""

    @property
    @abc.abstractmethod
    def holding(self) -> bool:
        """The grippers hold the cloth (after a Grasp, until Place)."""

    @abc.abstractmethod
    def close(self) -> None:
        """Release what the environment holds (idempotent)."""

    def notes(self) -> dict[str, str]:
        """What to keep with the current episode besides its results (a robot cell: who laid
        the cloth down and when); none for the simulator."""
        return {}

    def __enter__(self) -> Environment:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

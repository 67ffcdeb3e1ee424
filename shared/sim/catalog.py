"""Named cloths of the paper's tasks, drawn per seed.

Usage::

    asset = named_asset("xlarge-rect", seed=4)       # edges U(0.8, 0.95) m, random fabric
    asset = named_asset("large-rect", seed=4, spacing=ORIGINAL_SPACING)   # 1 cm apart

The rectangle families follow the paper's section IV: Normal Rect (train) edges 0.4-0.7 m;
Large Rect 0.4-0.75 m with at least one edge beyond a UR5's comfortable reach (0.7 m);
X-Large Rect 0.8-0.95 m. Shirts and dresses are the procedural garments of ``assets``.
"""

from __future__ import annotations

import numpy as np

from shared.sim.assets import DENSITY_RANGE, random_color, rectangle, tshirt
from shared.sim.assets import dress as make_dress
from shared.sim.cloth import ClothAsset
from shared.sim.config import CONTACT_MODELS, DEFAULT_RESOLUTION

ASSET_KINDS = ("normal-rect", "large-rect", "xlarge-rect", "shirt", "dress")
GARMENT_KINDS = ("shirt", "dress")
RECT_KINDS = tuple(k for k in ASSET_KINDS if k not in GARMENT_KINDS)
CONTACT_AUTO = "auto"
"""The task-level default contact model: see ``task_contact``."""
REACH = 0.7
"""A UR5's comfortable reach in m: Large Rect has at least one edge beyond it."""


def task_contact(task: str, contact: str = CONTACT_AUTO) -> str:
    """The self-collision model (SimConfig.contact) a task runs with: ``contact``, or for
    ``"auto"`` (the default of every command) FleX's ``particle`` model for the rectangles and
    ``triangle`` for the garments, whose two sewn layers a particle spacing apart behave like a
    quilt (docs/simulator.md, "Contact models"). On rectangles the two give the same Table I
    within its intervals at about 2.3x less CPU, and the shipped networks were trained with it."""
    if task not in ASSET_KINDS:
        raise ValueError(f"task = {task!r}: expected one of {list(ASSET_KINDS)}")
    if contact == CONTACT_AUTO:
        return "triangle" if task in GARMENT_KINDS else "particle"
    if contact not in CONTACT_MODELS:
        raise ValueError(
            f"contact = {contact!r}: expected {CONTACT_AUTO!r} or one of {list(CONTACT_MODELS)}"
        )
    return contact


def rect_edges(kind: str, rng: np.random.Generator) -> tuple[float, float]:
    """The two edge lengths (m) of a rectangle of family ``kind``."""
    if kind == "normal-rect":
        return float(rng.uniform(0.4, 0.7)), float(rng.uniform(0.4, 0.7))
    if kind == "large-rect":
        long_edge, other = float(rng.uniform(REACH, 0.75)), float(rng.uniform(0.4, 0.75))
        return (long_edge, other) if rng.random() < 0.5 else (other, long_edge)
    if kind == "xlarge-rect":
        return float(rng.uniform(0.8, 0.95)), float(rng.uniform(0.8, 0.95))
    raise ValueError(f"rectangle kind = {kind!r}: expected one of {list(RECT_KINDS)}")


ORIGINAL_SPACING = 0.01
"""The original code's particle spacing in m (its FleX scene's radius, fixed for every cloth:
a Large Rect has 40-75 particles a side, an X-Large 80-95)."""
PAPER_BENDING = 5e-6
"""The bending rigidity (N m) at which rectangles built at ``ORIGINAL_SPACING`` crumple as the
paper's (docs/simulator.md, "One spacing for every size")."""
RECT_MODELS = {
    "as-is": {},
    "paper": {"spacing": ORIGINAL_SPACING, "bending": PAPER_BENDING},
}
"""The rectangles' cloth models by name, as the EnvConfig fields they set: ``as-is`` (40
particles along the longest edge, 50 uN m: what everything shipped was first trained at) and
``paper`` (the original code's 1 cm spacing and a limper fabric, whose crumpled starts match the
paper's Table I in its own metric, at 4-9x the CPU an episode)."""
SPACING_RANGE = (0.004, 0.06)
"""Particle spacings (m) a rectangle may be built at (``named_asset``'s ``spacing``)."""


def spacing_resolution(long_edge: float, spacing: float) -> int:
    """The resolution (particles along the longest edge) that gives ``long_edge`` m a particle
    spacing closest to ``spacing`` m."""
    return int(round(long_edge / spacing)) + 1


def named_asset(
    kind: str, seed: int, resolution: int = DEFAULT_RESOLUTION, spacing: float | None = None
) -> ClothAsset:
    """A cloth of one of ASSET_KINDS; every property drawn from ``seed``. A rectangle has
    ``resolution`` particles along its longest edge, or with ``spacing`` (m) as many as give
    it that particle spacing (the original code's model: one spacing for every size, so a
    smaller cloth is coarser for its size); the garments take ``resolution`` only."""
    if kind not in ASSET_KINDS:
        raise ValueError(f"asset = {kind!r}: expected one of {list(ASSET_KINDS)}")
    if spacing is not None:
        if kind in GARMENT_KINDS:
            raise ValueError(f"spacing = {spacing!r} with the {kind}: only the rectangles take a "
                             "particle spacing (a garment: its resolution)")  # fmt: skip
        lo, hi = SPACING_RANGE
        if not lo <= spacing <= hi:
            raise ValueError(f"spacing = {spacing!r} m: expected {lo} to {hi} m")
    if kind == "shirt":
        return tshirt(seed=seed, resolution=resolution)
    if kind == "dress":
        return make_dress(seed=seed, resolution=resolution)
    rng = np.random.default_rng(seed)
    w, h = rect_edges(kind, rng)
    if spacing is not None:
        resolution = spacing_resolution(max(w, h), spacing)
    return rectangle(
        w,
        h,
        resolution=resolution,
        areal_density=float(rng.uniform(*DENSITY_RANGE)),
        color=random_color(rng),
    )

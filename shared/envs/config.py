"""The simulated cell's settings: which cloths, at what resolution, with which contact model.

Usage::

    cfg = EnvConfig(task="xlarge-rect")          # contact "auto" is stored resolved: "particle"
    env = UnfoldEnv(cfg)

Every command that simulates takes these as flags (``--task``, ``--resolution``, ``--contact``,
``--grip``, ``--thrust``); their defaults live here and nowhere else.
"""

from __future__ import annotations

from dataclasses import dataclass

from shared.options import opt
from shared.sim.catalog import ASSET_KINDS, CONTACT_AUTO, task_contact
from shared.sim.config import CONTACT_MODELS, DEFAULT_RESOLUTION, GRIP_MODELS
from shared.validation import check_choice, check_range

MAX_STEPS = 5
"""Interaction steps per episode (the paper: 5)."""
NUM_BLOWS = 4
"""Blow steps per grasp (the paper: 4)."""


@dataclass(frozen=True)
class EnvConfig:
    task: str = opt("normal-rect", choices=ASSET_KINDS)
    """The cloth family (shared.sim.catalog): normal-rect (training), large-rect,
    xlarge-rect, shirt, dress."""
    resolution: int = opt(DEFAULT_RESOLUTION)
    """Particles along the cloth's longest edge."""
    contact: str = opt(CONTACT_AUTO, choices=(CONTACT_AUTO, *CONTACT_MODELS))
    """The simulator's self-collision model: particle (FleX's, layers one particle spacing
    apart, about 2.3x less CPU), triangle (layers 8 mm apart) or auto (particle for the
    rectangles, triangle for the garments); stored resolved."""
    grip: str = opt("patch", choices=GRIP_MODELS)
    """What a closing gripper holds: every particle within 3 cm, rigidly (patch), or one
    particle of each layer, about which the cloth pivots (point, the original FleX gripper)."""
    thrust: float | None = opt(None, metavar="N")
    """The blower's jet thrust in N (none: the simulator's calibrated 2 N)."""

    def __post_init__(self) -> None:
        check_choice("task", self.task, ASSET_KINDS)
        check_range("resolution", self.resolution, lo=16, hi=200)
        object.__setattr__(self, "contact", task_contact(self.task, self.contact))
        check_choice("grip", self.grip, GRIP_MODELS)
        if self.thrust is not None:
            check_range("thrust", self.thrust, lo=0.0, hi=1000.0)

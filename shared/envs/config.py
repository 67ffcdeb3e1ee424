"""The simulated cell's settings: which cloths, at what resolution, with which contact model.

Usage::

    cfg = EnvConfig(task="xlarge-rect")          # contact "auto" is stored resolved: "particle"
    env = UnfoldEnv(cfg)

Every command that simulates takes these as flags (``--task``, ``--resolution``, ``--contact``,
``--grip``, ``--thrust``, ``--bending``, ``--spacing``); their defaults live here and nowhere else.
"""

from __future__ import annotations

from dataclasses import dataclass

from shared.options import opt
from shared.sim.bag import BAGS
from shared.sim.catalog import ASSET_KINDS, CONTACT_AUTO, RECT_KINDS, SPACING_RANGE, task_contact
from shared.sim.config import CONTACT_MODELS, DEFAULT_RESOLUTION, GRIP_MODELS
from shared.validation import check_choice, check_range

BAG_TASKS = tuple(BAGS)
"""The bag cell's tasks (shared.envs.bag): the paper's training bag and its three test bags."""
TASKS = (*ASSET_KINDS, *BAG_TASKS)

MAX_STEPS = 5
"""Interaction steps per episode (the paper: 5)."""
NUM_BLOWS = 4
"""Blow steps per grasp (the paper: 4)."""


@dataclass(frozen=True)
class EnvConfig:
    task: str = opt("normal-rect", choices=TASKS)
    """The cloth family (shared.sim.catalog): normal-rect (training), large-rect,
    xlarge-rect, shirt, dress; or a bag (shared.envs.bag: bag-train, bag-small, bag-yellow,
    bag-blue), for the commands that run the bag cell (actor, launch with --stage bag)."""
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
    bending: float | None = opt(None, metavar="N_M")
    """The fabric's bending rigidity in N m (none: the simulator's 50 uN m, heavy cotton;
    docs/simulator.md, "Crumpled starts": 1.5e-6 at --resolution 64 crumples the rectangles
    as tightly as the paper's)."""

    spacing: float | None = opt(None, metavar="M")
    """The rectangles' particle spacing in m, the same for every size (none: --resolution
    particles along the longest edge, whatever the size); the original code's is 0.01 (a
    Large Rect 40-75 particles a side, an X-Large 80-95: docs/simulator.md, "Crumpled starts").
    Not for the garments or the bags."""

    def __post_init__(self) -> None:
        check_choice("task", self.task, TASKS)
        check_range("resolution", self.resolution, lo=16, hi=200)
        if self.spacing is not None:
            if self.task not in RECT_KINDS:
                raise ValueError(f"spacing = {self.spacing!r} with task = {self.task!r}: only "
                                 f"the rectangles take a particle spacing "
                                 f"({', '.join(RECT_KINDS)})")  # fmt: skip
            check_range("spacing", self.spacing, lo=SPACING_RANGE[0], hi=SPACING_RANGE[1])
        if self.is_bag:  # the bag's own mesh and contact (shared.sim.bag)
            object.__setattr__(self, "contact", "triangle")
        else:
            object.__setattr__(self, "contact", task_contact(self.task, self.contact))
        check_choice("grip", self.grip, GRIP_MODELS)
        if self.thrust is not None:
            check_range("thrust", self.thrust, lo=0.0, hi=1000.0)
        if self.bending is not None:
            check_range("bending", self.bending, lo=1e-9, hi=1e-2)

    @property
    def is_bag(self) -> bool:
        return self.task in BAG_TASKS


def make_env(cfg: EnvConfig):
    """The simulated cell of ``cfg.task``: the unfolding cell (``UnfoldEnv``) for a cloth, the
    bag cell (``BagEnv``, with its own mesh, contact and thrust) for a bag."""
    if cfg.is_bag:
        from shared.envs.bag import BagEnv

        return BagEnv(cfg.task)
    from shared.envs.unfold import UnfoldEnv

    return UnfoldEnv(cfg)


def bag_stage(env: EnvConfig, stage: str) -> str:
    """The learning stage a run of ``env`` takes: a bag task learns the bag network (the
    default stage ``both`` becomes ``bag``); a cloth cannot learn it. Refused naming both."""
    if env.is_bag and stage == "both":
        return "bag"
    if env.is_bag != (stage == "bag"):
        raise ValueError(
            f"stage = {stage!r} with task = {env.task!r}: "
            + ("a bag task learns the bag network (stage bag)" if env.is_bag
               else "stage 'bag' needs a bag task (bag-train, bag-small, bag-yellow, bag-blue)")
        )  # fmt: skip
    return stage

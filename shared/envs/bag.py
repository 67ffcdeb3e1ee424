"""The bag-opening task (the paper's sections III, IV-D and V-C) on the simulated bag.

Usage::

    task = BagTask("bag-train")
    ep = run_bag_episode(task, "dextairity-fixed", seed=1_000_000)
    ep.success, ep.normalized_area, ep.areas          # per blow: the side camera's mean area

An episode: the closed bag hangs from the two grippers at a grip drawn from the seed
(``GraspPose.draw``: the mouth's centre in the paper's 0.2 x 0.14 m box, the spacing in
[l - 0.05, l], a tilt of 0-30 deg). Each blow moves the nozzle to its pose, blows for
``BLOW_ON_S`` and then, still blowing, the side camera's bag area is averaged over
``MEASURE_S`` at ``FPS`` (the paper's 2 s + 2 s at 20 fps); the bag is open when that average
reaches the bag's threshold (``open_threshold``); up to ``MAX_BLOWS`` blows, stopping once
open. The methods (the paper's names):

- ``dextairity-fixed``: every blow at ``FIXED_BLOW``.
- ``dextairity``: the learned closed-loop blow: before every blow the policy scores candidate
  poses on the top camera's depth (``observe``) and blows at the best.
- ``shake``: no air; the grippers rock the bag back and forth along y (the paper rotates the
  last joint; the simulated grippers translate, so the rocking is their fingertips' motion,
  ``SHAKE_AMPLITUDE`` at ``SHAKE_HZ`` for ``SHAKE_S``) and the largest area seen counts.

"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field
from typing import Protocol

import numpy as np
import numpy.typing as npt

from shared.sim.bag import (
    BAG_THRUST,
    BAGS,
    BagAirConfig,
    BagScene,
    BlowAction,
    bag_spec,
    open_area,
    open_threshold,
)
from shared.sim.config import RenderConfig
from shared.sim.render import Cameras

BAG_TASKS = tuple(BAGS)
BAG_METHODS = ("shake", "dextairity-fixed", "dextairity")
"""``dextairity`` (the learned closed-loop blow) needs a policy (``shared.policies.bag``)."""
TOP_VIEW = RenderConfig(workspace=0.64, resolution=64)
"""The policy's top-down depth image: 0.64 m square over the grasp box, 1 cm pixels."""
MAX_BLOWS = 4
"""The paper: up to four blows, or until the bag is open."""
BLOW_ON_S = 2.0
"""Seconds of blowing at a pose before the area is measured (the paper: 2 s)."""
MEASURE_S = 2.0
"""Seconds the side camera's area is averaged over, still blowing (the paper: 2 s)."""
FPS = 20.0
"""Side-camera frames per second of the measurement (the paper: 20)."""
FIXED_BLOW = BlowAction(p_y=-0.35, p_z=0.85, r_x=math.radians(-40.0))
"""The fixed blow: the best of 24 poses (p_y in {-0.5, -0.35} m, p_z in {0.55, 0.7, 0.85} m,
r_x in {-60, -40, -20, 0} deg) at the training bag's reference grip (docs/simulator.md)."""
SHAKE_S = 4.0
SHAKE_AMPLITUDE = 0.08
"""m of the grippers' back-and-forth along y (a 30 deg turn of the wrist at ~0.15 m)."""
SHAKE_HZ = 1.0


@dataclass
class BagEpisode:
    """One episode's record (what a results file keeps per episode)."""

    task: str
    method: str
    seed: int
    threshold: float
    """The bag's open threshold, m^2 of side-camera area."""
    grip: dict[str, float]
    areas: list[float] = field(default_factory=list)
    """The measured area after each blow (shake: the largest area seen), m^2."""
    actions: list[tuple[float, float, float]] = field(default_factory=list)
    """Each blow's (p_y, p_z, r_x)."""
    start_area: float = 0.0
    cpu_s: float = 0.0

    @property
    def success(self) -> bool:
        return bool(self.areas) and max(self.areas) >= self.threshold

    @property
    def opened_at(self) -> int | None:
        """The blow (1-based) after which the bag was first open, or None."""
        for k, a in enumerate(self.areas):
            if a >= self.threshold:
                return k + 1
        return None

    @property
    def normalized_area(self) -> float:
        """The paper's min(A / A-hat, 1) of the episode's last measurement."""
        return min(self.areas[-1] / self.threshold, 1.0) if self.areas else 0.0

    def to_dict(self) -> dict[str, object]:
        d = asdict(self)
        d.update(success=self.success, opened_at=self.opened_at,
                 normalized_area=self.normalized_area)  # fmt: skip
        return d


class BagTask:
    """A bag of ``BAGS`` in the simulated cell; ``reset`` hangs a new one from a seed."""

    def __init__(
        self, bag: str, air: BagAirConfig | None = None, thrust_n: float = BAG_THRUST
    ) -> None:
        self.spec = bag_spec(bag)
        self.air = air or BagAirConfig()
        self.thrust_n = float(thrust_n)
        self.scene: BagScene | None = None
        self._top_cams = Cameras(TOP_VIEW)

    def observe(self) -> npt.NDArray[np.float32]:
        """The top camera's heights (m above the table; 0 where it sees only the table) over
        ``TOP_VIEW``: the policy's input, (64, 64)."""
        sc = self._scene()
        cams = self._top_cams
        view = cams.top(sc.sim.positions(0), sc.sim.triangles(0), sc.spec.color)
        return np.where(view.mask, cams.config.camera_height - view.depth, 0.0).astype(np.float32)

    @property
    def threshold(self) -> float:
        return open_threshold(self.spec)

    @property
    def closed_area(self) -> float:
        return open_area(self.spec)[0]

    def reset(self, seed: int) -> BagScene:
        self.scene = BagScene(self.spec, seed=int(seed), air=self.air, thrust_n=self.thrust_n)
        return self.scene

    def _scene(self) -> BagScene:
        if self.scene is None:
            raise RuntimeError("BagTask: reset(seed) first")
        return self.scene

    def blow(self, action: BlowAction) -> float:
        """The nozzle to ``action``'s pose, ``BLOW_ON_S`` of air, then the area averaged over
        ``MEASURE_S`` (m^2), still blowing; the blower is off afterwards."""
        sc = self._scene()
        sc.set_blower(None)
        sc.set_blower(action)
        sc.run(BLOW_ON_S)
        area = sc.measure(MEASURE_S, FPS)
        sc.set_blower(None)
        return area

    def shake(self) -> float:
        """Rock the bag along y for ``SHAKE_S``; the largest area the side camera saw (m^2)."""
        sc = self._scene()
        sim = sc.sim
        start = [sim.gripper_position(0, g) for g in range(2)]
        every = max(1, int(round(1.0 / (FPS * sim.config.dt))))
        frames = int(round(SHAKE_S / sim.config.dt))
        best = sc.side_area()
        for f in range(1, frames + 1):
            dy = SHAKE_AMPLITUDE * math.sin(2.0 * math.pi * SHAKE_HZ * f * sim.config.dt)
            for g in range(2):
                sim.move_gripper(0, g, start[g] + np.array([0.0, dy, 0.0]))
            sc.step(1)
            if f % every == 0:
                best = max(best, sc.side_area())
        return best


class BagChooser(Protocol):
    """What the learned method asks before each blow (``shared.policies.bag.BagPolicy``)."""

    def choose(
        self, heights: npt.NDArray[np.float32], rng: np.random.Generator
    ) -> tuple[BlowAction, dict[str, object]]: ...


def run_bag_episode(
    task: BagTask,
    method: str,
    seed: int,
    policy: BagChooser | None = None,
    rng: np.random.Generator | None = None,
    keep: list | None = None,
    max_blows: int = MAX_BLOWS,
) -> BagEpisode:
    """One episode of ``method`` (``BAG_METHODS``) on a bag hung from ``seed``. ``dextairity``
    asks ``policy`` before every blow (its top-down heights); ``keep`` (a list) receives each
    blow's (heights, action, open) for training. At most ``max_blows`` blows."""
    if method not in BAG_METHODS:
        raise ValueError(f"method = {method!r}: the bag task has {list(BAG_METHODS)}")
    if method == "dextairity" and policy is None:
        raise ValueError("method 'dextairity' needs a policy (a trained bag network)")
    rng = rng if rng is not None else np.random.default_rng(seed)
    t0 = time.process_time()
    sc = task.reset(seed)
    ep = BagEpisode(
        task=task.spec.name, method=method, seed=int(seed), threshold=task.threshold,
        grip=asdict(sc.pose), start_area=sc.side_area(),
    )  # fmt: skip
    if method == "shake":
        ep.areas.append(task.shake())
    else:
        for _ in range(max_blows):
            heights = task.observe() if (policy is not None or keep is not None) else None
            action = FIXED_BLOW
            if method == "dextairity":
                action, _info = policy.choose(heights, rng)
            ep.actions.append(action.as_tuple())
            ep.areas.append(task.blow(action))
            opened = ep.areas[-1] >= ep.threshold
            if keep is not None:
                keep.append((heights, action.as_tuple(), opened))
            if opened:
                break
    ep.cpu_s = time.process_time() - t0
    return ep

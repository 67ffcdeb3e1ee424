"""The bag-opening task (the paper's sections III, IV-D and V-C) on the simulated bag.

Usage::

    env = BagEnv("bag-train")
    ep = run_bag_episode(env, "dextairity-fixed", seed=1_000_000)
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
  poses on the top camera's heights (``heights`` of the observation) and blows at the best.
- ``shake``: no air; the grippers rock the bag back and forth along y (the paper rotates the
  last joint; the simulated grippers translate, so the rocking is their fingertips' motion,
  ``SHAKE_AMPLITUDE`` at ``SHAKE_HZ`` for ``SHAKE_S``) and the largest area seen counts.

"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Protocol

import numpy as np
import numpy.typing as npt

from shared.envs.contract import (
    Action,
    ActionSpec,
    ArraySpec,
    BagBlow,
    Environment,
    EpisodeInterrupted,
    Observation,
    ObservationSpec,
    Shake,
    StepResult,
)
from shared.envs.episode import Decision, Step
from shared.sim.bag import (
    BAG_THRUST,
    BLOW_BOX,
    BagAirConfig,
    BagScene,
    BlowAction,
    bag_spec,
    open_area,
    open_threshold,
)
from shared.sim.config import RenderConfig
from shared.sim.render import Cameras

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
    robot_s: float = 0.0
    """Seconds the actions took on the arms (blowing and measuring; shaking)."""
    notes: dict[str, str] = field(default_factory=dict)
    """What the cell keeps with the episode (a robot cell: who hung the bag, when, the grip)."""
    ended: str = ""
    """Why the episode ended early ("" when it did not): a blow the cell refused, or a stop."""
    interrupted: bool = False
    """A robot cell stopped in the middle of an action (the episode is not trained on)."""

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

    # What the source loop reports of an episode (shared.acting.source), in coverage terms:
    # a bag's coverage is its side area over its open threshold.
    @property
    def coverage(self) -> list[float]:
        """The side area over the threshold at the start and after every blow (or shake)."""
        return [a / self.threshold for a in [self.start_area, *self.areas]]

    @property
    def final(self) -> float:
        return self.coverage[-1]

    def end_fields(self) -> dict[str, object]:
        """The EpisodeEnd fields (shared.schema.messages.encode_episode_end): coverage per
        blow, in one interaction step."""
        return {"method": self.method, "task": self.task, "seed": self.seed,
                "coverage": self.coverage, "blow_coverage": self.coverage[1:],
                "held_coverage": self.coverage[:1], "ended": self.ended, "cpu_s": self.cpu_s,
                "robot_s": self.robot_s, "notes": dict(self.notes)}  # fmt: skip


def bag_action_spec() -> ActionSpec:
    """The bag cell's actions: a blow inside ``BLOW_BOX``, or shake."""
    return ActionSpec(image=(TOP_VIEW.resolution,) * 2, blow_px=0.0, blow_rz=0.0,
                      kinds=("bag-blow", "shake"), bag_box=BLOW_BOX)  # fmt: skip


def heights(obs: Observation, camera: Cameras) -> npt.NDArray[np.float32]:
    """The top camera's heights (m above the table; 0 where it sees only the table): the bag
    policy's input."""
    return np.where(obs.mask, camera.config.camera_height - obs.depth, 0.0).astype(np.float32)


class BagEnv(Environment):
    """A bag of ``BAGS`` in the simulated cell, behind the environment contract
    (``shared.envs.contract``): ``reset(seed)`` hangs a new one from the seed's grip, ``step``
    runs a ``BagBlow`` or ``Shake``; an observation is the top camera over ``TOP_VIEW`` and
    its coverage the side camera's last measured area over the bag's open threshold."""

    def __init__(
        self, bag: str, air: BagAirConfig | None = None, thrust_n: float = BAG_THRUST
    ) -> None:
        self.spec = bag_spec(bag)
        self.air = air or BagAirConfig()
        self.thrust_n = float(thrust_n)
        self.scene: BagScene | None = None
        self._top_cams = Cameras(TOP_VIEW)
        self._spec = bag_action_spec()
        self._closed = False
        self.area = 0.0
        """The side camera's last measured bag area, m^2."""

    # ------------------------------------------------------------------ the contract
    @property
    def task(self) -> str:
        return self.spec.name

    def observation_spec(self) -> ObservationSpec:
        r = TOP_VIEW.resolution
        return ObservationSpec(rgb=ArraySpec((r, r, 3), np.uint8),
                               depth=ArraySpec((r, r), np.float32),
                               mask=ArraySpec((r, r), np.bool_), coverage=(0.0, 4.0))  # fmt: skip

    def action_spec(self) -> ActionSpec:
        return self._spec

    @property
    def camera(self) -> Cameras:
        return self._top_cams

    @property
    def holding(self) -> bool:
        return self.scene is not None  # the grippers hold the bag's mouth all episode

    def reset(self, seed: int) -> Observation:
        if self._closed:
            raise RuntimeError("BagEnv is closed")
        self.scene = BagScene(self.spec, seed=int(seed), air=self.air, thrust_n=self.thrust_n)
        self.area = self.scene.side_area()
        return self.observe()

    def observe(self) -> Observation:
        sc = self._scene()
        view = self._top_cams.top(sc.sim.positions(0), sc.sim.triangles(0), sc.spec.color)
        return Observation(rgb=view.rgb, depth=view.depth, mask=view.mask,
                           coverage=self.area / self.threshold)  # fmt: skip

    def check(self, action: Action) -> str | None:
        self._spec.validate(action)
        return None  # the blower arm reaches the whole blow box; a shake is always possible

    def step(self, action: Action) -> StepResult:
        self.check(action)
        if isinstance(action, Shake):
            areas, seconds = self._shake(), SHAKE_S
            self.area = max(areas)
            executed: dict[str, object] = {"areas": areas, "area": self.area}
        else:
            areas, seconds = self._blow(BlowAction(*action.as_tuple())), BLOW_ON_S + MEASURE_S
            self.area = float(np.mean(areas))
            executed = {"pose": action.as_tuple(), "areas": areas, "area": self.area}
        obs = self.observe()
        return StepResult(obs, executed=executed, coverage=obs.coverage,
                          flat_area=self.threshold, seconds=seconds)  # fmt: skip

    def close(self) -> None:
        self.scene, self._closed = None, True

    # ------------------------------------------------------------------ the bag
    @property
    def threshold(self) -> float:
        return open_threshold(self.spec)

    @property
    def closed_area(self) -> float:
        return open_area(self.spec)[0]

    @property
    def grip(self) -> dict[str, float]:
        """The grip the seed drew (the mouth's centre, spacing, tilt)."""
        return asdict(self._scene().pose)

    def side_image(self) -> npt.NDArray[np.uint8]:
        """The side camera's colour image now (what the area is measured on)."""
        sc = self._scene()
        return sc.cameras.side(sc.sim.positions(0), sc.sim.triangles(0), sc.spec.color).rgb

    def _scene(self) -> BagScene:
        if self.scene is None:
            raise RuntimeError("BagEnv: reset(seed) first")
        return self.scene

    def _blow(self, action: BlowAction) -> list[float]:
        """The nozzle to ``action``'s pose, ``BLOW_ON_S`` of air, then the area at ``FPS`` over
        ``MEASURE_S`` (m^2), still blowing; the blower is off afterwards."""
        sc = self._scene()
        sc.set_blower(None)
        sc.set_blower(action)
        sc.run(BLOW_ON_S)
        areas = sc.measure_series(MEASURE_S, FPS)
        sc.set_blower(None)
        return areas

    def _shake(self) -> list[float]:
        """Rock the bag along y for ``SHAKE_S``; the side camera's areas (m^2), the first before
        the rocking."""
        sc = self._scene()
        sim = sc.sim
        start = [sim.gripper_position(0, g) for g in range(2)]
        every = max(1, int(round(1.0 / (FPS * sim.config.dt))))
        frames = int(round(SHAKE_S / sim.config.dt))
        areas = [sc.side_area()]
        for f in range(1, frames + 1):
            dy = SHAKE_AMPLITUDE * math.sin(2.0 * math.pi * SHAKE_HZ * f * sim.config.dt)
            for g in range(2):
                sim.move_gripper(0, g, start[g] + np.array([0.0, dy, 0.0]))
            sc.step(1)
            if f % every == 0:
                areas.append(sc.side_area())
        return areas


class BagChooser(Protocol):
    """What the learned method asks before each blow (``shared.policies.bag.BagPolicy``, or
    ``LearnedPolicy`` with the bag network): the blow to make on what the top camera shows."""

    def bag_blow(
        self, env: Environment, obs: Observation, rng: np.random.Generator
    ) -> Decision: ...


Transition = Callable[[str, Observation, Decision, float], None]
"""on_transition("bag", observation before, decision, 1.0 if open after the blow else 0.0)."""


def fixed_blow() -> Decision:
    return Decision(BagBlow(*FIXED_BLOW.as_tuple()))


def run_bag_episode(
    env: BagEnv,
    method: str,
    seed: int,
    policy: BagChooser | None = None,
    rng: np.random.Generator | None = None,
    max_blows: int = MAX_BLOWS,
    on_transition: Transition | None = None,
    on_step: Callable[[Step], None] | None = None,
) -> BagEpisode:
    """One episode of ``method`` (``BAG_METHODS``) on ``env`` from ``env.reset(seed)``: shake
    once, or blow up to ``max_blows`` times until open (``dextairity`` asks ``policy`` before
    every blow). ``on_transition`` sees every blow with its label (open after it) and
    ``on_step`` every action (for viewers), both as it is done."""
    if method not in BAG_METHODS:
        raise ValueError(f"method = {method!r}: the bag task has {list(BAG_METHODS)}")
    if method == "dextairity" and policy is None:
        raise ValueError("method 'dextairity' needs a policy (a trained bag network)")
    emit = on_transition or (lambda *a: None)
    show = on_step or (lambda s: None)
    rng = rng if rng is not None else np.random.default_rng(seed)
    t0 = time.process_time()
    obs = env.reset(seed)
    spec = env.action_spec()
    ep = BagEpisode(
        task=env.task, method=method, seed=int(seed), threshold=env.threshold, grip=env.grip,
        start_area=env.area,
    )  # fmt: skip
    ep.notes = dict(env.notes())
    try:
        _bag_steps(env, method, policy, rng, max_blows, emit, show, on_step, obs, spec, ep)
    except EpisodeInterrupted as e:
        # A robot cell stopped mid-action: the blow under way reports nothing.
        ep.ended, ep.interrupted = f"interrupted: {e}", True
    ep.cpu_s = time.process_time() - t0
    return ep


def _bag_steps(env, method, policy, rng, max_blows, emit, show, on_step, obs, spec, ep) -> None:
    """The actions of run_bag_episode; a refused one ends the episode (``ep.ended``)."""
    if method == "shake":
        res = env.step(Shake())
        if res.refused:
            ep.ended = f"refused: {res.refused}"
            return
        ep.areas.append(res.executed["area"])
        ep.robot_s += res.seconds
        show(Step("shake", 0, 0, obs, Decision(Shake()), res.coverage,
                  areas=res.executed["areas"], threshold=ep.threshold,
                  side=env.side_image() if on_step else None))  # fmt: skip
    else:
        for b in range(max_blows):
            d = policy.bag_blow(env, obs, rng) if method == "dextairity" else fixed_blow()
            res = env.step(d.action)
            if res.refused:
                ep.ended = f"refused: {res.refused}"
                return
            ep.robot_s += res.seconds
            ep.actions.append(d.action.as_tuple())
            ep.areas.append(res.executed["area"])
            opened = ep.areas[-1] >= ep.threshold
            emit("bag", obs, d, 1.0 if opened else 0.0)
            show(Step("bag-blow", 0, b, obs, d, res.coverage,
                      blow_action=tuple(float(x) for x in spec.bag_normalised(d.action)),
                      areas=res.executed["areas"], threshold=ep.threshold,
                      side=env.side_image() if on_step else None))  # fmt: skip
            obs = res.observation
            if opened:
                break

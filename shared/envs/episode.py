"""Methods of the paper's Table I as policies over UnfoldEnv, and one episode of each.

Usage::

    result = run_episode("dextairity-fixed", "xlarge-rect", seed=1_000_000)
    result.coverage          # [start, after step 1, ...]; result.blows: coverage per blow step

Methods (with the paper's heuristic policies; ``policy=`` plugs in learned ones, see
shared.policies.learned):
- ``dextairity-fixed``: heuristic grasp (the farthest of 100 random pairs of cloth pixels, as an
  edge-coincident grasp), lift and stretch, 4 blow steps with the fixed blow (middle, facing
  forward), place.
- ``flingbot-plus``: the same grasp, then FlingBot's fling.
- ``flingbot``: the heuristic pair as FlingBot's (center, angle, width) grasp, then the fling.
- ``pick-place``: one arm drags a cloth pixel far from the cloth's centre outward.
- ``dextairity``: the learned grasp and blow networks; refused without a ``policy``.
Random policies for every action space are in ``random_*``.
An episode has at most 5 interaction steps and ends early when a grasp is impossible.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt

from shared.envs.sensing import heuristic_grasp_points
from shared.envs.unfold import (
    BLOW_PX,
    BLOW_RZ,
    Observation,
    UnfoldEnv,
    blower_pose,
    grasp_action,
)
from shared.sim.catalog import CONTACT_AUTO, task_contact
from shared.sim.cloth import SimulationDiverged
from shared.sim.config import SimConfig

METHODS = ("pick-place", "flingbot", "flingbot-plus", "dextairity-fixed", "dextairity")
TEST_SEED0 = 1_000_000
"""Held-out test seeds start here; training uses seeds below it."""
MAX_STEPS = 5
NUM_BLOWS = 4


def check_method(method: str, learned: bool = False) -> None:
    """Refuse an unknown method, and 'dextairity' without trained networks (``learned``)."""
    if method not in METHODS:
        raise ValueError(f"method = {method!r}: expected one of {list(METHODS)}")
    if method == "dextairity" and not learned:
        raise ValueError(
            "method = 'dextairity' needs the trained grasp and blow networks: train them with "
            "`dextairity train --method dextairity --in-process --run RUN` and pass "
            "`--checkpoint RUN`; use 'dextairity-fixed' for the heuristic grasp with the fixed "
            "blow"
        )


@dataclass
class EpisodeResult:
    method: str
    task: str
    seed: int
    coverage: list[float] = field(default_factory=list)
    """Coverage at the start and after every interaction step."""
    blows: list[list[float]] = field(default_factory=list)
    """Per interaction step, the coverage after each blow step (blowing methods)."""
    ended: str = ""
    """Why the episode ended before MAX_STEPS ("" if it did not)."""
    stopped: bool = False
    """It ended because the policy chose to stop (``ended`` says why), not for want of a grasp."""
    cpu_s: float = 0.0
    robot_s: float = 0.0

    @property
    def final(self) -> float:
        return self.coverage[-1]

    @property
    def delta(self) -> float:
        return self.coverage[-1] - self.coverage[0]

    def to_dict(self) -> dict[str, object]:
        return asdict(self) | {"final": self.final, "delta": self.delta}

    def end_fields(self) -> dict[str, object]:
        """The EpisodeEnd fields this result fills (shared.schema.messages.encode_episode_end);
        the sender adds the episode number, its counts and ``complete``."""
        return {
            "method": self.method,
            "task": self.task,
            "seed": self.seed,
            "coverage": self.coverage,
            "blow_coverage": [c for b in self.blows for c in b],
            "ended": self.ended,
            "cpu_s": self.cpu_s,
            "robot_s": self.robot_s,
        }


# ------------------------------------------------------------------------------- policies
@dataclass(frozen=True)
class Decision:
    """A policy's action for one primitive, and what a learner needs to learn from it."""

    action: tuple[Any, ...]
    """The primitive's arguments: grasp (pixel, angle); blow (px, rz); fling (pixel, angle,
    width or None); pick_place (pick, place)."""
    record: dict[str, Any] | None = None
    """The network's view of the action (e.g. rotation and pixel), None for a heuristic one."""
    info: dict[str, Any] | None = None
    """Why, for viewers: ``policy`` ("learned" or "explore"), the chosen map ``values``,
    ``predicted`` coverage, blow ``candidates`` and ``scores``; None for a heuristic one."""


@dataclass(frozen=True)
class Step:
    """One primitive as a viewer shows it (see shared.viz): what the camera saw before it, the
    decision, and the geometry in top-down image pixels."""

    kind: str
    """"grasp", "blow", "fling" or "pick"."""
    step: int
    """The interaction step, from 0."""
    blow: int
    """The blow step within it, from 0; -1 for the grasp, fling or pick itself."""
    obs: Observation
    decision: Decision
    coverage: float
    """After the action and what follows it (a grasp: its blows and the place; its label)."""
    points: npt.NDArray[np.float64] | None = None
    """(2, 2) pixels: the two grasp points, or pick-and-place's from and to."""
    blower: npt.NDArray[np.float64] | None = None
    """(2, 2) pixels: the nozzle and where its jet points 0.3 m ahead."""


class Policy(Protocol):
    """Chooses the action of each primitive; None: no action possible (the episode ends)."""

    def grasp(
        self, env: UnfoldEnv, obs: Observation, rng: np.random.Generator
    ) -> Decision | None: ...

    def blow(self, env: UnfoldEnv, obs: Observation, rng: np.random.Generator) -> Decision: ...

    def fling(
        self, env: UnfoldEnv, obs: Observation, rng: np.random.Generator
    ) -> Decision | None: ...

    def pick_place(
        self, env: UnfoldEnv, obs: Observation, rng: np.random.Generator
    ) -> Decision | None: ...


def random_grasp(env: UnfoldEnv, rng: np.random.Generator) -> tuple[tuple[float, float], float]:
    """A random cloth pixel and a random angle (edge-coincident action space)."""
    mask = env.observe().mask
    vs, us = np.nonzero(mask)
    k = int(rng.integers(len(us)))
    return (float(us[k]), float(vs[k])), float(rng.uniform(0.0, math.pi))


def random_blow(rng: np.random.Generator) -> tuple[float, float]:
    return float(rng.uniform(-BLOW_PX, BLOW_PX)), float(rng.uniform(-BLOW_RZ, BLOW_RZ))


def random_pick_place(env: UnfoldEnv, rng: np.random.Generator):
    mask = env.observe().mask
    vs, us = np.nonzero(mask)
    k = int(rng.integers(len(us)))
    r = env.cams.config.resolution
    return (float(us[k]), float(vs[k])), (float(rng.uniform(0, r)), float(rng.uniform(0, r)))


def heuristic_pick_place(env: UnfoldEnv, rng: np.random.Generator):
    """Pick one of the 100 cloth pixels farthest from the cloth's centre, place it 1.5x as far
    out (within the image)."""
    mask = env.observe().mask
    vs, us = np.nonzero(mask)
    cu, cv = us.mean(), vs.mean()
    d = (us - cu) ** 2 + (vs - cv) ** 2
    far = np.argsort(d)[-100:]
    k = int(far[rng.integers(len(far))])
    r = env.cams.config.resolution - 1
    pu = float(np.clip(cu + 1.5 * (us[k] - cu), 0, r))
    pv = float(np.clip(cv + 1.5 * (vs[k] - cv), 0, r))
    return (float(us[k]), float(vs[k])), (pu, pv)


class HeuristicPolicy:
    """The paper's heuristics: the farthest of 100 random pairs of cloth pixels as the grasp
    (edge-coincident; for FlingBot as centre, angle and width), the fixed blow (middle, facing
    forward), and the outward drag for pick-and-place. The grasp is the farthest pair whose
    grasp the cell can execute (both points reachable, see UnfoldEnv.check_grasp); None only
    when none of the 100 is."""

    def __init__(self, method: str = "dextairity-fixed") -> None:
        self.method = method

    def pair_action(self, env: UnfoldEnv, pts, fling: bool) -> tuple[Any, ...]:
        """The grasp (pixel, angle) or fling (pixel, angle, width or None) of a point pair."""
        pixel, angle = grasp_action(env.cams, pts)
        if not fling:
            return pixel, angle
        if self.method != "flingbot":
            return pixel, angle, None
        # FlingBot's parameters: the centre between the points, the angle, the width.
        width = float(np.linalg.norm(pts[1][:2] - pts[0][:2]))
        mid = env.cams.world_to_top_pixel(0.5 * (pts[0][:2] + pts[1][:2]))
        return (float(mid[0]), float(mid[1])), angle, min(max(width, 0.1), 1.2)

    def _decide(
        self, env: UnfoldEnv, obs: Observation, rng: np.random.Generator, fling: bool
    ) -> Decision | None:
        """The action of the farthest sampled pair whose grasp the env would execute: the
        points grasp / fling would close on (edge-coincident, or FlingBot's explicit width) are
        on the cloth and both arms reach them (UnfoldEnv.check_grasp on ``obs``)."""

        def executable(pts) -> bool:
            act = self.pair_action(env, pts, fling)
            return not env.check_grasp(act[0], act[1], act[2] if fling else None, obs=obs)

        pts = heuristic_grasp_points(env.cams, env.sim, rng, accept=executable)
        return None if pts is None else Decision(self.pair_action(env, pts, fling))

    def grasp(self, env: UnfoldEnv, obs: Observation, rng: np.random.Generator) -> Decision | None:
        return self._decide(env, obs, rng, fling=False)

    def blow(self, env: UnfoldEnv, obs: Observation, rng: np.random.Generator) -> Decision:
        return Decision((0.0, 0.0))

    def fling(self, env: UnfoldEnv, obs: Observation, rng: np.random.Generator) -> Decision | None:
        return self._decide(env, obs, rng, fling=True)

    def pick_place(
        self, env: UnfoldEnv, obs: Observation, rng: np.random.Generator
    ) -> Decision | None:
        return Decision(heuristic_pick_place(env, rng))


Transition = Callable[[str, Observation, Decision, float], None]
StepViewer = Callable[[Step], None]
"""on_transition(kind, observation before, decision, coverage after): kind is "grasp" (coverage
at the end of its blows), "blow" (after that blow step), "fling" or "pick" (after settling)."""


# ------------------------------------------------------------------------------- episodes
def run_episode(
    method: str,
    task: str,
    seed: int,
    resolution: int = 40,
    max_steps: int = MAX_STEPS,
    policy: Policy | None = None,
    on_transition: Transition | None = None,
    on_step: StepViewer | None = None,
    contact: str = CONTACT_AUTO,
    grip: str = "patch",
) -> EpisodeResult:
    """One episode of ``method`` on the cloth of ``task`` drawn from ``seed``: the heuristic
    policy unless ``policy`` is given; ``on_transition`` sees every labelled action and
    ``on_step`` every primitive (for viewers), both once its step is over. ``contact``: the
    simulator's self-collision model (SimConfig.contact; ``"auto"``: the task's,
    ``task_contact``); ``grip``: what a gripper holds
    (SimConfig.grip)."""
    check_method(method, learned=policy is not None)
    policy = policy or HeuristicPolicy(method)
    emit = on_transition or (lambda *a: None)
    show = on_step or (lambda s: None)
    c0 = time.process_time()
    env = UnfoldEnv(
        task,
        seed=seed,
        resolution=resolution,
        sim_config=SimConfig(contact=task_contact(task, contact), grip=grip),
    )
    rng = np.random.default_rng([seed, METHODS.index(method)])
    out = EpisodeResult(method, task, seed)
    out.coverage.append(env.reset().coverage)
    try:
        _steps(env, method, policy, emit, show, rng, out, max_steps)
    except SimulationDiverged as e:
        # Rare: the solver blew up. Nothing after the last good observation is reported.
        out.ended = f"simulation diverged: {e}"
    out.cpu_s = time.process_time() - c0
    out.robot_s = env.robot_seconds
    env.cell.close()
    return out


def _pixels(env: UnfoldEnv, points) -> npt.NDArray[np.float64] | None:
    if points is None:
        return None
    return env.cams.world_to_top_pixel(np.array([np.asarray(p, np.float64)[:2] for p in points]))


def stop_reason(policy: Policy, d: Decision | None, coverage: float) -> str:
    """Why a policy that may stop (``policy.stop``) ends the episode instead of executing
    ``d``: its network predicts the coverage after the step (its training label: after a
    grasp's blows and place, a fling's or a pick's settling) below the
    ``coverage`` the cloth has now. "" to go on. The paper's policy ends an episode the same
    way, by choosing a pivot off the cloth (which leaves the coverage as it is)."""
    if not getattr(policy, "stop", False) or d is None or not d.info:
        return ""
    predicted = d.info.get("predicted")
    if d.info.get("policy") != "learned" or predicted is None or predicted >= coverage:
        return ""
    return f"stopped: predicted coverage {predicted:.3f} below the current {coverage:.3f}"


def _steps(env, method, policy, emit, show, rng, out, max_steps) -> None:
    """The interaction steps of run_episode (one grasp and what follows it each)."""
    for i in range(max_steps):
        obs = env.observe()
        if method == "pick-place":
            d, kind = policy.pick_place(env, obs, rng), "pick"
        elif method in ("flingbot", "flingbot-plus"):
            d, kind = policy.fling(env, obs, rng), "fling"
        else:
            d, kind = policy.grasp(env, obs, rng), "grasp"
        why = stop_reason(policy, d, obs.coverage)
        if why:
            out.ended, out.stopped = why, True
            break
        if kind == "pick":
            res = env.pick_place(*d.action) if d else None
        elif kind == "fling":
            res = env.fling(*d.action) if d else None
        else:
            res = env.grasp(*d.action) if d else None
            if res is not None and res.ok:
                seen, blows, labelled, shown = env.observe(), [], [], []
                for b in range(NUM_BLOWS):
                    bd = policy.blow(env, seen, rng)
                    after = env.blow(*bd.action)
                    labelled.append(("blow", seen, bd, after.coverage))
                    nozzle = _pixels(env, blower_pose(*bd.action))
                    shown.append(Step("blow", i, b, seen, bd, after.coverage, blower=nozzle))
                    seen = after
                    blows.append(after.coverage)
                placed = env.place().coverage
                # Reported once the step is over: a step cut by a divergence reports nothing.
                show(Step("grasp", i, -1, obs, d, placed, _pixels(env, res.points)))
                for st in shown:
                    show(st)
                for t in labelled:
                    emit(*t)
                emit("grasp", obs, d, placed)  # the label: coverage after the whole step
                out.blows.append(blows)
        if res is None:
            # The heuristic finds none when no sampled pair makes a grasp the arms can execute.
            out.ended = "no cloth in view" if obs.mask.sum() < 2 else f"no executable {kind} found"
            break
        if not res.ok:
            show(Step(kind, i, -1, obs, d, obs.coverage))
            out.ended = res.reason
            break
        cov = env.observe().coverage
        if kind != "grasp":
            emit(kind, obs, d, cov)
            show(Step(kind, i, -1, obs, d, cov, _pixels(env, res.points)))
        out.coverage.append(cov)

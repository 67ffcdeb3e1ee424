"""One episode of a Table I method on any environment (the simulated cell or the robot's).

Usage::

    with UnfoldEnv(EnvConfig(task="xlarge-rect")) as env:
        result = run_episode(env, "dextairity-fixed", HeuristicPolicy("dextairity-fixed"),
                             seed=1_000_000)
    result.coverage          # [start, after step 1, ...]; result.blows: coverage per blow step

Methods, and the primitives each episode step runs:
- ``dextairity-fixed`` and ``dextairity``: grasp (edge-coincident), lift and stretch, 4 blow
  steps, place; the fixed blow (middle, facing forward) or the learned one.
- ``flingbot-plus``: the edge-coincident grasp, then FlingBot's fling.
- ``flingbot``: FlingBot's (centre, angle, width) grasp, then the fling.
- ``pick-place``: one arm drags a cloth point.
Which action each primitive takes is the policy's (``Policy``; heuristics and learned ones in
``shared.policies``). An episode has at most ``max_steps`` interaction steps and ends early when
no action is possible, when the cell refuses one (the reason is kept), or when a policy that
may stop predicts no gain.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt

from shared.envs.config import MAX_STEPS, NUM_BLOWS
from shared.envs.contract import (
    Action,
    Environment,
    EpisodeInterrupted,
    Observation,
    Place,
    kind_of,
)
from shared.sim.cloth import SimulationDiverged

METHODS = ("pick-place", "flingbot", "flingbot-plus", "dextairity-fixed", "dextairity")


def check_method(method: str, learned: bool = False) -> None:
    """Refuse an unknown method, and 'dextairity' without trained networks (``learned``)."""
    if method not in METHODS:
        raise ValueError(f"method = {method!r}: expected one of {list(METHODS)}")
    if method == "dextairity" and not learned:
        raise ValueError(
            "method = 'dextairity' needs the trained grasp and blow networks: pass "
            "`--checkpoint RUN` (a run or an export that trained them); use 'dextairity-fixed' "
            "for the heuristic grasp with the fixed blow"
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
    held: list[float] = field(default_factory=list)
    """Per interaction step, the held cloth's coverage after the grasp, before its first blow."""
    ended: str = ""
    """Why the episode ended before MAX_STEPS ("" if it did not)."""
    stopped: bool = False
    """It ended because the policy chose to stop (``ended`` says why), not for want of a grasp."""
    interrupted: bool = False
    """The cell stopped in the middle of an action (``EpisodeInterrupted``; ``ended`` says
    what): the episode is incomplete, its steps so far kept but not to be trained on."""
    cpu_s: float = 0.0
    robot_s: float = 0.0
    """Seconds the primitives took on the arms (or would take on the real ones)."""
    notes: dict[str, str] = field(default_factory=dict)
    """The environment's notes on the episode (``Environment.notes``: a robot cell's reset)."""

    @property
    def final(self) -> float:
        return self.coverage[-1]

    @property
    def delta(self) -> float:
        return self.coverage[-1] - self.coverage[0]

    def to_dict(self) -> dict[str, object]:
        return asdict(self) | {"final": self.final, "delta": self.delta}

    def blow_gains(self) -> list[list[float]]:
        """Per interaction step, each blow step's coverage gain (after it minus before it)."""
        return [
            [b - a for a, b in zip([h, *bs[:-1]], bs, strict=True)]
            for h, bs in zip(self.held, self.blows, strict=True)
        ]

    def end_fields(self) -> dict[str, object]:
        """The EpisodeEnd fields this result fills (shared.schema.messages.encode_episode_end);
        the sender adds the episode number, its counts and ``complete``."""
        return {
            "method": self.method,
            "task": self.task,
            "seed": self.seed,
            "coverage": self.coverage,
            "blow_coverage": [c for b in self.blows for c in b],
            "held_coverage": self.held,
            "ended": self.ended,
            "cpu_s": self.cpu_s,
            "robot_s": self.robot_s,
            "notes": self.notes,
        }


# ------------------------------------------------------------------------------- policies
@dataclass(frozen=True)
class Decision:
    """A policy's action for one primitive, and what a learner needs to learn from it."""

    action: Action
    """The primitive with its arguments (shared.envs.contract)."""
    record: dict[str, Any] | None = None
    """The network's view of the action (e.g. rotation and pixel), None for a heuristic one."""
    info: dict[str, Any] | None = None
    """Why, for viewers: ``policy`` ("learned" or "explore"), the chosen map ``values``,
    ``predicted`` coverage, blow ``candidates`` and ``scores``; None for a heuristic one."""


@dataclass(frozen=True)
class Step:
    """One primitive as a viewer shows it (see shared.viewing): what the camera saw before it,
    the decision, and the geometry in top-down image pixels."""

    kind: str
    """"grasp", "blow", "fling" or "pick"; a bag cell's "bag-blow" or "shake"."""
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
    blow_action: tuple[float, ...] | None = None
    """A blow's (p_x, r_z) (a bag blow's (p_y, p_z, r_x)), normalised by the action spec's
    bounds to [-1, 1]."""
    areas: list[float] | None = None
    """A bag blow's or shake's side-camera bag area at 20 fps over its measurement, m^2."""
    threshold: float | None = None
    """The bag's open threshold, m^2 of side area."""
    side: npt.NDArray[np.uint8] | None = None
    """A bag action's side-camera image at its end (what the area is measured on)."""


class Policy(Protocol):
    """Chooses the action of each primitive from what the environment shows (its observation,
    its camera model, its checks); None: no action possible (the episode ends)."""

    def grasp(
        self, env: Environment, obs: Observation, rng: np.random.Generator
    ) -> Decision | None: ...

    def blow(self, env: Environment, obs: Observation, rng: np.random.Generator) -> Decision: ...

    def fling(
        self, env: Environment, obs: Observation, rng: np.random.Generator
    ) -> Decision | None: ...

    def pick_place(
        self, env: Environment, obs: Observation, rng: np.random.Generator
    ) -> Decision | None: ...


Transition = Callable[[str, Observation, Decision, float], None]
StepViewer = Callable[[Step], None]
"""on_transition(kind, observation before, decision, coverage after): kind is "grasp" (coverage
at the end of its blows), "blow" (after that blow step), "fling" or "pick" (after settling)."""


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


# ------------------------------------------------------------------------------- episodes
def run_episode(
    env: Environment,
    method: str,
    policy: Policy,
    seed: int,
    max_steps: int = MAX_STEPS,
    on_transition: Transition | None = None,
    on_step: StepViewer | None = None,
) -> EpisodeResult:
    """One episode of ``method`` acted by ``policy`` on ``env`` from ``env.reset(seed)``:
    ``on_transition`` sees every labelled action and ``on_step`` every primitive (for viewers),
    both once its step is over. The caller owns (and closes) the environment."""
    check_method(method, learned=True)
    emit = on_transition or (lambda *a: None)
    show = on_step or (lambda s: None)
    c0 = time.process_time()
    rng = np.random.default_rng([seed, METHODS.index(method)])
    out = EpisodeResult(method, env.task, seed)
    out.coverage.append(env.reset(seed).coverage)
    out.notes = dict(env.notes())
    try:
        _steps(env, method, policy, emit, show, rng, out, max_steps)
    except SimulationDiverged as e:
        # Rare: the solver blew up. Nothing after the last good observation is reported.
        out.ended = f"simulation diverged: {e}"
    except EpisodeInterrupted as e:
        # A robot cell stopped mid-action: the interaction step under way reports nothing.
        out.ended, out.interrupted = f"interrupted: {e}", True
    out.cpu_s = time.process_time() - c0
    return out


def _pixels(env: Environment, points) -> npt.NDArray[np.float64] | None:
    if points is None:
        return None
    return env.camera.world_to_top_pixel(np.array([np.asarray(p, np.float64)[:2] for p in points]))


def _steps(env, method, policy, emit, show, rng, out, max_steps) -> None:
    """The interaction steps of run_episode (one grasp and what follows it each)."""
    spec = env.action_spec()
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
        if d is None:
            # The heuristic finds none when no sampled pair makes a grasp the arms can execute.
            out.ended = "no cloth in view" if obs.mask.sum() < 2 else f"no executable {kind} found"
            break
        if kind_of(d.action) != kind:
            raise ValueError(f"policy chose a {kind_of(d.action)} for the {kind} of {method!r}")
        res = env.step(d.action)
        out.robot_s += res.seconds
        if not res.ok:
            show(Step(kind, i, -1, obs, d, obs.coverage))
            out.ended = res.refused
            break
        if kind == "grasp":
            seen, blows, labelled, shown = res.observation, [], [], []
            for b in range(NUM_BLOWS):
                bd = policy.blow(env, seen, rng)
                after = env.step(bd.action)
                if not after.ok:
                    raise RuntimeError(f"the cell refused blow {bd.action}: {after.refused}")
                out.robot_s += after.seconds
                cov = after.observation.coverage
                labelled.append(("blow", seen, bd, cov))
                nozzle = _pixels(env, after.executed.get("pose"))
                shown.append(
                    Step("blow", i, b, seen, bd, cov, blower=nozzle,
                         blow_action=spec.blow_normalised(bd.action))
                )  # fmt: skip
                seen = after.observation
                blows.append(cov)
            placed = env.step(Place())
            out.robot_s += placed.seconds
            cov = placed.observation.coverage
            # Reported once the step is over: a step cut by a divergence reports nothing.
            show(Step("grasp", i, -1, obs, d, cov, _pixels(env, res.executed.get("points"))))
            for st in shown:
                show(st)
            for t in labelled:
                emit(*t)
            emit("grasp", obs, d, cov)  # the label: coverage after the whole step
            out.blows.append(blows)
            out.held.append(res.observation.coverage)
        else:
            cov = res.observation.coverage
            emit(kind, obs, d, cov)
            show(Step(kind, i, -1, obs, d, cov, _pixels(env, res.executed.get("points"))))
        out.coverage.append(cov)

"""The paper's heuristic policies, and random ones for every action space.

Usage::

    policy = HeuristicPolicy("dextairity-fixed")
    d = policy.grasp(env, obs, rng)          # the farthest of 100 random cloth-pixel pairs
    pts = heuristic_grasp_points(obs, env.camera, rng, accept=ok)   # two world points, or None

- ``dextairity-fixed``: the farthest of 100 random pairs of cloth pixels, as an
  edge-coincident grasp; the fixed blow (middle, facing forward).
- ``flingbot-plus``: the same grasp, then the fling; ``flingbot``: the same pair as
  FlingBot's (centre, angle, width) grasp.
- ``pick-place``: one arm drags a cloth pixel far from the cloth's centre outward.

Every decision reads the observation and the camera model only (never the simulator's state)
and asks the environment which actions it can execute (``env.check``).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np
import numpy.typing as npt

from shared.envs.contract import Blow, Environment, Fling, Grasp, Observation, PickPlace
from shared.envs.episode import Decision
from shared.envs.unfold import grasp_action

PointPair = tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]


def heuristic_grasp_points(
    obs: Observation,
    camera: Any,
    rng: np.random.Generator,
    pairs: int = 100,
    accept: Callable[[PointPair], bool] | None = None,
) -> PointPair | None:
    """The paper's heuristic: the farthest apart of ``pairs`` random pairs of cloth pixels, as
    two world points. With ``accept`` (a test of a pair, e.g. whether the robot can execute the
    grasp it makes), the farthest apart of the pairs it accepts: they are tried farthest first
    (ties in sampling order), so ``accept`` runs only until one passes. None when there is no
    cloth or ``accept`` refuses every pair. The random draws do not depend on ``accept``."""
    vs, us = np.nonzero(obs.mask)
    if len(us) < 2:
        return None
    a = rng.integers(len(us), size=pairs)
    b = rng.integers(len(us), size=pairs)
    d = (us[a] - us[b]) ** 2 + (vs[a] - vs[b]) ** 2
    for k in np.argsort(-d, kind="stable"):  # the first is np.argmax(d): the paper's choice
        p, q = (camera.top_pixel_to_point(int(us[i]), int(vs[i]), obs.depth) for i in (a[k], b[k]))
        if accept is None or accept((p, q)):
            return p, q
    return None


def random_grasp(obs: Observation, rng: np.random.Generator) -> Grasp:
    """A random cloth pixel and a random angle (edge-coincident action space)."""
    vs, us = np.nonzero(obs.mask)
    k = int(rng.integers(len(us)))
    return Grasp((float(us[k]), float(vs[k])), float(rng.uniform(0.0, math.pi)))


def random_blow(env: Environment, rng: np.random.Generator) -> Blow:
    """A blow uniform over the action spec's bounds."""
    return env.action_spec().blow(rng.uniform(-1.0, 1.0, 2))


def random_pick_place(obs: Observation, rng: np.random.Generator) -> PickPlace:
    vs, us = np.nonzero(obs.mask)
    k = int(rng.integers(len(us)))
    r = obs.mask.shape[0]
    place = (float(rng.uniform(0, r)), float(rng.uniform(0, r)))
    return PickPlace((float(us[k]), float(vs[k])), place)


def heuristic_pick_place(obs: Observation, rng: np.random.Generator) -> PickPlace:
    """Pick one of the 100 cloth pixels farthest from the cloth's centre, place it 1.5x as far
    out (within the image)."""
    vs, us = np.nonzero(obs.mask)
    cu, cv = us.mean(), vs.mean()
    d = (us - cu) ** 2 + (vs - cv) ** 2
    far = np.argsort(d)[-100:]
    k = int(far[rng.integers(len(far))])
    r = obs.mask.shape[0] - 1
    pu = float(np.clip(cu + 1.5 * (us[k] - cu), 0, r))
    pv = float(np.clip(cv + 1.5 * (vs[k] - cv), 0, r))
    return PickPlace((float(us[k]), float(vs[k])), (pu, pv))


class HeuristicPolicy:
    """The paper's heuristics (see the module docstring). The grasp is the farthest pair whose
    grasp the cell can execute (``env.check``); None only when none of the 100 is."""

    stop = False

    def __init__(self, method: str = "dextairity-fixed") -> None:
        self.method = method

    def pair_action(self, env: Environment, pts: PointPair, fling: bool) -> Grasp | Fling:
        """The grasp, or the fling (edge-coincident, or FlingBot's width), of a point pair."""
        g = grasp_action(env.camera, pts)
        if not fling:
            return g
        if self.method != "flingbot":
            return Fling(g.pixel, g.angle)
        # FlingBot's parameters: the centre between the points, the angle, the width.
        width = float(np.linalg.norm(pts[1][:2] - pts[0][:2]))
        mid = env.camera.world_to_top_pixel(0.5 * (pts[0][:2] + pts[1][:2]))
        return Fling((float(mid[0]), float(mid[1])), g.angle, min(max(width, 0.1), 1.2))

    def _decide(
        self, env: Environment, obs: Observation, rng: np.random.Generator, fling: bool
    ) -> Decision | None:
        def executable(pts: PointPair) -> bool:
            return env.check(self.pair_action(env, pts, fling)) is None

        pts = heuristic_grasp_points(obs, env.camera, rng, accept=executable)
        return None if pts is None else Decision(self.pair_action(env, pts, fling))

    def grasp(self, env: Environment, obs: Observation, rng: np.random.Generator):
        return self._decide(env, obs, rng, fling=False)

    def blow(self, env: Environment, obs: Observation, rng: np.random.Generator) -> Decision:
        return Decision(Blow(0.0, 0.0))

    def fling(self, env: Environment, obs: Observation, rng: np.random.Generator):
        return self._decide(env, obs, rng, fling=True)

    def pick_place(self, env: Environment, obs: Observation, rng: np.random.Generator):
        return Decision(heuristic_pick_place(obs, rng))

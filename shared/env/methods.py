"""Methods of the paper's Table I as policies over UnfoldEnv, and one episode of each.

Usage::

    result = run_episode("dextairity-fixed", "xlarge-rect", seed=1_000_000)
    result.coverage          # [start, after step 1, ...]; result.blows: coverage per blow step

Methods (the heuristic policies of the paper; learned networks arrive with issue 4):
- ``dextairity-fixed``: heuristic grasp (the farthest of 100 random pairs of cloth pixels, as an
  edge-coincident grasp), lift and stretch, 4 blow steps with the fixed blow (middle, facing
  forward), place.
- ``flingbot-plus``: the same grasp, then FlingBot's fling.
- ``flingbot``: the heuristic pair as FlingBot's (center, angle, width) grasp, then the fling.
- ``pick-place``: one arm drags a cloth pixel far from the cloth's centre outward.
- ``dextairity``: the learned grasp and blow networks; refused until they exist.
Random policies for every action space are in ``random_*``.
An episode has at most 5 interaction steps and ends early when a grasp is impossible.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field

import numpy as np

from shared.env.sensing import heuristic_grasp_points
from shared.env.unfold import BLOW_PX, BLOW_RZ, UnfoldEnv, grasp_action

METHODS = ("pick-place", "flingbot", "flingbot-plus", "dextairity-fixed", "dextairity")
TEST_SEED0 = 1_000_000
"""Held-out test seeds start here; training uses seeds below it."""
MAX_STEPS = 5
NUM_BLOWS = 4


def check_method(method: str) -> None:
    if method not in METHODS:
        raise ValueError(f"method = {method!r}: expected one of {list(METHODS)}")
    if method == "dextairity":
        raise ValueError(
            "method = 'dextairity' needs the trained grasp and blow networks, which do not "
            "exist yet (they come with `dextairity train`); use 'dextairity-fixed' for the "
            "heuristic grasp with the fixed blow"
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


# ------------------------------------------------------------------------------- policies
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


# ------------------------------------------------------------------------------- episodes
def run_episode(
    method: str, task: str, seed: int, resolution: int = 40, max_steps: int = MAX_STEPS
) -> EpisodeResult:
    """One episode of ``method`` on the cloth of ``task`` drawn from ``seed``."""
    check_method(method)
    c0 = time.process_time()
    env = UnfoldEnv(task, seed=seed, resolution=resolution)
    rng = np.random.default_rng([seed, METHODS.index(method)])
    out = EpisodeResult(method, task, seed)
    out.coverage.append(env.reset().coverage)
    for _ in range(max_steps):
        if method == "pick-place":
            pick, place = heuristic_pick_place(env, rng)
            res = env.pick_place(pick, place)
        else:
            pts = heuristic_grasp_points(env.cams, env.sim, rng)
            if pts is None:
                out.ended = "no cloth in view"
                break
            pixel, angle = grasp_action(env.cams, pts)
            if method == "flingbot":
                # FlingBot's parameters: the centre between the points, the angle, the width.
                width = float(np.linalg.norm(pts[1][:2] - pts[0][:2]))
                mid = env.cams.world_to_top_pixel(0.5 * (pts[0][:2] + pts[1][:2]))
                res = env.fling(
                    (float(mid[0]), float(mid[1])), angle, width=min(max(width, 0.1), 1.2)
                )
            elif method == "flingbot-plus":
                res = env.fling(pixel, angle)
            else:
                res = env.grasp(pixel, angle)
                if res.ok:
                    out.blows.append([env.blow(0.0, 0.0).coverage for _ in range(NUM_BLOWS)])
                    env.place()
        if not res.ok:
            out.ended = res.reason
            break
        out.coverage.append(env.observe().coverage)
    out.cpu_s = time.process_time() - c0
    out.robot_s = env.robot_seconds
    env.cell.close()
    return out

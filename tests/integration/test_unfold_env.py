"""The simulated cell's primitives, as a policy drives them through the environment contract."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from shared.envs.config import EnvConfig
from shared.envs.contract import Blow, Fling, Grasp, PickPlace, Place
from shared.envs.episode import EpisodeResult, _steps
from shared.envs.unfold import UnfoldEnv, grasp_action
from shared.policies.heuristic import HeuristicPolicy, heuristic_grasp_points

pytestmark = pytest.mark.integration

SMALL = EnvConfig(task="normal-rect", resolution=24)


def _episode(seed: int) -> UnfoldEnv:
    env = UnfoldEnv(SMALL)
    obs = env.reset(seed)
    pts = heuristic_grasp_points(obs, env.camera, np.random.default_rng(seed))
    res = env.step(grasp_action(env.camera, pts))
    assert res.ok, res.refused
    env.step(Blow(0.0, 0.0))
    env.step(Place())
    return env


def test_fixed_blow_episode_is_reproducible_and_sane() -> None:
    a, b = _episode(7), _episode(7)
    assert [n for n, _ in a.coverage_log] == ["start", "grasp", "blow", "place"]
    assert a.coverage_log == b.coverage_log  # bit for bit
    assert np.array_equal(a.sim.positions(0), b.sim.positions(0))
    covs = np.array([c for _, c in a.coverage_log])
    assert np.all((covs > 0.05) & (covs < 1.05))
    # Lift 0.3 m at 0.5 m/s, carry, hold, one 1.5 s blow, place: several seconds of robot time.
    assert 3.0 < a.robot_seconds < 30.0
    obs = a.observe()
    a.observation_spec().validate(obs)
    assert obs.rgb.shape == (256, 256, 3) and obs.depth.shape == obs.mask.shape == (256, 256)
    assert obs.mask.sum() > 0 and obs.coverage == pytest.approx(covs[-1])
    # The coverage is the top camera's table image; the mesh measures the same within the
    # 4 mm cells' edge quantisation.
    assert a.mesh_coverage() == pytest.approx(obs.coverage, abs=0.02)
    a.close()
    a.close()  # idempotent


def test_bad_actions_are_refused_with_the_value() -> None:
    with pytest.raises(ValueError, match="task = 'huge-rect'"):
        UnfoldEnv(EnvConfig(task="huge-rect"))
    env = UnfoldEnv(SMALL)
    obs = env.reset(3)
    assert env.check(Blow(0.0, 0.0)) == "blow: no cloth is held; grasp first"
    assert not env.step(Blow(0.0, 0.0)).ok
    off = env.step(Grasp((2.0, 2.0), 0.0))  # the image corner: table, not cloth
    assert not off.ok and "not on the cloth" in off.refused
    assert not env.holding and env.sim.pin_g.max() < 0  # nothing grasped, nothing moved
    pts = heuristic_grasp_points(obs, env.camera, np.random.default_rng(0))
    assert env.step(grasp_action(env.camera, pts)).ok
    assert "already held" in env.check(Grasp((128.0, 128.0), 0.0))
    with pytest.raises(ValueError, match=r"blow px = 0.2"):
        env.step(Blow(0.2, 0.0))
    with pytest.raises(ValueError, match=r"blow rz = .*\(40.0 deg\)"):
        env.check(Blow(0.0, math.radians(40)))
    with pytest.raises(ValueError, match="blow px"):
        env.step(Blow(float("nan"), 0.0))
    with pytest.raises(ValueError, match=r"grasp pixel = \(300"):
        env.check(Grasp((300.0, 5.0), 0.0))
    env.close()


def test_fling_and_pick_place_primitives() -> None:
    env = UnfoldEnv(SMALL)
    env.reset(11)
    # FlingBot with an explicit width: a point off the cloth is refused, nothing moves.
    c = env.camera.world_to_top_pixel(env.sim.positions(0)[:, :2].mean(axis=0))
    frame = int(env.sim.frame[0])
    too_wide = env.step(Fling((c[0], c[1]), 0.0, width=1.2))
    assert not too_wide.ok and "not on the cloth" in too_wide.refused
    assert env.sim.frame[0] == frame and not env.holding
    with pytest.raises(ValueError, match=r"fling width = 2\.0"):
        env.step(Fling((c[0], c[1]), 0.0, width=2.0))
    # FlingBot+: edge-coincident grasp, fling, lay down; the cloth ends released on the table.
    pts = heuristic_grasp_points(env.observe(), env.camera, np.random.default_rng(1))
    g = grasp_action(env.camera, pts)
    res = env.step(Fling(g.pixel, g.angle))
    assert res.ok, res.refused
    assert 0.1 <= res.executed["width"] <= 0.7 + 1e-9
    assert env.sim.pin_g.max() < 0 and env.sim.positions(0)[:, 2].max() < 0.1
    assert env.coverage_log[-1][0] == "fling" and not env.holding
    # Pick and place: drag one cloth pixel 0.1 m toward -x.
    obs = env.observe()
    vs, us = np.nonzero(obs.mask)
    k = int(np.argmax(us))  # the right-most cloth pixel
    px = 0.1 / env.camera.top_pixel_size
    moved = env.step(PickPlace((us[k], vs[k]), (us[k] - px, vs[k])))
    assert moved.ok, moved.refused
    p_from, p_to = moved.executed["points"]
    assert p_to[0] == pytest.approx(p_from[0] - 0.1, abs=0.01)
    off = env.step(PickPlace((0, 0), (10, 10)))
    assert not off.ok and "not on the cloth" in off.refused
    with pytest.raises(ValueError, match=r"place pixel = \(300"):
        env.step(PickPlace((us[k], vs[k]), (300, 5)))
    env.close()


@pytest.mark.parametrize("contact", ["triangle", "particle"])
def test_a_fling_lays_a_flat_cloth_out_flat(contact: str) -> None:
    """A flat large-rect cloth (0.72 m x 0.74 m) flung from its near edge: it hangs longer
    than the arms lift it, so its foot drags on the table; the lay-down pulls back farther
    than it lowers, and the cloth lands flat, one layer, in front of the grippers. (Lowering
    0.56 m over 0.4 m back piled the hanging part under them: 0.62 of the area.)"""
    env = UnfoldEnv(EnvConfig(task="large-rect", contact=contact))
    env.reset(1_000_001, crumpled=False)
    env.sim.step(20)
    x = env.sim.positions(0)
    near, far = float(x[:, 1].min()), float(x[:, 1].max())
    res = env.step(Fling(tuple(env.camera.world_to_top_pixel([0.0, near + 0.02])), 0.0))
    assert res.ok, res.refused
    assert res.executed["width"] == pytest.approx(0.7)  # stretched to the fling's widest
    x = env.sim.positions(0)
    assert env.coverage_log[-1][1] > 0.97
    assert x[:, 2].max() < 0.01  # no layer on another
    assert x[:, 1].max() - x[:, 1].min() > 0.97 * (far - near)  # its whole length
    assert x[:, 1].min() > -0.56  # the near edge at most at the top camera's view's edge
    env.close()


def _cloth_in_the_back_left(cell=None) -> UnfoldEnv:
    """A flat normal-rect cloth moved into the back-left of the workspace (x in [-0.54, 0.04],
    y in [0.06, 0.54] m): the right arm, at (0.75, 0), reaches its near part only, so the
    grasp of the paper's farthest pair of rng(2) is out of its reach and the next is not."""
    env = UnfoldEnv(SMALL, cell=cell)
    env.reset(0, crumpled=False)
    env.sim.set_positions(0, env.sim.positions(0) + (-0.25, 0.3, 0.0))
    return env


@pytest.mark.parametrize("method", ["dextairity-fixed", "flingbot-plus", "flingbot"])
def test_heuristic_grasp_is_the_farthest_sampled_pair_the_arms_reach(method: str) -> None:
    env = _cloth_in_the_back_left()
    obs = env.observe()
    policy, fling = HeuristicPolicy(method), method != "dextairity-fixed"

    def why(pts) -> str:  # what the primitive would say of this pair's grasp
        return env.check(policy.pair_action(env, pts, fling)) or ""

    # Every sampled pair, in the order the heuristic tries them: farthest first.
    tried: list = []
    assert (
        heuristic_grasp_points(obs, env.camera, np.random.default_rng(2), accept=tried.append)
        is None
    )
    dist = [float(np.linalg.norm(p[:2] - q[:2])) for p, q in tried]
    assert len(tried) == 100 and all(a >= b - 1e-12 for a, b in itertools.pairwise(dist))
    reasons = [why(p) for p in tried]
    assert "right grasp" in reasons[0] and "reach" in reasons[0]  # the paper's pick: unreachable
    best = reasons.index("")
    assert best > 0 and dist[best] == pytest.approx(
        max(d for d, r in zip(dist, reasons, strict=True) if not r)
    )

    pick = policy.fling if fling else policy.grasp
    d = pick(env, obs, np.random.default_rng(2))
    assert d is not None and d.action == policy.pair_action(env, tried[best], fling)
    assert pick(env, obs, np.random.default_rng(2)).action == d.action  # deterministic by seed
    # The paper's farthest pair is refused by the primitive and nothing moves; the chosen one runs.
    frame = int(env.sim.frame[0])
    refused = env.step(policy.pair_action(env, tried[0], fling))
    assert not refused.ok and refused.refused == reasons[0]
    assert env.sim.frame[0] == frame and not env.holding
    res = env.step(d.action)
    assert res.ok, res.refused
    assert env.sim.frame[0] > frame
    env.close()


def test_heuristic_grasp_is_none_when_no_pair_is_reachable() -> None:
    class NoReach:  # a cell whose arms reach nothing
        def check_grasp(self, left, right) -> str:
            return "left grasp: out of reach"

        def close(self) -> None:
            pass

    env = _cloth_in_the_back_left(cell=NoReach())
    obs = env.observe()
    for method in ("dextairity-fixed", "flingbot-plus", "flingbot"):
        policy = HeuristicPolicy(method)
        pick = policy.grasp if method == "dextairity-fixed" else policy.fling
        assert pick(env, obs, np.random.default_rng(0)) is None
    # The episode ends saying so (not "no cloth in view").
    out = EpisodeResult("dextairity-fixed", "normal-rect", 0, [obs.coverage])
    policy = HeuristicPolicy("dextairity-fixed")
    _steps(
        env,
        "dextairity-fixed",
        policy,
        lambda *a: None,
        lambda s: None,
        np.random.default_rng(0),
        out,
        5,
    )
    assert out.ended == "no executable grasp found" and out.coverage == [obs.coverage]
    env.close()

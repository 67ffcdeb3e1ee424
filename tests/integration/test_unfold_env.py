"""The unfolding environment's primitives, as a policy drives them."""

from __future__ import annotations

import math

import numpy as np
import pytest

from shared.env.sensing import heuristic_grasp_points
from shared.env.unfold import UnfoldEnv, grasp_action

pytestmark = pytest.mark.integration


def _episode(seed: int) -> UnfoldEnv:
    env = UnfoldEnv("normal-rect", seed=seed, resolution=24)
    env.reset()
    pts = heuristic_grasp_points(env.cams, env.sim, np.random.default_rng(seed))
    pixel, angle = grasp_action(env.cams, pts)
    res = env.grasp(pixel, angle)
    assert res.ok, res.reason
    env.blow(0.0, 0.0)
    env.place()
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
    assert obs.rgb.shape == (256, 256, 3) and obs.depth.shape == obs.mask.shape == (256, 256)
    assert obs.mask.sum() > 0 and obs.coverage == pytest.approx(covs[-1])


def test_bad_actions_are_refused_with_the_value() -> None:
    with pytest.raises(ValueError, match="task = 'huge-rect'"):
        UnfoldEnv("huge-rect", seed=0)
    env = UnfoldEnv("normal-rect", seed=3, resolution=24)
    env.reset()
    with pytest.raises(RuntimeError, match="no cloth is held"):
        env.blow(0.0, 0.0)
    off = env.grasp((2.0, 2.0), 0.0)  # the image corner: table, not cloth
    assert not off.ok and "not on the cloth" in off.reason
    assert not env.holding and env.sim.pin_g.max() < 0  # nothing grasped, nothing moved
    pts = heuristic_grasp_points(env.cams, env.sim, np.random.default_rng(0))
    assert env.grasp(*grasp_action(env.cams, pts)).ok
    with pytest.raises(ValueError, match=r"blow px = 0.2"):
        env.blow(0.2, 0.0)
    with pytest.raises(ValueError, match=r"blow rz = .*\(40.0 deg\)"):
        env.blow(0.0, math.radians(40))
    with pytest.raises(ValueError, match="blow px"):
        env.blow(float("nan"), 0.0)


def test_fling_and_pick_place_primitives() -> None:
    env = UnfoldEnv("normal-rect", seed=11, resolution=24)
    obs = env.reset()
    # FlingBot with an explicit width: a point off the cloth is refused, nothing moves.
    c = env.cams.world_to_top_pixel(env.sim.positions(0)[:, :2].mean(axis=0))
    frame = int(env.sim.frame[0])
    too_wide = env.fling((c[0], c[1]), 0.0, width=1.2)
    assert not too_wide.ok and "not on the cloth" in too_wide.reason
    assert env.sim.frame[0] == frame and not env.holding
    with pytest.raises(ValueError, match=r"fling width = 2\.0"):
        env.fling((c[0], c[1]), 0.0, width=2.0)
    # FlingBot+: edge-coincident grasp, fling, lay down; the cloth ends released on the table.
    pts = heuristic_grasp_points(env.cams, env.sim, np.random.default_rng(1))
    res = env.fling(*grasp_action(env.cams, pts))
    assert res.ok, res.reason
    assert 0.1 <= res.width <= 0.7 + 1e-9
    assert env.sim.pin_g.max() < 0 and env.sim.positions(0)[:, 2].max() < 0.1
    assert env.coverage_log[-1][0] == "fling"
    # Pick and place: drag one cloth pixel 0.1 m toward -x.
    obs = env.observe()
    vs, us = np.nonzero(obs.mask)
    k = int(np.argmax(us))  # the right-most cloth pixel
    px = 0.1 / env.cams.top_pixel_size
    moved = env.pick_place((us[k], vs[k]), (us[k] - px, vs[k]))
    assert moved.ok, moved.reason
    assert moved.points[1][0] == pytest.approx(moved.points[0][0] - 0.1, abs=0.01)
    off = env.pick_place((0, 0), (10, 10))
    assert not off.ok and "not on the cloth" in off.reason
    with pytest.raises(ValueError, match=r"place pixel = \(300"):
        env.pick_place((us[k], vs[k]), (300, 5))

"""The environment contract's test suite: every implementation must pass it.

Usage (a test module)::

    class TestMyCell(EnvironmentContract):
        def make_env(self) -> Environment:
            return MyCell(...)

It checks what a policy and the actor loop rely on: the specs are honoured, out-of-bounds
actions raise ValueError naming the value, refused actions come with a reason and change
nothing, an episode runs through the contract alone, replay from a seed is deterministic
(``deterministic = False`` for a real cell), and ``close`` is idempotent.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from shared.envs.contract import Blow, Environment, Grasp, Place
from shared.envs.episode import run_episode
from shared.policies.heuristic import HeuristicPolicy

SEED = 1_000_003


class EnvironmentContract:
    deterministic = True
    """Does reset(seed) replay the same cloth (a simulator: yes; a real cell: no)."""

    def make_env(self) -> Environment:
        raise NotImplementedError

    def _env(self) -> Environment:
        env = self.make_env()
        self._opened = [*getattr(self, "_opened", []), env]
        return env

    def teardown_method(self) -> None:
        for env in getattr(self, "_opened", []):
            env.close()

    def test_observations_meet_the_observation_spec(self) -> None:
        env = self._env()
        obs = env.reset(SEED)
        env.observation_spec().validate(obs)
        assert 0.0 < obs.coverage <= 1.05
        d = HeuristicPolicy().grasp(env, obs, np.random.default_rng(0))
        assert d is not None, "the heuristic found no grasp on the first observation"
        out = env.step(d.action)
        assert out.ok, out.refused
        env.observation_spec().validate(out.observation)
        assert out.coverage == out.observation.coverage and out.seconds > 0
        assert len(out.executed["points"]) == 2

    def test_out_of_bounds_actions_raise_naming_the_value(self) -> None:
        env = self._env()
        env.reset(SEED)
        spec = env.action_spec()
        w, _h = spec.image
        with pytest.raises(ValueError, match=r"blow px = 0\.5"):
            env.check(Blow(0.5, 0.0))
        with pytest.raises(ValueError, match="blow rz"):
            env.step(Blow(0.0, -math.pi))
        with pytest.raises(ValueError, match="blow px"):
            env.step(Blow(float("nan"), 0.0))
        with pytest.raises(ValueError, match=rf"grasp pixel = \({w + 3}"):
            env.step(Grasp((w + 3, 1.0), 0.0))
        with pytest.raises(ValueError, match="expected a Grasp"):
            env.check("blow")  # type: ignore[arg-type]

    def test_refused_actions_have_a_reason_and_change_nothing(self) -> None:
        env = self._env()
        before = env.reset(SEED)
        for action in (Blow(0.0, 0.0), Place(), Grasp((1.0, 1.0), 0.0)):
            why = env.check(action)
            assert isinstance(why, str) and why, f"{action} should be refused"
            out = env.step(action)
            assert not out.ok and out.refused == why
            now = env.observe()
            assert np.array_equal(now.mask, before.mask) and now.coverage == before.coverage
            assert not env.holding

    def test_an_episode_runs_through_the_contract_alone(self) -> None:
        env = self._env()
        res = run_episode(env, "dextairity-fixed", HeuristicPolicy(), SEED, max_steps=1)
        assert res.ended == "" and len(res.coverage) == 2 and len(res.blows[0]) == 4
        assert res.robot_s > 0 and not env.holding

    def test_replay_from_a_seed_is_deterministic(self) -> None:
        if not self.deterministic:
            pytest.skip("a real cell cannot replay a cloth")
        a, b = self._env(), self._env()
        ra = run_episode(a, "dextairity-fixed", HeuristicPolicy(), SEED, max_steps=1)
        rb = run_episode(b, "dextairity-fixed", HeuristicPolicy(), SEED, max_steps=1)
        assert ra.coverage == rb.coverage and ra.blows == rb.blows
        assert np.array_equal(a.observe().rgb, b.observe().rgb)
        # The same environment replays it too (reset draws everything from the seed).
        rc = run_episode(a, "dextairity-fixed", HeuristicPolicy(), SEED, max_steps=1)
        assert rc.coverage == ra.coverage

    def test_close_is_idempotent(self) -> None:
        env = self.make_env()
        env.reset(SEED)
        env.close()
        env.close()
        with pytest.raises(RuntimeError, match="closed"):
            env.reset(SEED)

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


class BagEnvironmentContract:
    """The same contract for a bag cell (its actions ``BagBlow`` and ``Shake``): the specs,
    refusals naming the value, an episode through the contract alone (``run_bag_episode``),
    replay from a seed, and ``close``."""

    deterministic = True

    def make_env(self) -> Environment:
        raise NotImplementedError

    def _env(self) -> Environment:
        env = self.make_env()
        self._opened = [*getattr(self, "_opened", []), env]
        return env

    def teardown_method(self) -> None:
        for env in getattr(self, "_opened", []):
            env.close()

    def test_observations_and_actions_meet_their_specs(self) -> None:
        from shared.envs.contract import BagBlow, PickPlace

        env = self._env()
        obs = env.reset(SEED)
        env.observation_spec().validate(obs)
        assert obs.mask.any() and 0.0 < obs.coverage < 1.0  # a closed bag: below its threshold
        spec = env.action_spec()
        assert set(spec.kinds) == {"bag-blow", "shake"} and env.holding
        lo, hi = spec.bag_box[1]
        with pytest.raises(ValueError, match=rf"bag-blow p_z = {hi + 0.5}: expected within"):
            env.check(BagBlow(-0.35, hi + 0.5, -0.5))
        with pytest.raises(ValueError, match="bag-blow r_x"):
            env.step(BagBlow(-0.35, lo, float("nan")))
        for cloth in (Blow(0.0, 0.0), Grasp((1.0, 1.0), 0.0), PickPlace((1, 1), (2, 2))):
            with pytest.raises(ValueError, match="this environment has only"):
                env.check(cloth)
        a = spec.bag_blow([0.3, 0.9, -0.2])
        np.testing.assert_allclose(spec.bag_normalised(a), [0.3, 0.9, -0.2], atol=1e-6)
        assert env.check(a) is None
        out = env.step(a)
        env.observation_spec().validate(out.observation)
        areas = out.executed["areas"]
        assert len(areas) == 40 and out.executed["pose"] == a.as_tuple()
        assert out.coverage == pytest.approx(np.mean(areas) / out.flat_area)
        assert out.coverage == out.observation.coverage and out.seconds == 4.0

    def test_an_episode_runs_through_the_contract_and_replays_from_its_seed(self) -> None:
        from shared.envs.bag import run_bag_episode

        a, b = self._env(), self._env()
        steps: list = []
        ra = run_bag_episode(a, "dextairity-fixed", SEED, max_blows=1, on_step=steps.append)
        assert len(ra.areas) == 1 and ra.robot_s == 4.0 and ra.cpu_s > 0
        (st,) = steps
        assert st.kind == "bag-blow" and st.side is not None and st.threshold == ra.threshold
        assert st.coverage == pytest.approx(ra.areas[0] / ra.threshold)
        if self.deterministic:
            rb = run_bag_episode(b, "dextairity-fixed", SEED, max_blows=1)
            assert ra.areas == rb.areas and ra.start_area == rb.start_area
            assert np.array_equal(a.observe().depth, b.observe().depth)

    def test_close_is_idempotent(self) -> None:
        env = self.make_env()
        env.reset(SEED)
        env.close()
        env.close()
        with pytest.raises(RuntimeError, match="closed"):
            env.reset(SEED)

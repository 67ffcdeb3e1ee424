"""One meaning per seed: training slots never reach validation or test seeds."""

from __future__ import annotations

import itertools

import pytest

from shared.runs import resolve_run
from shared.seeds import (
    MAX_SLOTS,
    TEST,
    VALIDATION,
    check_eval_seeds,
    env_slot,
    split_of,
    training_seed,
    training_seeds,
)
from shared.validation import ConfigError


def test_slots_keep_the_seeds_earlier_runs_used() -> None:
    assert training_seeds(0) == range(0, 100_000)
    assert training_seed(1, 7) == 100_007  # actor 1 of every launch so far
    assert training_seed(9, 99_999) == 999_999


def test_no_slot_reaches_validation_or_test_seeds_and_none_overlap() -> None:
    # Actor 10 used to land on the held-out seeds (10 x 100,000 = 1,000,000).
    assert split_of(training_seed(10, 0)) == "training" and training_seed(10, 0) >= TEST.stop
    ranges = [training_seeds(s) for s in (*range(12), 999, 1000, MAX_SLOTS - 1)]
    for r in ranges:
        assert split_of(r.start) == split_of(r.stop - 1) == "training"
    starts = sorted(r.start for r in ranges)
    assert all(b - a >= 100_000 for a, b in itertools.pairwise(starts))
    with pytest.raises(ValueError, match="episode = 100000"):
        training_seed(0, 100_000)
    with pytest.raises(ValueError, match="slot"):
        training_seeds(MAX_SLOTS)


def test_envs_children_get_their_own_slots() -> None:
    slots = {env_slot(p, k) for p in range(4) for k in range(5)}
    assert len(slots) == 20 and env_slot(2, 0) == 2 and env_slot(2, 1) == 1002


def test_eval_refuses_training_seeds_and_keeps_test_seeds_for_the_tables() -> None:
    assert check_eval_seeds(VALIDATION.start, 50) == "validation"
    with pytest.raises(ValueError, match="training seeds"):
        check_eval_seeds(0, 10)
    with pytest.raises(ValueError, match="kept for the tables"):
        check_eval_seeds(TEST.start, 10)
    assert check_eval_seeds(TEST.start, 10, allow_test=True) == "test"
    with pytest.raises(ValueError, match="one split"):
        check_eval_seeds(VALIDATION.stop - 5, 10)


def test_a_run_is_an_id_under_the_root_or_a_path() -> None:
    r = resolve_run("first")
    assert r.id == "first" and str(r.dir) == "runs/first"
    r = resolve_run("first", runs_root="/data/runs")
    assert str(r.dir) == "/data/runs/first"
    r = resolve_run("somewhere/else/blow1")
    assert r.id == "blow1" and str(r.dir) == "somewhere/else/blow1"
    with pytest.raises(ConfigError, match="run = 'a b'"):
        resolve_run("a b")

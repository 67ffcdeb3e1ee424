"""The soak benchmark's verdict: a memory that keeps growing in the second half, descriptors
that leak or an outbox that piles up are caught; a replay filling in the first half is not."""

from __future__ import annotations

import pytest

from shared.benchmarks.soak import SoakBenchConfig, _slope, summarise


def _samples(rss, fds=None, pending=None):
    out = []
    for i, r in enumerate(rss):
        out.append({
            "t": 60.0 * i,
            "procs": {"learner": {"rss_mb": r, "fds": (fds or [30] * len(rss))[i],
                                  "threads": 16.0, "pid": 7}},
            "outbox": {"actor-0": {"pending": (pending or [1] * len(rss))[i], "mb": 1.0}},
            "stored": 10 * i,
            "replay": {"grasp": min(64 * (i + 1), 256), "blow": 256},
        })  # fmt: skip
    return out


def test_slope_is_least_squares() -> None:
    assert _slope([0, 1, 2, 3], [1, 3, 5, 7]) == pytest.approx(2.0)
    assert _slope([5], [1]) == 0.0


def test_the_verdict_reads_the_second_half() -> None:
    cfg = SoakBenchConfig(max_rss_mb_per_h=50.0)  # capacity 256: full from minute 3
    filling = [300, 500, 700, 900, 900, 901, 900, 901]  # the replay fills, then flat
    r = summarise(cfg, _samples(filling))
    assert r["judged"] and r["replays_full_at_min"] == 3.0
    assert r["flat"] and abs(r["processes"]["learner"]["rss_mb_per_h"]) < 50
    assert r["processes"]["learner"]["rss_mb_first"] == 300
    leaking = [300, 310, 320, 330, 340, 350, 360, 370]  # 10 MB a minute, all along
    r = summarise(cfg, _samples(leaking))
    assert not r["flat"] and r["processes"]["learner"]["rss_mb_per_h"] == pytest.approx(600)
    falling = [300, 500, 700, 900, 950, 900, 850, 800]  # memory given back: no leak
    assert summarise(cfg, _samples(falling))["flat"]
    r = summarise(cfg, _samples(filling, fds=[30, 30, 30, 30, 31, 33, 36, 40]))
    assert not r["flat"] and r["processes"]["learner"]["fd_growth"] == 9
    r = summarise(cfg, _samples(filling, pending=[1, 2, 40, 3, 1, 1, 1, 1]))
    assert not r["flat"] and r["outbox_pending_max"] == 40


def test_no_verdict_while_the_replays_fill() -> None:
    samples = _samples([300, 310, 320, 330, 340, 350, 360, 370])
    for s in samples:
        s["replay"]["grasp"] = 100  # never full: its memory may still be growing
    r = summarise(SoakBenchConfig(), samples)
    assert not r["judged"] and not r["flat"] and r["replays_full_at_min"] is None


def test_bad_settings_are_refused_by_name() -> None:
    with pytest.raises(ValueError, match="minutes"):
        SoakBenchConfig(minutes=0.1)
    with pytest.raises(ValueError, match="capacity"):
        SoakBenchConfig(capacity=10)

"""Exploration schedules (the paper's): eps = max(floor, 1 - epoch / horizon), with an "epoch"
of 32 collected episodes (a distributed run counts episodes, not synchronous rounds).

Usage::

    eps = epsilon(episodes=640, horizon=GRASP_HORIZON)   # epoch 20 -> 0.8
"""

from __future__ import annotations

from shared.validation import check_range

EPISODES_PER_EPOCH = 32
GRASP_HORIZON = 100
"""Grasp eps reaches its floor after 100 epochs."""
BLOW_HORIZON = 50
"""Blow eps reaches its floor after 50 epochs."""
FLOOR = 0.1


def epsilon(episodes: int, horizon: int, floor: float = FLOOR) -> float:
    """The probability of a random action after ``episodes`` collected episodes."""
    check_range("episodes", episodes, lo=0)
    check_range("horizon", horizon, lo=1)
    return max(floor, 1.0 - (episodes / EPISODES_PER_EPOCH) / horizon)


def exploration(episodes: int) -> dict[str, float]:
    """eps per network after ``episodes`` collected episodes (the paper's schedules)."""
    g = epsilon(episodes, GRASP_HORIZON)
    return {"grasp": g, "fling": g, "pick": g, "blow": epsilon(episodes, BLOW_HORIZON)}

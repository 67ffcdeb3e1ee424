"""Exploration schedules (the paper's): eps = max(floor, 1 - epoch / horizon), with an "epoch"
of 32 collected episodes (a distributed run counts episodes, not synchronous rounds).

Usage::

    eps = epsilon(episodes=640, horizon=GRASP_HORIZON)   # epoch 20 -> 0.8
    exploration(640)                                     # every network's eps at 640 episodes
    exploration(2400, blow_episodes=0, blow_horizon=20)  # a trained grasp, a new blow

The learner decides the rates (its episode count, the offsets a run started from, the
horizons in its config) and sends them with every weights version; actors act with them.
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


def exploration(
    episodes: int,
    blow_episodes: int | None = None,
    grasp_horizon: int = GRASP_HORIZON,
    blow_horizon: int = BLOW_HORIZON,
    floor: float = FLOOR,
) -> dict[str, float]:
    """eps per network after ``episodes`` collected episodes (the paper's schedules; the bag
    network explores on the blow network's); the blow network's after ``blow_episodes``
    (default: the same), so a run that continues a trained grasp can start a new blow network
    exploring."""
    g = epsilon(episodes, grasp_horizon, floor)
    b = epsilon(episodes if blow_episodes is None else blow_episodes, blow_horizon, floor)
    return {"grasp": g, "fling": g, "pick": g, "blow": b, "bag": b}

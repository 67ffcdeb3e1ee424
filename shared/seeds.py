"""Cloth seeds and what they are for: training, validation, test. One meaning each, here only.

Usage::

    seeds = training_seeds(slot=3)           # range(300_000, 400_000): actor slot 3's cloths
    seed = training_seed(slot=3, episode=7)  # 300_007
    split_of(1_000_004)                      # "validation"
    child = env_slot(parent=2, index=1)      # the slot of `--envs` child 1 of the actor in slot 2

- **training**: every source that collects episodes (a sim actor, each ``--envs`` child, the
  in-process trainer, a systemd unit ``dextairity-actor@N``) owns one *slot* and draws its
  cloths from ``training_seeds(slot)``, 100,000 seeds per slot. Slots 0-9 are the seeds
  0-999,999 that every earlier run used (actor k: k x 100,000 + episode); slot 10 and up
  continue above the reserved block, so no slot ever reaches a validation or test seed.
- **validation**: ``VALIDATION``, for all development: tuning, choosing between networks,
  the docs' development figures, tests. ``dextairity eval`` uses it by default (from
  1,000,000, the seeds every earlier table used: they were tuned on, so they are
  validation seeds).
- **test**: ``TEST``, used only by the tables' command (``dextairity results``).
"""

from __future__ import annotations

from shared.validation import check_range

SLOT_SEEDS = 100_000
"""Training seeds (episodes) per slot."""
VALIDATION = range(1_000_000, 2_000_000)
"""Seeds for development: tuning, choosing between networks, tests."""
TEST = range(2_000_000, 3_000_000)
"""Seeds used only by the tables' command."""
MAX_SLOTS = 10_000
"""Training slots (sources collecting episodes at once, ``--envs`` children included)."""
ENV_SLOT_STRIDE = 1_000
"""``--envs`` child k of the actor in slot s takes slot s + k x ENV_SLOT_STRIDE."""
_RESERVED = range(VALIDATION.start, TEST.stop)
SPLITS = ("training", "validation", "test")


def training_seeds(slot: int) -> range:
    """The cloth seeds of training slot ``slot`` (0 <= slot < MAX_SLOTS)."""
    check_range("slot", slot, lo=0, hi=MAX_SLOTS - 1)
    start = int(slot) * SLOT_SEEDS
    if start >= _RESERVED.start:
        start += len(_RESERVED)  # skip the validation and test seeds
    return range(start, start + SLOT_SEEDS)


def training_seed(slot: int, episode: int) -> int:
    """The cloth seed of a slot's ``episode`` (0 <= episode < SLOT_SEEDS)."""
    seeds = training_seeds(slot)
    if not 0 <= int(episode) < len(seeds):
        raise ValueError(
            f"episode = {episode}: training slot {slot} has seeds for episodes 0 to "
            f"{len(seeds) - 1}; give this source another --slot to go on"
        )
    return seeds[int(episode)]


def env_slot(parent: int, index: int) -> int:
    """The training slot of ``--envs`` child ``index`` of the actor in slot ``parent``."""
    check_range("slot", parent, lo=0, hi=ENV_SLOT_STRIDE - 1)
    slot = int(parent) + int(index) * ENV_SLOT_STRIDE
    check_range("envs", int(index) + 1, lo=1, hi=MAX_SLOTS // ENV_SLOT_STRIDE)
    return slot


def split_of(seed: int) -> str:
    """ "training", "validation" or "test"."""
    check_range("seed", seed, lo=0)
    if seed in VALIDATION:
        return "validation"
    if seed in TEST:
        return "test"
    return "training"


def check_eval_seeds(start: int, count: int, allow_test: bool = False) -> str:
    """The split of the evaluation seeds ``start .. start + count - 1``, which must lie in one
    split: validation, or test with ``allow_test`` (the tables' command); training seeds are
    refused (a network has seen them)."""
    check_range("episodes", count, lo=1)
    first, last = split_of(start), split_of(start + count - 1)
    if first != last or (first == "validation" and start + count > VALIDATION.stop):
        raise ValueError(
            f"seeds {start} .. {start + count - 1}: expected one split (validation "
            f"{VALIDATION.start}-{VALIDATION.stop - 1}, test {TEST.start}-{TEST.stop - 1})"
        )
    if first == "training":
        raise ValueError(
            f"seed = {start}: seeds {start} .. {start + count - 1} are training seeds (networks "
            f"were trained on them): evaluate on validation seeds ({VALIDATION.start} and up)"
        )
    if first == "test" and not allow_test:
        raise ValueError(
            f"seed = {start}: the test seeds ({TEST.start}-{TEST.stop - 1}) are kept for the "
            "tables' command (`dextairity results`); develop on validation seeds "
            f"({VALIDATION.start} and up)"
        )
    return first

"""Shared fixtures. The simulator's kernels compile once (cached on disk by numba)."""

from __future__ import annotations

import numba
import pytest


@pytest.fixture(autouse=True, scope="session")
def _one_thread() -> None:
    # Tests measure behaviour, not speed: one numba thread keeps them deterministic in load,
    # and one torch thread (two spin against each other on a loaded 2-core machine: a bag
    # network update measured 1 s instead of 23 ms beside an eval).
    import torch

    numba.set_num_threads(1)
    torch.set_num_threads(1)

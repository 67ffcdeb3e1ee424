"""Shared fixtures. The simulator's kernels compile once (cached on disk by numba)."""

from __future__ import annotations

import numba
import pytest


@pytest.fixture(autouse=True, scope="session")
def _one_thread() -> None:
    # Tests measure behaviour, not speed: one numba thread keeps them deterministic in load.
    numba.set_num_threads(1)

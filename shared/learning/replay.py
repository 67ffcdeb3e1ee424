"""A preallocated FIFO replay buffer: fixed-shape fields, one index array per batch.

Usage::

    rb = Replay({"image": ((256, 256, 3), np.uint8), "k": ((), np.int64),
                 "target": ((), np.float32)}, capacity=30_000)
    rb.add(image=img, k=3, target=0.71)          # the oldest entry goes when full
    batch = rb.sample(16, rng)                   # dict of arrays, 16 rows each
    rb.nbytes                                     # memory at capacity

Arrays are allocated once (``np.zeros``: the operating system commits pages as they fill, so a
fresh buffer costs little until it has data). Images are stored as uint8.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt

from shared.validation import check_range

Spec = dict[str, tuple[tuple[int, ...], Any]]


class Replay:
    def __init__(self, spec: Spec, capacity: int = 30_000) -> None:
        check_range("capacity", capacity, lo=1, hi=10_000_000)
        if not spec:
            raise ValueError("replay spec is empty: expected at least one field")
        self.spec = {k: (tuple(s), np.dtype(d)) for k, (s, d) in spec.items()}
        self.capacity = int(capacity)
        self.data = {k: np.zeros((capacity, *s), d) for k, (s, d) in self.spec.items()}
        self.head = 0
        """Where the next entry goes."""
        self.added = 0
        """Entries ever added (the count survives wrap-around)."""

    def __len__(self) -> int:
        return min(self.added, self.capacity)

    @property
    def nbytes(self) -> int:
        """Bytes of the arrays at capacity."""
        return sum(a.nbytes for a in self.data.values())

    def add(self, **fields: Any) -> None:
        if set(fields) != set(self.spec):
            raise ValueError(
                f"replay entry fields = {sorted(fields)}: expected exactly {sorted(self.spec)}"
            )
        for k, v in fields.items():
            shape, dtype = self.spec[k]
            a = np.asarray(v)
            if a.shape != shape:
                raise ValueError(f"replay field {k!r} has shape {a.shape}: expected {shape}")
            if dtype.kind in "fc" and not np.isfinite(a).all():
                raise ValueError(f"replay field {k!r} = {a!r}: expected finite values")
            self.data[k][self.head] = a
        self.head = (self.head + 1) % self.capacity
        self.added += 1

    def indices_oldest_first(self) -> npt.NDArray[np.int64]:
        n = len(self)
        start = self.head if self.added > self.capacity else 0
        return (start + np.arange(n)) % self.capacity

    def sample(self, n: int, rng: np.random.Generator) -> dict[str, npt.NDArray[Any]]:
        """n entries drawn uniformly with replacement (by age rank, so a buffer restored from
        a checkpoint draws the same entries from the same generator state)."""
        if len(self) == 0:
            raise ValueError("sample: the replay is empty")
        start = self.head if self.added > self.capacity else 0
        idx = (start + rng.integers(len(self), size=n)) % self.capacity
        return {k: a[idx] for k, a in self.data.items()}

    # ------------------------------------------------------------------ checkpoints
    def state(self) -> dict[str, npt.NDArray[Any]]:
        """The stored entries, oldest first (what a checkpoint keeps)."""
        idx = self.indices_oldest_first()
        return {k: np.ascontiguousarray(a[idx]) for k, a in self.data.items()}

    def load_state(self, arrays: dict[str, npt.NDArray[Any]], added: int) -> None:
        """Restore from ``state()`` and the ``added`` counter of the saved buffer."""
        if set(arrays) != set(self.spec):
            raise ValueError(f"replay fields = {sorted(arrays)}: expected {sorted(self.spec)}")
        n = {len(a) for a in arrays.values()}
        if len(n) != 1:
            raise ValueError(f"replay fields have different lengths {sorted(n)}")
        (n,) = n
        if n != min(added, self.capacity):
            raise ValueError(
                f"replay holds {n} entries but its counter says {added} were added "
                f"(capacity {self.capacity})"
            )
        for k, a in arrays.items():
            shape, dtype = self.spec[k]
            if a.shape[1:] != shape or a.dtype != dtype:
                raise ValueError(
                    f"replay field {k!r} is {a.dtype}{list(a.shape[1:])}: "
                    f"expected {dtype}{list(shape)}"
                )
            self.data[k][:n] = a
        self.added = int(added)
        # Stored oldest first from row 0: the next write goes after the newest.
        self.head = n % self.capacity
        if self.added > self.capacity:
            # Full: row 0 is the oldest, so it is the next to go.
            self.head = 0

"""Input checks that fail loudly: every error names the field, the value and what was expected.

Usage::

    check_finite("forces", f)                 # ValueError: forces[12, 2] = nan: expected ...
    check_range("resolution", 12, lo=16)      # ValueError: resolution = 12: expected >= 16
"""

from __future__ import annotations

import math
import re
from typing import Any

import numpy as np
import numpy.typing as npt


class ConfigError(ValueError):
    """Something the user gave is wrong (a flag's value, a file or run they named): the command
    line prints it as one line and exits 2. Any other exception is a bug and keeps its
    traceback."""


_ID = re.compile(r"^[A-Za-z0-9_.\-]{1,64}$")


def check_id(field: str, value: str) -> None:
    """Run and source ids become key-expression chunks and folder names: 1-64 letters,
    digits, '_', '.', '-'."""
    if not isinstance(value, str) or not _ID.match(value):
        raise ValueError(
            f"{field} = {value!r}: expected 1-64 characters of letters, digits, '_', '.', '-'"
        )


def check_choice(field: str, value: Any, choices) -> None:
    """Raise ValueError unless ``value`` is one of ``choices``."""
    if value not in choices:
        raise ValueError(f"{field} = {value!r}: expected one of {list(choices)}")


def check_finite(field: str, value: Any) -> None:
    """Raise ValueError naming the first non-finite entry of a scalar or array."""
    arr = np.asarray(value, dtype=np.float64)
    bad = ~np.isfinite(arr)
    if bad.any():
        idx = tuple(int(i) for i in np.argwhere(bad)[0]) if arr.ndim else ()
        where = f"{field}[{', '.join(map(str, idx))}]" if idx else field
        raise ValueError(
            f"{where} = {arr[idx] if idx else float(arr)}: expected a finite number "
            f"(no NaN or infinity)"
        )


def check_range(
    field: str,
    value: float,
    lo: float | None = None,
    hi: float | None = None,
    lo_open: bool = False,
    hi_open: bool = False,
) -> None:
    """Raise ValueError unless ``lo <= value <= hi`` (open ends where asked) and finite."""
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise ValueError(f"{field} = {value!r}: expected a number")
    if not math.isfinite(float(value)):
        raise ValueError(f"{field} = {value}: expected a finite number")
    if lo is not None and (value <= lo if lo_open else value < lo):
        raise ValueError(f"{field} = {value}: expected {'>' if lo_open else '>='} {lo}")
    if hi is not None and (value >= hi if hi_open else value > hi):
        raise ValueError(f"{field} = {value}: expected {'<' if hi_open else '<='} {hi}")


def check_shape(field: str, arr: npt.NDArray[Any], shape: tuple[int | None, ...]) -> None:
    """Raise ValueError unless ``arr.shape`` matches ``shape`` (None = any size)."""
    ok = arr.ndim == len(shape) and all(
        s is None or s == a for s, a in zip(shape, arr.shape, strict=False)
    )
    if not ok:
        want = "(" + ", ".join("N" if s is None else str(s) for s in shape) + ")"
        raise ValueError(f"{field} has shape {arr.shape}: expected {want}")


def check_file(field: str, value: str | None) -> None:
    """``value`` (when given) names a readable file."""
    if value is None:
        return
    from pathlib import Path

    p = Path(value)
    if not p.is_file():
        raise ConfigError(f"{field} = {value!r}: no such file (expected a readable file)")

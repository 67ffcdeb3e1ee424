"""What "run" means in every command: an id under a runs root, or a path to a run folder.

Usage::

    r = resolve_run("first")                 # Run(id="first", dir=Path("runs/first"))
    r = resolve_run("runs/blow1")            # a path: Run(id="blow1", dir=Path("runs/blow1"))
    r = resolve_run("/data/r7", "ignored")   # an absolute path
    r = existing_run("first")                # the same, and the folder must hold a run

A ``run`` with no ``/`` in it is an id: its folder is ``RUNS_ROOT/RUN``. With a ``/`` (or
starting with ``.`` or ``~``) it is a path, and the run's id is the folder's name. Either
way the id names the run's Zenoh keys and must be 1-64 letters, digits, '_', '.', '-'.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

from shared.validation import ConfigError, check_id

DEFAULT_ROOT = "runs"


@dataclass(frozen=True)
class Run:
    id: str
    """The run's id (its folder's name; its Zenoh keys' run chunk)."""
    dir: Path
    """The run's folder."""


def is_path(run: str) -> bool:
    return "/" in run or os.sep in run or run.startswith((".", "~"))


def resolve_run(run: str, runs_root: str = DEFAULT_ROOT) -> Run:
    """The run named ``run`` (see the module docstring); the folder need not exist."""
    if not isinstance(run, str) or not run:
        raise ConfigError(f"run = {run!r}: expected a run id or a path to a run folder")
    path = Path(run).expanduser() if is_path(run) else Path(runs_root) / run
    name = path.resolve().name if is_path(run) else run
    try:
        check_id("run", name)
    except ValueError as e:
        raise ConfigError(f"{e} (a path's last folder is the run's id)") from None
    return Run(name, path)


def looks_like_run(d: Path) -> bool:
    """A folder some command wrote as a run: episodes, a learner, a checkpoint or metrics."""
    return any((d / p).exists() for p in ("episodes", "learner", "checkpoint", "metrics.jsonl"))


def existing_run(run: str, runs_root: str = DEFAULT_ROOT) -> Run:
    """``resolve_run``, and its folder holds a run."""
    r = resolve_run(run, runs_root)
    if not looks_like_run(r.dir):
        where = "" if is_path(run) else f" (an id: looked in {runs_root}/)"
        raise ConfigError(
            f"run = {run!r}: no run at {str(r.dir)!r}{where}; expected episodes/, learner/, "
            "checkpoint/ or metrics.jsonl inside"
        )
    return r

"""What several commands' configs share."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from shared.options import opt
from shared.runs import DEFAULT_ROOT


@dataclass(frozen=True)
class RunArgs:
    """A command about one existing run: the RUN positional and --runs-root."""

    run: str = opt(positional=True)
    """The run: an id (RUNS_ROOT/RUN) or a run folder."""
    runs_root: str = opt(DEFAULT_ROOT)
    """Where run ids live."""

    def run_dir(self) -> Path:
        """The run's folder (a ConfigError naming the run when there is none)."""
        from shared.runs import existing_run

        return existing_run(self.run, self.runs_root).dir

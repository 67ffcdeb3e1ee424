"""``dextairity blow-stats RUN``: whether a run's blow actions differ in outcome
(shared.evaluation.blow_stats)."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

from shared.options import Command, opt
from shared.runs import DEFAULT_ROOT


@dataclass(frozen=True)
class BlowStatsConfig:
    run: str = opt(positional=True)
    """The run: an id (RUNS_ROOT/RUN) or a run folder."""
    out: str | None = opt(None, metavar="FILE.json")
    """Where to write the statistics (default RUN/blow_stats.json)."""
    runs_root: str = opt(DEFAULT_ROOT)
    """Where run ids live."""


def main(cfg: BlowStatsConfig, args) -> int:
    from shared.evaluation.blow_stats import blow_stats, format_stats, read_blow_steps
    from shared.runs import existing_run

    folder = existing_run(cfg.run, cfg.runs_root).dir
    from shared.provenance import provenance

    st = blow_stats(read_blow_steps(folder)) | {"run": str(folder), **provenance()}
    print(format_stats(st))
    out = Path(cfg.out) if cfg.out else folder / "blow_stats.json"
    out.write_text(json.dumps(st, indent=1))
    print(f"wrote {out}")
    return 0


COMMAND = Command(
    "blow-stats",
    "whether the blow actions a run tried differ in outcome: the gain of each blow step, what "
    "the action explains of it, binned by p_x and r_z",
    BlowStatsConfig,
    main,
)

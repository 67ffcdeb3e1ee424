"""``dextairity curves RUN``: a run's training curves as a PNG (shared.viewing.curves)."""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path

from services.cli.common import RunArgs
from shared.options import Command, opt


@dataclass(frozen=True)
class CurvesConfig(RunArgs):
    out: str | None = opt(None, metavar="FILE.png")
    """Where to write the plot (default RUN/curves.png)."""
    compare: tuple[str, ...] = opt((), metavar="RUN")
    """Other runs to draw beside RUN on one episodes axis (running means of the final and
    delta coverage), with a FILE.json of every run's per-episode coverage. (repeatable)"""


def main(cfg: CurvesConfig, args) -> int:
    from shared.runs import existing_run
    from shared.viewing.curves import compare_curves, write_curves

    if cfg.compare:
        dirs = [cfg.run_dir(), *(existing_run(r, cfg.runs_root).dir for r in cfg.compare)]
        out = cfg.out or str(dirs[0] / "compare.png")
        r = compare_curves(dirs, out)
        for x in r["runs"]:
            print(
                f"{x['run']} ({x['method']}): {x['episodes']} episodes; mean final coverage "
                f"{x['first_final_mean']:.3f} first, {x['last_final_mean']:.3f} last"
            )
        print(f"wrote {r['out']} and {Path(r['out']).with_suffix('.json')}")
        return 0

    r = write_curves(cfg.run_dir(), cfg.out)
    for why in r["skipped"]:
        print(f"curves: skipped {why}", file=sys.stderr)
    w = r["window"]
    if "first_opened" in r:  # a bag run
        print(f"{r['run']}: {r['episodes']} episodes; opened {r['first_opened']:.2f} of the "
              f"first {w}, {r['last_opened']:.2f} of the last {w}; wrote {r['out']} and "
              f"{r['data']}")  # fmt: skip
        return 0
    print(
        f"{r['run']}: {r['episodes']} episodes; mean final coverage {r['first_final_mean']:.3f} "
        f"over the first {w}, {r['last_final_mean']:.3f} over the last {w}; wrote {r['out']} "
        f"and {r['data']}"
    )
    return 0


COMMAND = Command(
    "curves",
    "plot a run's training curves to a PNG",
    CurvesConfig,
    main,
    description="Plot a run's final coverage per stored episode (with its running mean) and "
    "each network's loss, from its MCAP files, to RUN/curves.png (or --out); print the mean "
    "final coverage over its first and last 64 episodes.",
)

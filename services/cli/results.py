"""``dextairity results``: Table I, every method on every cloth, on the test split, from the code
and the shipped weights (shared.evaluation.results)."""

from __future__ import annotations

from shared.evaluation.results import ResultsConfig, run_results
from shared.options import Command, quiet_flag


def main(cfg: ResultsConfig, args) -> int:
    seeds = cfg.seeds()
    if not cfg.render_only:
        print(
            f"results: {len(cfg.tasks)} cloths x {len(cfg.methods)} methods, {cfg.n} episodes "
            f"per cell, {cfg.split} seeds {seeds.start} .. {seeds.stop - 1}, into {cfg.folder}"
        )
    r = run_results(cfg, progress=not args.quiet)
    if r["kept"]:
        print(f"kept (same config and networks): {', '.join(r['kept'])}")
    for cell, need in r["missing"].items():
        print(f"missing: {cell} needs {', '.join(need)} (not shipped yet); not run")
    for f in r["files"]:
        print(f"wrote {f}")
    if not r["files"]:
        print(f"no cells in {cfg.folder}/cells to render")
    return 0


COMMAND = Command(
    "results",
    "regenerate Table I (every method on every cloth, test seeds) into per-cell JSON, "
    "markdown tables and plots",
    ResultsConfig,
    main,
    description="Run Table I's cells that are not up to date (each cell: one method on one "
    "cloth, every episode kept with its config, the code's commit and the networks' hashes), "
    "then render table1.md and table1.png from the cell files. --quick: a smoke run on "
    "validation seeds.",
    extra=quiet_flag,
)

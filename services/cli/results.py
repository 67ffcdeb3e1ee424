"""``dextairity results``: Table I (every method on every cloth) and Table III (every bag method
on every bag), on the test split, from the code and the shipped weights
(shared.evaluation.results, shared.evaluation.table3)."""

from __future__ import annotations

from shared.evaluation.results import ResultsConfig, run_results
from shared.options import Command, quiet_flag


def main(cfg: ResultsConfig, args) -> int:
    seeds = cfg.seeds()
    if not cfg.render_only:
        print(
            f"results: {len(cfg.cells())} cells ({len(cfg.tasks)} cloths and bags x "
            f"{len(cfg.methods)} methods where a column has the row), {cfg.n} episodes per cell, "
            f"{cfg.split} seeds {seeds.start} .. {seeds.stop - 1}, into "
            f"{', '.join(map(str, cfg.folders))}"
        )
    r = run_results(cfg, progress=not args.quiet)
    if r["kept"]:
        print(f"kept (same config and networks): {', '.join(r['kept'])}")
    for cell, need in r["missing"].items():
        print(f"missing: {cell} needs {', '.join(need)} (not shipped yet); not run")
    for f in r["files"]:
        print(f"wrote {f}")
    if not r["files"]:
        print(f"no cells in {', '.join(f'{f}/cells' for f in cfg.folders)} to render")
    return 0


COMMAND = Command(
    "results",
    "regenerate Table I (every method on every cloth) and Table III (every bag method on "
    "every bag), test seeds, into per-cell JSON, markdown tables and plots",
    ResultsConfig,
    main,
    description="Run the cells of Table I and Table III that are not up to date (each cell: "
    "one method on one cloth or bag, every episode kept with its config, the code's commit and "
    "the networks' hashes), then render table1.md and table1.png (docs/results/table1) and "
    "table3.md, table3.png and results.json (docs/results/table3) from the cell files. "
    "--quick: a smoke run on validation seeds.",
    extra=quiet_flag,
)

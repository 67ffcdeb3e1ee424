"""``dextairity eval``: Table I's cells for one task (shared.evaluation.evaluate)."""

from __future__ import annotations

from shared.evaluation.evaluate import EvalConfig, format_gains, format_table, run_eval
from shared.options import Command, quiet_flag
from shared.seeds import split_of


def main(cfg: EvalConfig, args) -> int:
    print(
        f"eval: {cfg.episodes} episodes per method on {cfg.env.task}, seeds {cfg.seed} .. "
        f"{cfg.seed + cfg.episodes - 1} ({split_of(cfg.seed)} split)"
    )
    rows = run_eval(cfg, progress=not args.quiet)
    print(format_table(rows))
    gains = format_gains(rows)
    if gains:
        print(gains)
    print(f"wrote {cfg.out}/results.json, {cfg.out}/coverage.png, {cfg.out}/episodes.jsonl")
    return 0


COMMAND = Command(
    "eval",
    "run episodes of one or more methods and tabulate final and delta coverage",
    EvalConfig,
    main,
    description="Evaluate methods on a task (validation seeds): a table of final and delta "
    "coverage with 95% intervals, results.json, and coverage.png (coverage vs steps).",
    extra=quiet_flag,
)

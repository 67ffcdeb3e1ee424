"""``dextairity eval``: Table I's cells for one cloth (shared.evaluation.evaluate), or, with
``--task bag-...``, Table III's for the bags (``dextairity bag eval``: shared.evaluation.bag_eval).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from shared.envs.config import BAG_TASKS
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


def _tasks(argv: Sequence[str]) -> list[str]:
    """The values given to --task (or --task=...)."""
    out = []
    for i, a in enumerate(argv):
        if a == "--task" and i + 1 < len(argv):
            out.append(argv[i + 1])
        elif a.startswith("--task="):
            out.append(a.split("=", 1)[1])
    return out


@dataclass(frozen=True)
class _EvalCommand(Command):
    """The cloth eval, handing a bag task's command line to the bag eval."""

    def main(self, argv: Sequence[str] | None = None, prog: str | None = None) -> int:
        import sys

        argv = list(sys.argv[1:] if argv is None else argv)
        tasks = _tasks(argv)
        bags = [t for t in tasks if t.startswith("bag")]  # a misspelt bag: the bag eval says
        if bags:
            if len(bags) != len(tasks):
                cloths = [t for t in tasks if t not in bags]
                print(f"{prog or 'dextairity eval'}: error: --task {' '.join(tasks)}: bags and "
                      f"cloths ({', '.join(cloths)}) in one eval: run them apart",
                      file=sys.stderr)  # fmt: skip
                return 2
            from services.cli.bag import COMMANDS

            return COMMANDS["eval"].main(argv, prog=prog)
        return super().main(argv, prog)


COMMAND = _EvalCommand(
    "eval",
    "run episodes of one or more methods and tabulate final and delta coverage (cloths) or "
    "success rate and normalised area (bags)",
    EvalConfig,
    main,
    description="Evaluate methods on a task (validation seeds): a table of final and delta "
    "coverage with 95% intervals, results.json, and coverage.png (coverage vs steps). With "
    f"--task {'|'.join(BAG_TASKS)} (repeatable) it runs the bag-opening methods (shake, "
    "dextairity-fixed, dextairity with --checkpoint) instead: Table III and Fig. 8 (see "
    "`dextairity bag eval --help` for its flags).",
    extra=quiet_flag,
)

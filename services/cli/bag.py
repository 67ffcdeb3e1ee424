"""``dextairity bag eval``: the bag-opening task on the simulated bags (shared.envs.bag)."""

from __future__ import annotations

from shared.evaluation.bag_eval import BagEvalConfig, format_table3, run_bag_eval
from shared.options import Command, quiet_flag
from shared.seeds import split_of


def eval_main(cfg: BagEvalConfig, args) -> int:
    print(
        f"bag eval: {cfg.episodes} episodes per bag and method, seeds {cfg.seed} .. "
        f"{cfg.seed + cfg.episodes - 1} ({split_of(cfg.seed)} split)"
    )
    rows = run_bag_eval(cfg, progress=not args.quiet)
    print(format_table3(rows))
    print(f"wrote {cfg.out}/results.json, {cfg.out}/success.png, {cfg.out}/episodes.jsonl")
    return 0


COMMANDS = {
    "eval": Command(
        "bag eval",
        "run the bag-opening methods on simulated bags: success rate and normalised area",
        BagEvalConfig,
        eval_main,
        description="Hang each bag from the seeds' grips and run each method (shake, the "
        "fixed blow): the paper's Table III (success rate / normalised area, 95% intervals) "
        "and Fig. 8 (success vs blow step), results.json, success.png, episodes.jsonl.",
        extra=quiet_flag,
    ),
}

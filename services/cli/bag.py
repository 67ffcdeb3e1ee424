"""``dextairity bag eval``: the bag-opening task on the simulated bags (shared.envs.bag)."""

from __future__ import annotations

import math

from shared.evaluation.bag_eval import (
    BagEvalConfig,
    BagSweepConfig,
    format_table3,
    run_bag_eval,
    run_bag_sweep,
)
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


def sweep_main(cfg: BagSweepConfig, args) -> int:
    report = run_bag_sweep(cfg, progress=not args.quiet)
    b = report["best"]
    print(
        f"bag sweep: {report['opened']} of {len(report['poses'])} poses open {cfg.bag} "
        f"(pressure {'on' if cfg.pressure else 'off'}); the best: p_y {b['p_y']}, p_z "
        f"{b['p_z']}, r_x {math.degrees(b['r_x']):.0f} deg, {b['area_m2'] / b['threshold_m2']:.2f}"
        " of the threshold"
    )
    print(f"wrote {cfg.out}/sweep.json, {cfg.out}/sweep.png")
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
    "sweep": Command(
        "bag sweep",
        "a grid of nozzle poses (24 by default) at a bag's reference grip: which open it",
        BagSweepConfig,
        sweep_main,
        description="Blow at each nozzle pose of the grid (p_y x p_z x r_x) at the bag's reference "
        "grip and measure the side area as an episode does: sweep.json (every pose, the best) "
        "and sweep.png (area / threshold over the grid). --no-pressure: the jet alone.",
        extra=quiet_flag,
    ),
}

"""``dextairity bag eval``: the bag-opening task on the simulated bags (shared.envs.bag)."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass

from shared.evaluation.bag_eval import (
    BagEvalConfig,
    BagSweepConfig,
    render_table3,
    run_bag_eval,
    run_bag_sweep,
    table3_markdown,
)
from shared.learning.bag_learner import BagTrainConfig, train_bag
from shared.options import Command, opt, quiet_flag
from shared.seeds import split_of
from shared.validation import ConfigError


def train_main(cfg: BagTrainConfig, args) -> int:
    out = train_bag(cfg, progress=not args.quiet)
    print(json.dumps(out))
    return 0


def eval_main(cfg: BagEvalConfig, args) -> int:
    print(
        f"bag eval: {cfg.episodes} episodes per bag and method, seeds {cfg.seed} .. "
        f"{cfg.seed + cfg.episodes - 1} ({split_of(cfg.seed)} split)"
    )
    rows = run_bag_eval(cfg, progress=not args.quiet)
    print(table3_markdown(rows), end="")
    print(
        f"wrote {cfg.out}/results.json, {cfg.out}/table3.md, {cfg.out}/success.png, "
        f"{cfg.out}/episodes.jsonl"
    )
    return 0


@dataclass(frozen=True)
class TableConfig:
    results: tuple[str, ...] = opt(positional=True, nargs="+", parse=tuple, metavar="RESULTS.json")
    """results.json files that `dextairity bag eval` wrote (their cells on the same grips)."""
    out: str | None = opt(None, metavar="DIR")
    """Where table3.md and success.png go (default: beside the first file)."""


def table_main(cfg: TableConfig, args) -> int:
    from pathlib import Path

    for f in cfg.results:
        if not Path(f).is_file():
            raise ConfigError(f"results = {f!r}: no such file (a bag eval's results.json)")
    path = render_table3(list(cfg.results), cfg.out)
    print(path.read_text(), end="")
    print(f"wrote {path} and {path.parent / 'success.png'}")
    return 0


@dataclass(frozen=True)
class ExportConfig:
    run: str = opt(positional=True, metavar="RUN")
    """A `dextairity bag train` run (or its bag/ checkpoint folder)."""
    out: str = opt("weights/bag-train", metavar="DIR")
    half: bool = opt(True)
    """Store the network and its optimiser as float16 (half the bytes)."""
    max_mb: float = opt(1.9)
    """Split each file into parts of at most this many MB (git's file-size limits)."""
    runs_root: str = opt("runs")


def export_main(cfg: ExportConfig, args) -> int:
    from shared.learning.bag_learner import export_bag

    dst = export_bag(cfg.run, cfg.out, cfg.half, cfg.max_mb, cfg.runs_root)
    st = json.loads((dst / "state.json").read_text())
    size = sum((dst / f).stat().st_size for f in st["export"]["files"])
    print(f"wrote {dst}: the bag network after {st['episodes']} episodes ({size / 1e6:.1f} MB); "
          f"continue it with: dextairity bag train --run NEW --init {dst} --episodes "
          f"{st['episodes'] + 200}")  # fmt: skip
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
    "train": Command(
        "bag train",
        "train the bag network (the learned closed-loop blow) on simulated training bags",
        BagTrainConfig,
        train_main,
        description="Episodes of the closed-loop policy on training-split grips of one bag, "
        "eps-greedy over 64 candidate poses per blow; every blow a sample (top depth, pose, "
        "open after it); binary cross-entropy. The run's bag/ checkpoint (every "
        "--checkpoint-every episodes and at the end) and bag_metrics.jsonl; --resume goes on.",
        extra=quiet_flag,
    ),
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
    "export": Command(
        "bag export",
        "a bag train run's network and optimiser as a small folder to ship (weights/)",
        ExportConfig,
        export_main,
    ),
    "table": Command(
        "bag table",
        "render Table III (markdown) and the success plot from a bag eval's results.json",
        TableConfig,
        table_main,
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

"""``dextairity bench sim|episode|profile|settle|ab|training|fuzz|learner|transport|view|bag|
soak|crumple``: speed figures, printed side by side (``--json``: the report as JSON); ``settle``:
how the cell's settles end; ``soak``: a long run's memory, open files and outboxes; ``crumple``:
how crumpled the starts are."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

from shared.benchmarks.ab import AbBenchConfig
from shared.benchmarks.bag import BagBenchConfig
from shared.benchmarks.crumple import CrumpleBenchConfig
from shared.benchmarks.episode import EpisodeBenchConfig
from shared.benchmarks.fuzz import FuzzBenchConfig
from shared.benchmarks.profile import ProfileBenchConfig
from shared.benchmarks.settle import SettleBenchConfig
from shared.benchmarks.sim import BenchConfig
from shared.benchmarks.soak import SoakBenchConfig
from shared.benchmarks.training import TrainingBenchConfig
from shared.benchmarks.transport import TransportBenchConfig
from shared.options import Command, opt


def _json_flag(p) -> None:
    p.add_argument("--json", action="store_true", help="print the report as JSON only")
    p.add_argument(
        "--out",
        default=None,
        metavar="FILE.json",
        help="also write the report, with the machine, the code's commit and the command",
    )


def _baseline_flag(p) -> None:
    _json_flag(p)
    p.add_argument(
        "--baseline",
        default=None,
        metavar="DIR",
        help="another checkout of the code (e.g. `git worktree add ../old COMMIT`): the same "
        "benchmark runs there too, side by side, and the report gives the ratios",
    )


def _print(report: dict, args, fmt) -> int:
    from shared.provenance import commit, machine

    print(json.dumps(report, indent=2) if args.json else fmt(report))
    if args.out:
        meta = {
            "machine": machine(),
            "commit": commit(),
            "command": ["dextairity", *args._command.name.split(), *args.argv],
        }
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps(meta | {"report": report}, indent=2))
    return 0


def _with_baseline(report: dict, args, argv: list[str], key: str, pick) -> dict:
    """Add the baseline tree's report of the same benchmark (``argv``) and ours / theirs."""
    if not args.baseline:
        return report
    from shared.benchmarks.meta import baseline_report
    from shared.provenance import commit

    theirs = baseline_report(args.baseline, argv)
    report["baseline"] = {"tree": str(Path(args.baseline).resolve()),
                          "commit": commit(Path(args.baseline)), "report": theirs}  # fmt: skip
    report["speedup_vs_baseline"] = {
        name: pick(theirs, name) / pick(report, name)
        for name in pick(report, None)
        if pick(theirs, name) and pick(report, name)
    }
    return report


def sim_main(cfg: BenchConfig, args) -> int:
    from shared.benchmarks.sim import format_report, run_sim_bench

    report = run_sim_bench(cfg, progress=not args.json)
    argv = ["bench", "sim", "--json"] + [
        a for r in cfg.resolutions for a in ("--resolution", str(r))
    ]
    argv += [a for c in cfg.contacts for a in ("--contact", c)]
    argv += (["--quick"] if cfg.quick else []) + ([] if cfg.pybullet else ["--no-pybullet"])

    def cpu(r: dict, name: str | None):
        if name is None:
            return list(r["configs"])
        return r["configs"].get(name, {}).get("cpu_s_per_sim_s")

    return _print(_with_baseline(report, args, argv, "configs", cpu), args, format_report)


def episode_main(cfg: EpisodeBenchConfig, args) -> int:
    from shared.benchmarks.episode import format_report, run_episode_bench

    report = run_episode_bench(cfg)
    argv = ["bench", "episode", "--json"] + [a for c in cfg.contacts for a in ("--contact", c)]
    if cfg.task != EpisodeBenchConfig.task:
        argv += ["--task", cfg.task]

    def cpu(r: dict, name: str | None):
        if name is None:
            return [r["contact"]] + [c for c in r if isinstance(r[c], dict) and "contact" in r[c]]
        return (
            r["cpu_s_per_episode"]
            if r.get("contact") == name
            else r.get(name, {}).get("cpu_s_per_episode")
        )

    return _print(_with_baseline(report, args, argv, "episode", cpu), args, format_report)


@dataclass(frozen=True)
class QuickConfig:
    quick: bool = opt(False)
    """Shorter runs (noisier numbers)."""


def learner_main(cfg: QuickConfig, args) -> int:
    from shared.benchmarks.learner import format_report, run_learner_bench

    return _print(run_learner_bench(repeats=2 if cfg.quick else 5), args, format_report)


def transport_main(cfg: TransportBenchConfig, args) -> int:
    from services.learner.service import intake_cost
    from shared.benchmarks.transport import format_report, run_transport_bench

    quiet = (lambda s: None) if args.json else print
    r = run_transport_bench(cfg, progress=quiet, intake=intake_cost)
    return _print(r, args, format_report)


def training_main(cfg: TrainingBenchConfig, args) -> int:
    from shared.benchmarks.training import format_report, run_training_bench

    return _print(run_training_bench(cfg), args, format_report)


def crumple_main(cfg: CrumpleBenchConfig, args) -> int:
    from shared.benchmarks.crumple import format_report, run_crumple_bench

    quiet = (lambda s: None) if args.json else print
    return _print(run_crumple_bench(cfg, progress=quiet), args, format_report)


def soak_main(cfg: SoakBenchConfig, args) -> int:
    from shared.benchmarks.soak import format_report, run_soak_bench

    report = run_soak_bench(cfg, progress=not args.json)
    _print(report, args, format_report)
    return 0 if report["flat"] else 1


def profile_main(cfg: ProfileBenchConfig, args) -> int:
    from shared.benchmarks.profile import format_report, run_profile_bench

    return _print(run_profile_bench(cfg), args, format_report)


def settle_main(cfg: SettleBenchConfig, args) -> int:
    from shared.benchmarks.settle import format_report, run_settle_bench

    quiet = (lambda s: None) if args.json else print
    return _print(run_settle_bench(cfg, progress=quiet), args, format_report)


def fuzz_main(cfg: FuzzBenchConfig, args) -> int:
    from shared.benchmarks.fuzz import format_report, run_fuzz_bench

    report = run_fuzz_bench(cfg, progress=not args.json)
    _print(report, args, format_report)
    return 1 if report["crashed"] else 0


def ab_main(cfg: AbBenchConfig, args) -> int:
    from shared.benchmarks.ab import format_report, run_ab_bench

    return _print(run_ab_bench(cfg, progress=not args.json), args, format_report)


def bag_main(cfg: BagBenchConfig, args) -> int:
    from shared.benchmarks.bag import format_report, run_bag_bench

    return _print(run_bag_bench(cfg, progress=not args.json), args, format_report)


def view_main(cfg: QuickConfig, args) -> int:
    from shared.benchmarks.view import format_report, run_view_bench

    return _print(run_view_bench(max_steps=1 if cfg.quick else 2), args, format_report)


COMMANDS = {
    "bag": Command(
        "bench bag",
        "CPU seconds of a bag episode per method (shake, the fixed blow, the learned blow "
        "with --checkpoint), per blow and per 10 ms frame, and of a training update",
        BagBenchConfig,
        bag_main,
        extra=_json_flag,
    ),
    "sim": Command(
        "bench sim",
        "ms per physics step and CPU-s per simulated second, each contact model side by side, "
        "and PyBullet's cloth in the same run",
        BenchConfig,
        sim_main,
        extra=_baseline_flag,
    ),
    "episode": Command(
        "bench episode",
        "CPU seconds of one 5-step dextairity-fixed episode on xlarge-rect, split into "
        "physics, rendering and kinematics, for each contact model",
        EpisodeBenchConfig,
        episode_main,
        extra=_baseline_flag,
    ),
    "profile": Command(
        "bench profile",
        "where one episode's physics time goes, section by section of the compiled frame "
        "(air, drag, rebuild test, broad phase, predict, constraints, contacts, table)",
        ProfileBenchConfig,
        profile_main,
        extra=_json_flag,
    ),
    "settle": Command(
        "bench settle",
        "how the cell's settles end: frames each ran (and how many hit the cap), the "
        "particles' speeds when it ended, the rebuilds during it",
        SettleBenchConfig,
        settle_main,
        extra=_json_flag,
    ),
    "fuzz": Command(
        "bench fuzz",
        "every message decoder fed mutated valid messages (a seeded random campaign): "
        "verdicts, cases per second, the slowest case; exits 1 on any crash",
        FuzzBenchConfig,
        fuzz_main,
        extra=_json_flag,
    ),
    "ab": Command(
        "bench ab",
        "the blow scene in this code and in another checkout, in alternating processes "
        "(both see the same machine): ms per step of each and the ratio",
        AbBenchConfig,
        ab_main,
        extra=_json_flag,
    ),
    "learner": Command(
        "bench learner",
        "updates per second of each network, replay sampling, decision time, one core",
        QuickConfig,
        learner_main,
        extra=_json_flag,
    ),
    "transport": Command(
        "bench transport",
        "one learner's intake from many sources (outboxes, reliable puts, storing, acks) next "
        "to raw Zenoh, and a weights version to many actors through shared memory and TCP",
        TransportBenchConfig,
        transport_main,
        extra=_json_flag,
    ),
    "training": Command(
        "bench training",
        "episodes per wall minute and per CPU-hour of a real launch (learner and actors), "
        "side by side with another checkout of the code (--baseline DIR)",
        TrainingBenchConfig,
        training_main,
        extra=_json_flag,
    ),
    "crumple": Command(
        "bench crumple",
        "how crumpled the starts are (their coverage) as the model is and with one suspect "
        "changed at a time (bending, air drag, self-friction, damping, hold, resolution)",
        CrumpleBenchConfig,
        crumple_main,
        extra=_json_flag,
    ),
    "soak": Command(
        "bench soak",
        "a real launch kept going for many minutes: memory, open files, threads and outboxes "
        "sampled, the verdict whether they stay flat (exit 1 if not)",
        SoakBenchConfig,
        soak_main,
        extra=_json_flag,
    ),
    "view": Command(
        "bench view",
        "what step views and live logging cost the actor",
        QuickConfig,
        view_main,
        extra=_json_flag,
    ),
}

"""``dextairity bench sim|episode|learner|transport|view``: speed figures, printed side by side
(``--json``: the report as JSON)."""

from __future__ import annotations

import json
from dataclasses import dataclass

from shared.benchmarks.episode import EpisodeBenchConfig
from shared.benchmarks.sim import BenchConfig
from shared.options import Command, opt


def _json_flag(p) -> None:
    p.add_argument("--json", action="store_true", help="print the report as JSON only")


def _print(report: dict, args, fmt) -> int:
    print(json.dumps(report, indent=2) if args.json else fmt(report))
    return 0


def sim_main(cfg: BenchConfig, args) -> int:
    from shared.benchmarks.sim import format_report, run_sim_bench

    return _print(run_sim_bench(cfg, progress=not args.json), args, format_report)


def episode_main(cfg: EpisodeBenchConfig, args) -> int:
    from shared.benchmarks.episode import format_report, run_episode_bench

    return _print(run_episode_bench(cfg), args, format_report)


@dataclass(frozen=True)
class QuickConfig:
    quick: bool = opt(False)
    """Shorter runs (noisier numbers)."""


@dataclass(frozen=True)
class TransportBenchConfig:
    actors: int = opt(2)
    """Actor (publisher) processes."""
    quick: bool = opt(False)
    """Fewer messages (noisier numbers)."""


def learner_main(cfg: QuickConfig, args) -> int:
    from shared.benchmarks.learner import format_report, run_learner_bench

    return _print(run_learner_bench(repeats=2 if cfg.quick else 5), args, format_report)


def transport_main(cfg: TransportBenchConfig, args) -> int:
    from shared.benchmarks.transport import format_report, run_transport_bench

    r = run_transport_bench(actors=cfg.actors, messages=100 if cfg.quick else 400)
    return _print(r, args, format_report)


def view_main(cfg: QuickConfig, args) -> int:
    from shared.benchmarks.view import format_report, run_view_bench

    return _print(run_view_bench(max_steps=1 if cfg.quick else 2), args, format_report)


COMMANDS = {
    "sim": Command(
        "bench sim",
        "ms per physics step and CPU-s per simulated second, each contact model side by side, "
        "and PyBullet's cloth in the same run",
        BenchConfig,
        sim_main,
        extra=_json_flag,
    ),
    "episode": Command(
        "bench episode",
        "CPU seconds of one 5-step dextairity-fixed episode on xlarge-rect, split into "
        "physics, rendering and kinematics, for each contact model",
        EpisodeBenchConfig,
        episode_main,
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
        "transitions/s through our code next to raw Zenoh, and weights latency",
        TransportBenchConfig,
        transport_main,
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

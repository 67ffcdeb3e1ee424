"""The ``dextairity`` command line: one entry point, one subcommand per job.

Usage::

    dextairity demo --asset xlarge-rect --seed 3 --out demo_out
    dextairity bench sim --json

Each subcommand parses its arguments here and hands a validated config to a library function;
errors in the input come back as one line naming the field and the value, with exit code 2.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence


def _demo(args: argparse.Namespace) -> int:
    from shared.sim.demo import DemoConfig, run_demo

    cfg = DemoConfig(
        asset=args.asset,
        seed=args.seed,
        out=args.out,
        resolution=args.resolution,
        thrust_n=args.thrust,
        gif=not args.no_gif,
    )
    result = run_demo(cfg, progress=not args.quiet)
    print(json.dumps(result.summary(), indent=2))
    return 0


def _bench(args: argparse.Namespace) -> int:
    if args.target == "sim":
        from shared.sim.bench import BenchConfig, format_report, run_sim_bench

        res = tuple(args.resolution) if args.resolution else BenchConfig.resolutions
        report = run_sim_bench(
            BenchConfig(resolutions=res, quick=args.quick, pybullet=not args.no_pybullet),
            progress=not args.json,
        )
        print(json.dumps(report, indent=2) if args.json else format_report(report))
        return 0
    raise ValueError(f"bench target = {args.target!r}: expected one of ['sim']")


def build_parser() -> argparse.ArgumentParser:
    from shared.sim.catalog import ASSET_KINDS

    parser = argparse.ArgumentParser(
        prog="dextairity",
        description="Cloth and bag manipulation with air: simulator, training, robot bridge.",
    )
    sub = parser.add_subparsers(dest="command", required=True)

    demo = sub.add_parser(
        "demo",
        help="crumple a cloth, grasp it, blow it flat, place it; writes frames and coverage",
        description="Crumple a cloth, grasp two points, lift and stretch it, blow at it, place "
        "it; write top-down PNG frames, a GIF and the coverage after each phase.",
    )
    demo.add_argument(
        "--asset",
        default="xlarge-rect",
        choices=ASSET_KINDS,
        help="cloth to use (default: xlarge-rect, 0.8-0.95 m edges)",
    )
    demo.add_argument("--seed", type=int, default=0, help="seed of the cloth and its crumpling")
    demo.add_argument("--out", default="demo_out", help="output folder (default: demo_out)")
    demo.add_argument(
        "--resolution",
        type=int,
        default=40,
        help="particles along the cloth's longest edge (default 40)",
    )
    demo.add_argument(
        "--thrust", type=float, default=None, help="jet thrust J in N (default: AirConfig's)"
    )
    demo.add_argument("--no-gif", action="store_true", help="write PNG frames only")
    demo.add_argument("--quiet", action="store_true", help="no progress bar")
    demo.set_defaults(func=_demo)

    bench = sub.add_parser("bench", help="measure speed", description="Benchmarks.")
    bench.add_argument("target", choices=["sim"], help="what to measure")
    bench.add_argument("--json", action="store_true", help="print JSON only")
    bench.add_argument("--quick", action="store_true", help="shorter runs (noisier numbers)")
    bench.add_argument("--no-pybullet", action="store_true", help="skip the PyBullet reference")
    bench.add_argument(
        "--resolution",
        type=int,
        action="append",
        help="cloth resolution to measure (repeatable; default 40 and 64)",
    )
    bench.set_defaults(func=_bench)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except ValueError as exc:
        print(f"dextairity {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"dextairity {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())

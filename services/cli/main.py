"""The ``dextairity`` command line: a thin dispatcher over one module per command.

Usage::

    dextairity demo --task xlarge-rect --seed 3 --out demo_out
    dextairity eval --method dextairity-fixed --method flingbot-plus --task xlarge-rect
    dextairity train --method dextairity --stage blow --episodes 64 --run blow
    dextairity launch --actors 2 --run first --episodes 8 --rerun save runs/first/live.rrd
    dextairity view first --web                       # or --save first.rrd, or a native viewer
    dextairity export grasp2 --out weights/grasp-normal-rect
    dextairity bench sim --json

Each command is a ``shared.options.Command`` in its own module: its flags come from its config
dataclass (one default, one docstring, in one place). Only the chosen command's module is
imported. A bad value prints one line naming the field (exit 2); any other error keeps its
traceback.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

COMMANDS: dict[str, str] = {
    "demo": "shared.viewing.demo:COMMAND",
    "eval": "services.cli.evaluate:COMMAND",
    "results": "services.cli.results:COMMAND",
    "train": "services.learner.inprocess:COMMAND",
    "launch": "services.launch.launch:COMMAND",
    "learner": "services.learner.service:COMMAND",
    "actor": "services.actor.service:COMMAND",
    "export": "services.cli.export:COMMAND",
    "view": "services.cli.view:COMMAND",
    "curves": "services.cli.curves:COMMAND",
    "blow-stats": "services.cli.blow_stats:COMMAND",
    "router": "services.cli.router:COMMAND",
}
"""Command name -> ``module:attribute`` of its Command."""
GROUPS: dict[str, tuple[str, str]] = {
    "bench": (
        "measure speed (benchmarks print numbers side by side)",
        "services.cli.bench:COMMANDS",
    ),
    "mcap": ("episode files", "services.cli.mcap:COMMANDS"),
    "bridge": (
        "the real cell: check its devices, calibrate its cameras",
        "services.cli.bridge:COMMANDS",
    ),
    "bag": ("bag opening on the simulated bags", "services.cli.bag:COMMANDS"),
}
"""Command groups: name -> (help, ``module:attribute`` of {subcommand: Command})."""


def _load(ref: str):
    module, attr = ref.split(":")
    return getattr(importlib.import_module(module), attr)


def build_parser() -> argparse.ArgumentParser:
    """The whole command line (imports every command's module: for --help and tests)."""
    parser = argparse.ArgumentParser(
        prog="dextairity",
        description="Cloth and bag manipulation with air: simulator, training, robot bridge.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, ref in COMMANDS.items():
        cmd = _load(ref)
        cmd.add_to(sub.add_parser(name, help=cmd.help, description=cmd.description or cmd.help))
    for name, (help_, ref) in GROUPS.items():
        group = sub.add_parser(name, help=help_, description=help_)
        inner = group.add_subparsers(dest="target", required=True, metavar="TARGET")
        for sub_name, cmd in _load(ref).items():
            cmd.add_to(
                inner.add_parser(sub_name, help=cmd.help, description=cmd.description or cmd.help)
            )
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] in COMMANDS:
        return _load(COMMANDS[argv[0]]).main(argv[1:], prog=f"dextairity {argv[0]}")
    if len(argv) >= 2 and argv[0] in GROUPS and argv[1] in (cmds := _load(GROUPS[argv[0]][1])):
        return cmds[argv[1]].main(argv[2:], prog=f"dextairity {argv[0]} {argv[1]}")
    build_parser().parse_args(argv)  # prints the help or what is wrong, and exits
    return 2


if __name__ == "__main__":
    sys.exit(main())

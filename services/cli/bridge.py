"""``dextairity bridge check``: the real cell's devices (services.robot_bridge)."""

from __future__ import annotations

import json
from dataclasses import dataclass

from shared.options import Command, opt


@dataclass(frozen=True)
class CheckConfig:
    cell: str = opt(metavar="CELL.toml")
    """The cell file (addresses, placement, limits, grippers, pump, cameras)."""
    timeout: float = opt(5.0)
    """Seconds to wait for each device to answer."""
    json: bool = opt(False)
    """Print the reports as JSON instead of a table."""


def check_main(cfg: CheckConfig, args) -> int:
    from services.robot_bridge.cell_file import load_cell_file
    from services.robot_bridge.check import check_cell, format_reports

    reports = check_cell(load_cell_file(cfg.cell), connect_timeout=cfg.timeout)
    if cfg.json:
        print(json.dumps([r.as_json() for r in reports], indent=1))
    else:
        print(format_reports(reports))
    return 0 if all(r.ok for r in reports) else 1


COMMANDS = {
    "check": Command(
        "bridge check",
        "connect to every device of a cell file, print its state, move nothing",
        CheckConfig,
        check_main,
        description="Open each arm read-only (the program on the pendant keeps running), ask the "
        "WSG50 its width, read the RG2's and the pump's outputs, take one frame of each "
        "camera; one line a device, OK or FAIL with the reason. Exit 1 when any device fails.",
    ),
}

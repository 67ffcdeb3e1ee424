"""``dextairity bridge check|calibrate|run``: the real cell (services.robot_bridge)."""

from __future__ import annotations

import json
from dataclasses import dataclass

from services.robot_bridge.run import COMMAND as RUN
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


@dataclass(frozen=True)
class CalibrateConfig:
    cell: str = opt(metavar="CELL.toml")
    """The cell file (its [board] and each camera's intrinsics)."""
    camera: tuple[str, ...] = opt((), metavar="NAME")
    """Calibrate only this camera (repeatable; default: every camera of the cell file)."""
    frames: int = opt(10)
    """Frames per camera (their poses are averaged; their spread is printed)."""
    save: bool = opt(True)
    """Write the extrinsics into the cell file (the old file kept as CELL.toml.bak)."""
    timeout: float = opt(2.0)
    """Seconds to wait for a camera's frame."""

    def __post_init__(self) -> None:
        from shared.validation import check_range

        check_range("frames", self.frames, lo=1, hi=1000)


def calibrate_main(cfg: CalibrateConfig, args) -> int:
    from services.robot_bridge.calibrate import calibrate_camera, save_extrinsics
    from services.robot_bridge.cell_file import load_cell_file
    from services.robot_bridge.devices import DeviceError

    cell = load_cell_file(cfg.cell)
    names = list(cfg.camera) or sorted(cell.cameras)
    if not names:
        print(f"{cfg.cell}: no [cameras.*] to calibrate")
        return 1
    done, failed = {}, 0
    for name in names:
        try:
            cal = calibrate_camera(cell, name, cfg.frames, cfg.timeout)
        except DeviceError as e:
            print(f"FAIL {e}")
            failed += 1
            continue
        print(f"OK   {cal.summary()}")
        done[name] = cal.extrinsics
    if done and cfg.save:
        bak = save_extrinsics(cfg.cell, done)
        print(
            f"wrote the extrinsics of {', '.join(done)} into {cfg.cell} (the previous file: {bak})"
        )
    return 1 if failed else 0


COMMANDS = {
    "calibrate": Command(
        "bridge calibrate",
        "each camera's pose in the cell from a ChArUco board on the table; residuals printed, "
        "saved into the cell file",
        CalibrateConfig,
        calibrate_main,
        description="Find the cell file's [board] in --frames frames of each camera, solve its "
        "pose with the camera's intrinsics, and turn it into camera-to-cell extrinsics (the "
        "board's place on the table known); print the reprojection error and the spread of "
        "the frames' poses; write cameras.NAME.extrinsics into the cell file.",
    ),
    "check": Command(
        "bridge check",
        "connect to every device of a cell file, print its state, move nothing",
        CheckConfig,
        check_main,
        description="Open each arm read-only (the program on the pendant keeps running), ask the "
        "WSG50 its width, read the RG2's and the pump's outputs, take one frame of each "
        "camera; one line a device, OK or FAIL with the reason. Exit 1 when any device fails.",
    ),
    "run": RUN,
}

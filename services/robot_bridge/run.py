"""``dextairity bridge run``: the real cell as an episode source of a run, like a sim actor.

Usage::

    dextairity bridge run --run r1 --connect tcp/HOST:7447 --cell cell.toml --cloth towel
    dextairity bridge run ... --dry-run      # every command checked, nothing sent to the arms
    dextairity bridge run --run b1 --connect tcp/HOST:7447 --cell bag-cell.toml \
        --task bag-train --stage bag          # bag opening: the bag network, fine-tuned here

Connects the cell's devices behind the safety supervisor (``connect``), the top camera's
view onto the simulator's grids (``vision.TopView``), the empty table as the background (the
operator clears it first), then runs the shared source loop (``shared.acting.source.
run_source``) on ``env.RobotCell`` with role ``bridge``: it follows the learner's weights,
runs the same closed-loop policy as the sim actors, streams the same transitions and views,
and the learner stores its episodes under its own id (``bridge-0``: its own tab in
``dextairity view``). Before each episode it asks the operator to lay a crumpled cloth down
(Enter when done) and keeps who and when in the episode's notes. A protective stop in an
episode ends it incomplete; before the next one the operator is told what stopped (Enter once
the cause is cleared) and the arms are unlocked, restarted and sent home (``env.RobotCell``).
The controllers' watchdog is kicked by the supervisor's heartbeat thread. Ctrl-C stops it:
the pump off, the cloth put down, the arms home.

A bag task (``--task bag-train`` etc., ``--stage bag``) runs ``bag_env.RobotBagCell``
instead: before each episode the arms take the seed's grip and the operator hangs the closed
bag between the open fingers (Enter); the top camera's depth and the side camera's area make
the same observations and rewards as the simulated bag's.
"""

from __future__ import annotations

import json
import sys
from collections.abc import Callable
from dataclasses import dataclass

from shared.acting.source import SourceConfig
from shared.options import Command, nested, opt
from shared.sim.bag import BAGS
from shared.validation import ConfigError, check_range

BAG_TASKS = tuple(BAGS)

BRIDGE_SLOT = 9_999
"""The bridge's training slot by default (the actors take 0, 1, ...): its episodes' seeds
label them; a person crumples the cloth."""


@dataclass(frozen=True)
class BridgeRunConfig:
    cell: str = opt(metavar="CELL.toml")
    """The cell file (devices, limits, calibrated cameras, cloths)."""
    cloth: str = opt("")
    """The cloth on the table (cloth-unfold): a name of the cell file's [cloths] (its flat
    size)."""
    source: SourceConfig = nested(SourceConfig, source_id="bridge-0", slot=BRIDGE_SLOT)
    task: str = opt("cloth-unfold", choices=("cloth-unfold", *BAG_TASKS))
    """What the cell does: unfold a cloth, or open a bag (with --stage bag: the bag network;
    the bag a name of the cell file's [bags], with its open threshold)."""
    dry_run: bool = opt(False)
    """Check every command against the safety limits and send none to the arms, grippers or
    pump (the cameras are read)."""
    operator: str = opt("operator")
    """Who resets the cloth (kept with each episode)."""
    wait: bool = opt(True)
    """Wait for the operator's Enter before each episode (off: a replay, a test)."""
    threshold: float = opt(40.0)
    """Colour difference from the empty table that counts as cloth (0-255)."""
    record_cameras: bool = opt(True)
    """Keep every frame of every camera, per episode, in RUN/actors/ID/cameras/SEED.mcap
    (shared.recording.cameras: colour, depth, calibration, what the cell did)."""

    def __post_init__(self) -> None:
        check_range("threshold", self.threshold, lo=1.0, hi=254.0)
        if self.task == "cloth-unfold" and not self.cloth:
            raise ConfigError("--cloth: missing: the cloth-unfold task needs the cloth on the "
                              "table (a name of the cell file's [cloths])")  # fmt: skip


def operator_prompt(cfg: BridgeRunConfig, request: Callable[[int], str], log=print):
    """Before each episode: ask the operator ``request(seed)``, wait for Enter (with
    --wait); who did it, for the episode's notes."""

    def ask(seed: int) -> dict[str, str]:
        if cfg.wait:
            log(f"bridge: {request(seed)}, then press Enter")
            if sys.stdin.readline() == "":
                raise KeyboardInterrupt  # stdin closed: nobody is there to reset the cell
        return {"who": cfg.operator}

    return ask


def operator_attend(cfg: BridgeRunConfig, log=print):
    """Tell the operator what stopped the cell; wait for Enter (with --wait)."""

    def attend(message: str) -> None:
        log(f"bridge: {message}" + (" (press Enter)" if cfg.wait else ""))
        if cfg.wait and sys.stdin.readline() == "":
            raise KeyboardInterrupt  # stdin closed: nobody is there to clear the cell

    return attend


def run_bridge(cfg: BridgeRunConfig, log=print) -> dict:
    from services.robot_bridge.cell_file import load_cell_file
    from services.robot_bridge.connect import connect_cell
    from services.robot_bridge.env import RobotCell
    from services.robot_bridge.vision import FrontView, TopView
    from shared.acting.source import run_source

    cell = load_cell_file(cfg.cell)
    if "top" not in cell.cameras:
        raise ConfigError(f"cell file {cell.path}: cameras.top: missing: the coverage is read "
                          "from the top camera")  # fmt: skip
    bag = cfg.task in BAG_TASKS
    view = None if bag else TopView(cell.cameras["top"], threshold=cfg.threshold)
    with connect_cell(cell, dry_run=cfg.dry_run) as dev:
        from shared.runs import resolve_run

        run_dir = resolve_run(cfg.source.run, cfg.source.runs_root).dir
        record_to = run_dir / "actors" / cfg.source.source_id / "cameras"
        front = None
        if "front" in cell.cameras and not bag:  # the stretch by the front camera
            front = (dev.cameras["front"], FrontView(cell.cameras["front"],
                                                     threshold=cfg.threshold))  # fmt: skip
        keep = record_to if cfg.record_cameras else None
        if bag:
            from services.robot_bridge.bag_env import RobotBagCell

            def hang(seed: int) -> str:
                return (f"hang the {cfg.task} closed by its mouth corners between the open "
                        f"fingers (episode seed {seed}): the grippers close")  # fmt: skip

            # No side camera: RobotBagCell refuses the cell file, naming cameras.side.
            env = RobotBagCell(cell, dev.supervisor, dev.cameras["top"], dev.cameras.get("side"),
                               cfg.task, operator_prompt(cfg, hang, log),
                               attend=operator_attend(cfg, log), cameras=dev.cameras,
                               record_to=keep, colour_threshold=cfg.threshold)  # fmt: skip
        else:

            def lay(seed: int) -> str:
                return (f"lay the {cfg.cloth} down crumpled (episode seed {seed}), clear the "
                        "table of anything else")  # fmt: skip

            env = RobotCell(cell, dev.supervisor, dev.cameras["top"], view, cfg.cloth,
                            operator_prompt(cfg, lay, log), attend=operator_attend(cfg, log),
                            cameras=dev.cameras, record_to=keep, front=front)  # fmt: skip
        try:
            if cfg.wait and not bag:
                log("bridge: clear the table (no cloth), then press Enter")
                sys.stdin.readline()
            env.capture_background()
            log(f"bridge: {cfg.source.source_id} on {cell.path} "
                f"({'dry run: nothing is sent' if cfg.dry_run else 'live'})")  # fmt: skip
            stats = run_source(cfg.source, env, role="bridge", log=log)
        finally:
            env.close()
        stats["commands"] = len(dev.supervisor.log)
        stats["sent"] = sum(c.sent for c in dev.supervisor.log)
        stats["events"] = dev.supervisor.events
        stats["recoveries"] = env.recoveries
        stats["camera_logs"] = [str(p) for p in env.camera_logs]
    return stats


def main(cfg: BridgeRunConfig, args) -> int:
    stats = run_bridge(cfg, log=lambda s: print(s, flush=True))
    print(json.dumps(stats), flush=True)
    return 0


COMMAND = Command(
    "bridge run",
    "the real cell as an episode source of a run: the learner's weights, the same policy and "
    "transitions as a sim actor, role bridge",
    BridgeRunConfig,
    main,
    description="Connect the cell file's devices behind the safety supervisor, read the top "
    "camera onto the simulator's grids, and run episodes with the newest weights of RUN, "
    "streaming transitions and views to its learner over Zenoh with role 'bridge'; the "
    "operator resets the cloth between episodes (Enter).",
)

if __name__ == "__main__":
    sys.exit(COMMAND.main())

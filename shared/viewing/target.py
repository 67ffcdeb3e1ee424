"""Where a run's live views go in Rerun (``--rerun``): parsed without importing Rerun.

Usage::

    target = parse_target(["connect", "rerun+http://127.0.0.1:9876/proxy"])  # or spawn, save F
    target.argv()                # ["--rerun", "connect", "rerun+http://127.0.0.1:9876/proxy"]
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

from shared.validation import ConfigError

DEFAULT_VIEWER = "rerun+http://127.0.0.1:9876/proxy"
MODES = ("spawn", "connect", "save")
HELP = (
    "stream to Rerun while running: spawn (a native viewer), connect [ADDR] (default "
    f"{DEFAULT_VIEWER}) or save FILE.rrd"
)


@dataclass(frozen=True)
class RerunTarget:
    mode: str
    """"spawn" (start a native viewer), "connect" (to a viewer or server) or "save"."""
    arg: str = ""
    """The address to connect to, or the .rrd file to save."""

    def for_process(self, name: str) -> RerunTarget:
        """The target a child process ``name`` of ``dextairity launch`` gets: the same viewer,
        or its own file beside FILE (FILE.NAME.rrd)."""
        if self.mode == "save":
            p = Path(self.arg)
            return RerunTarget("save", str(p.with_name(f"{p.stem}.{name}{p.suffix or '.rrd'}")))
        return self

    def argv(self) -> list[str]:
        return ["--rerun", self.mode] + ([self.arg] if self.arg else [])

    def attach(self, rec, bp) -> None:
        """Send ``rec`` (a rerun.RecordingStream) here, with blueprint ``bp``."""
        if self.mode == "spawn":
            check_display()
            rec.spawn(default_blueprint=bp)
        elif self.mode == "connect":
            rec.connect_grpc(self.arg, default_blueprint=bp)
        else:
            Path(self.arg).parent.mkdir(parents=True, exist_ok=True)
            rec.save(self.arg, default_blueprint=bp)


def check_display(what: str = "--rerun spawn") -> None:
    """A native viewer needs a screen: refuse ``what`` clearly where there is none."""
    if os.name == "posix" and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        instead = (
            "use `--rerun save FILE.rrd` (open it elsewhere with `rerun FILE.rrd`), `--rerun "
            "connect ADDR` to a viewer on another machine, or `dextairity view RUN --web` "
            "afterwards"
            if what.startswith("--rerun")
            else "use --web (a web viewer on localhost; --screenshot PNG photographs it) or "
            "--save FILE.rrd (open it elsewhere with `rerun FILE.rrd`)"
        )
        raise ConfigError(
            f"{what}: no display here (DISPLAY and WAYLAND_DISPLAY are unset), so no native "
            f"viewer can open; {instead}"
        )


def parse_target(values: list[str] | None) -> RerunTarget | None:
    """``--rerun`` values: [spawn] | [connect] | [connect, ADDR] | [save, FILE]; None: off."""
    if not values:
        return None
    mode, rest = values[0], values[1:]
    if mode not in MODES:
        raise ValueError(f"--rerun = {values}: expected spawn, connect [ADDR] or save FILE")
    if mode == "spawn" and rest:
        raise ValueError(f"--rerun spawn takes no argument: got {rest}")
    if mode == "connect":
        if len(rest) > 1:
            raise ValueError(f"--rerun connect takes one address: got {rest}")
        addr = rest[0] if rest else DEFAULT_VIEWER
        if not addr.startswith(("rerun://", "rerun+http://", "rerun+https://")):
            raise ValueError(
                f"--rerun connect address = {addr!r}: expected a Rerun gRPC URL like "
                f"{DEFAULT_VIEWER!r}"
            )
        return RerunTarget("connect", addr)
    if mode == "save":
        if len(rest) != 1:
            raise ValueError(f"--rerun save takes one FILE.rrd: got {rest}")
        if not rest[0].endswith(".rrd"):
            raise ValueError(f"--rerun save file = {rest[0]!r}: expected a name ending in .rrd")
        return RerunTarget("save", rest[0])
    return RerunTarget("spawn")

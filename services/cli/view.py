"""``dextairity view RUN``: browse a run in Rerun (shared.viewing.view)."""

from __future__ import annotations

import json
from dataclasses import dataclass

from services.cli.common import RunArgs
from shared.options import Command, opt, quiet_flag
from shared.validation import ConfigError


@dataclass(frozen=True)
class ViewConfig(RunArgs):
    episode: tuple[str, ...] = opt((), metavar="SOURCE/N")
    """Only this episode: SOURCE/N (e.g. actor-0/3) or N (default: all)."""
    save: str | None = opt(None, metavar="FILE.rrd")
    """Write the recording to this file."""
    web: bool = opt(False)
    """Serve the web viewer on localhost."""
    web_port: int = opt(9090)
    """Web viewer port."""
    grpc_port: int = opt(9876)
    """Data port."""
    bind: str = opt("127.0.0.1")
    """Address the web viewer listens on (127.0.0.1: this machine only; reach it from
    elsewhere with ssh -L 9090:localhost:9090 -L 9876:localhost:9876)."""
    screenshot: str | None = opt(None, metavar="FILE.png")
    """With --web: photograph the viewer in headless Chromium, then stop."""
    wait: float = opt(10.0)
    """Seconds before the first screenshot (then until the viewer has drawn, at most 120 s)."""

    def __post_init__(self) -> None:
        if self.screenshot and not self.web:
            raise ConfigError("--screenshot needs --web (it photographs the web viewer)")


def main(cfg: ViewConfig, args) -> int:
    from shared.viewing.view import view_run

    out = view_run(
        cfg.run,
        episodes=list(cfg.episode) or None,
        save=cfg.save,
        web=cfg.web,
        web_port=cfg.web_port,
        grpc_port=cfg.grpc_port,
        screenshot=cfg.screenshot,
        screenshot_wait_s=cfg.wait,
        runs_root=cfg.runs_root,
        progress=not args.quiet,
        bind=cfg.bind,
    )
    print(json.dumps(out, indent=2))
    if cfg.save:
        print(f"wrote {cfg.save}: open it with `rerun {cfg.save}`")
    return 0


COMMAND = Command(
    "view",
    "browse a run in Rerun: what each step saw and chose, and how training went",
    ViewConfig,
    main,
    description="Build a Rerun recording from a run's MCAP files (per episode: camera, "
    "value-map heatmap with the chosen grasp, blower arrow, blow candidates, coverage; across "
    "the run: losses, eps, weights version, replay sizes, throughput, sources, coverage over "
    "training) and open the viewer, save it, or serve the web viewer.",
    extra=quiet_flag,
)

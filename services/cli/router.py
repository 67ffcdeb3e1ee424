"""``dextairity router``: a Zenoh router for runs across hosts (shared.transport.session)."""

from __future__ import annotations

from dataclasses import dataclass

from shared.options import Command, opt


@dataclass(frozen=True)
class RouterConfig:
    listen: tuple[str, ...] = opt(())
    """Endpoints to listen on (none: the config file's, or tcp/0.0.0.0:7447 without one; a
    secure config's TLS endpoints are never joined by a plain-TCP default)."""
    config: str | None = opt(None, metavar="FILE.json5")
    """A Zenoh JSON5 config (TLS, access control)."""

    def __post_init__(self) -> None:
        from shared.validation import check_file

        check_file("config", self.config)


def main(cfg: RouterConfig, args) -> int:
    from shared.transport.session import run_router

    listen = list(cfg.listen) or ([] if cfg.config else ["tcp/0.0.0.0:7447"])
    run_router(listen, cfg.config, log=lambda s: print(s, flush=True))
    return 0


COMMAND = Command(
    "router",
    "a Zenoh router for runs across hosts",
    RouterConfig,
    main,
    description="Run a Zenoh router (PyPI ships no zenohd binary) until SIGTERM/SIGINT.",
)

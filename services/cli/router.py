"""``dextairity router``: a Zenoh router for runs across hosts (shared.transport.session)."""

from __future__ import annotations

from dataclasses import dataclass

from shared.options import Command, opt


@dataclass(frozen=True)
class RouterConfig:
    listen: tuple[str, ...] = opt(("tcp/0.0.0.0:7447",))
    """Endpoints to listen on."""
    config: str | None = opt(None, metavar="FILE.json5")
    """A Zenoh JSON5 config (TLS, access control)."""


def main(cfg: RouterConfig, args) -> int:
    from shared.transport.session import run_router

    run_router(list(cfg.listen), cfg.config, log=lambda s: print(s, flush=True))
    return 0


COMMAND = Command(
    "router",
    "a Zenoh router for runs across hosts",
    RouterConfig,
    main,
    description="Run a Zenoh router (PyPI ships no zenohd binary) until SIGTERM/SIGINT.",
)

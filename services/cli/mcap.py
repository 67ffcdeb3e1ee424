"""``dextairity mcap recover FILE``: rewrite a truncated episode file into a valid one."""

from __future__ import annotations

from dataclasses import dataclass

from shared.options import Command, opt


@dataclass(frozen=True)
class RecoverConfig:
    file: str = opt(positional=True)
    """The MCAP file to recover."""
    out: str | None = opt(None, metavar="FILE.mcap")
    """Where to write (default: FILE.recovered.mcap)."""


def recover_main(cfg: RecoverConfig, args) -> int:
    from shared.recording.episodes import recover

    out = cfg.out or str(cfg.file).removesuffix(".mcap") + ".recovered.mcap"
    kept = recover(cfg.file, out)
    print(f"recovered {kept} messages from {cfg.file} into {out}")
    return 0


COMMANDS = {
    "recover": Command(
        "mcap recover",
        "rewrite a truncated MCAP file into a valid one",
        RecoverConfig,
        recover_main,
    )
}

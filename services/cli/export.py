"""``dextairity export RUN --out DIR``: a run's networks as a small folder to ship."""

from __future__ import annotations

from dataclasses import dataclass

from shared.options import Command, opt
from shared.runs import DEFAULT_ROOT


@dataclass(frozen=True)
class ExportConfig:
    run: str = opt(positional=True)
    """A run (id or folder) or a checkpoint folder."""
    out: str = opt()
    """The folder to write (it must hold no checkpoint)."""
    runs_root: str = opt(DEFAULT_ROOT)
    """Where run ids live."""


def main(cfg: ExportConfig, args) -> int:
    from shared.learning.learner import Learner, export_weights

    out = export_weights(Learner.find(cfg.run, cfg.runs_root), cfg.out)
    _, state = Learner.read_state(out)
    c = state["config"]
    size = (out / "nets.safetensors").stat().st_size
    print(
        f"wrote {out}/nets.safetensors ({size / 1e6:.1f} MB) and state.json: {c['method']} "
        f"at stage {c['stage']!r}, {state['episodes']} episodes, updates {state['updates']}"
    )
    return 0


COMMAND = Command(
    "export",
    "copy a run's networks into a small folder to ship, evaluate or start from",
    ExportConfig,
    main,
    description="Write a checkpoint's networks and config (no optimiser, no replay) to a folder "
    "that eval --checkpoint / --grasp-checkpoint and launch / train --init read.",
)

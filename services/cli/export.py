"""``dextairity export RUN --out DIR``: a run's networks as a small folder to ship."""

from __future__ import annotations

import json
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
    optimiser: bool = opt(False)
    """Also Adam's state (a few MB more), so that `launch/learner --init DIR --continue` goes
    on with the training in a later session."""
    max_mb: float | None = opt(None)
    """No file larger than this many MB (the tensors spread over nets.1.safetensors, ...:
    what weights/ ships, under git's 2 MB per file)."""
    half: bool = opt(False)
    """Store the networks in float16 and Adam's moments in bfloat16: half the bytes, for
    shipping in git (loading upcasts to float32)."""


def main(cfg: ExportConfig, args) -> int:
    from shared.learning.learner import Learner, export_weights
    from shared.provenance import provenance

    ck = Learner.find(cfg.run, cfg.runs_root)
    made = {"exported": provenance()}
    for name in ("launch.json", "train.json"):  # what the run said it was made with
        for folder in (ck, ck.parent):
            if (folder / name).is_file():
                made["run"] = json.loads((folder / name).read_text())
    out = export_weights(
        ck,
        cfg.out,
        optimiser=cfg.optimiser,
        made_with=made,
        half=cfg.half,
        max_bytes=None if cfg.max_mb is None else int(cfg.max_mb * 1e6),
    )
    _, state = Learner.read_state(out)
    c = state["config"]
    files = sorted(state["sha256"])
    size = sum((out / f).stat().st_size for f in files)
    print(
        f"wrote {out}: {', '.join(files)} ({size / 1e6:.1f} MB) and state.json: {c['method']} "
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

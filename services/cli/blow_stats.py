"""``dextairity blow-stats RUN``: whether a run's blow actions differ in outcome
(shared.evaluation.blow_stats)."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from services.cli.common import RunArgs
from shared.options import Command, opt


@dataclass(frozen=True)
class BlowStatsConfig(RunArgs):
    out: str | None = opt(None, metavar="FILE.json")
    """Where to write the statistics (default RUN/blow_stats.json)."""


def main(cfg: BlowStatsConfig, args) -> int:
    from shared.evaluation.blow_stats import (
        ID_COLUMNS,
        STEP_COLUMNS,
        blow_stats,
        format_stats,
        read_blow_table,
    )
    from shared.provenance import provenance

    folder = cfg.run_dir()
    steps, ids = read_blow_table(folder)
    st = blow_stats(steps) | {"run": str(folder), **provenance()}
    print(format_stats(st))
    st["per_step"] = {  # the rows the statistics come from, each naming its episode and step
        "columns": [*ID_COLUMNS, *STEP_COLUMNS],
        "rows": [[*i, *r] for i, r in zip(ids, np.round(steps, 4).tolist(), strict=True)],
    }
    episodes: dict[tuple[str, str], dict] = {}  # every episode's blow steps, in file order
    for (src, ep, seed, step), r in zip(ids, steps.tolist(), strict=True):
        e = episodes.setdefault((src, ep), {"source": src, "episode": ep, "seed": seed,
                                            "blow_steps": []})  # fmt: skip
        e["blow_steps"].append({"step": step, "blow": int(r[0]) + 1,
                                "gain": round(r[4] - r[3], 4), "greedy": bool(r[5])})  # fmt: skip
    st["per_episode"] = list(episodes.values())
    out = Path(cfg.out) if cfg.out else folder / "blow_stats.json"
    out.write_text(json.dumps(st, separators=(",", ":")))
    print(f"wrote {out}")
    return 0


COMMAND = Command(
    "blow-stats",
    "whether the blow actions a run tried differ in outcome: the gain of each blow step, what "
    "the action explains of it, binned by p_x and r_z",
    BlowStatsConfig,
    main,
)

"""The fling's lay-down at the paper's cloth model, its motion's constants varied one at a time.

Run from the repository root::

    .venv/bin/python docs/results/paper_model/fling_sweep.py \
        docs/results/paper_model/fling_sweep.json

Flat large-rect cloths (validation seeds 1,000,001 and 1,000,002) at the original's 1 cm
spacing and 5 uN m, flung from their near edge as ``test_a_fling_lays_a_flat_cloth_out_flat``
flings one; for each variant of ``shared.envs.unfold``'s fling constants, each landed cloth's
coverage, highest particle and particles above 1 cm (the test wants coverage above 0.97 and
nothing above 1 cm).
"""

import json
import sys
from pathlib import Path

import shared.envs.unfold as unfold
from shared.envs.config import EnvConfig
from shared.envs.contract import Fling
from shared.provenance import provenance

VARIANTS = (
    {},
    {"FLING_SPEED": 1.0},
    {"FLING_SPEED": 0.4},
    {"FLING_STROKE": 0.4, "FLING_LINE_Y": -0.2},
    {"FLING_STROKE": 0.1},
    {"FLING_STROKE": 0.0},
    {"FLING_LAY_BACK": 0.15},
    {"FLING_RELEASE_Z": 0.02},
)
SEEDS = (1_000_001, 1_000_002)


def landed(seed: int) -> dict[str, float]:
    env = unfold.UnfoldEnv(
        EnvConfig(task="large-rect", contact="particle", spacing=0.01, bending=5e-6)
    )
    env.reset(seed, crumpled=False)
    env.sim.step(20)
    near = float(env.sim.positions(0)[:, 1].min())
    env.step(Fling(tuple(env.camera.world_to_top_pixel([0.0, near + 0.02])), 0.0))
    x = env.sim.positions(0)
    env.close()
    return {
        "seed": seed,
        "coverage": float(env.coverage_log[-1][1]),
        "highest_mm": 1000 * float(x[:, 2].max()),
        "above_1cm": int((x[:, 2] > 0.01).sum()),
    }


if __name__ == "__main__":
    defaults = {k: getattr(unfold, k) for v in VARIANTS for k in v}
    rows = []
    for variant in VARIANTS:
        for k, v in {**defaults, **variant}.items():
            setattr(unfold, k, v)
        rows.append({"variant": variant, "cloths": [landed(s) for s in SEEDS]})
        print(rows[-1], flush=True)
    record = {**provenance(), "command": sys.argv, "defaults": defaults, "report": rows}
    Path(sys.argv[1]).write_text(json.dumps(record, indent=1))

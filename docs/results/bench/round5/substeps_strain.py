"""The hanging cloth's edge strain at fewer XPBD substeps a frame.

Run from the repository root::

    .venv/bin/python docs/results/bench/round5/substeps_strain.py \
        docs/results/bench/round5/substeps_strain.json

The scene of ``test_two_pinned_corners_lift_the_cloth_and_release_drops_it`` (a 0.8 m square
at 40 a side lifted by two near corners to 1.2 m, then 100 frames held), with
``SimConfig.substeps`` changed; the test asks the 99th percentile of the stretched edges'
strain below 0.08 and the largest below 0.3. The scene has no self-contact, so the contact
model does not enter.
"""

import json
import sys

import numpy as np

sys.path.insert(0, "tests/integration")

from test_physics import edge_strain

from shared.provenance import provenance
from shared.sim import scenes
from shared.sim.assets import rectangle
from shared.sim.cloth import ClothSim
from shared.sim.config import SimConfig


def hang(substeps: int) -> dict[str, float]:
    sim = ClothSim([rectangle(0.8, 0.8, resolution=40)], SimConfig(substeps=substeps))
    idx = scenes.near_corners(sim, 0)
    x = sim.positions(0)
    for g, i in enumerate(idx):
        sim.grasp(0, g, x[i], radius=0.03)
    y = float(x[idx[0], 1])
    scenes.move_grippers(sim, 0, {0: (-0.4, y, 1.2), 1: (0.4, y, 1.2)}, speed=0.8)
    sim.step(100)
    s = edge_strain(sim, tension_only=True)
    p99, top = float(np.percentile(s, 99)), float(s.max())
    return {
        "substeps": substeps,
        "median": float(np.median(s)),
        "p99": p99,
        "max": top,
        "passes_the_test": p99 < 0.08 and top < 0.3,
    }


if __name__ == "__main__":
    rows = []
    for n in (8, 7, 6, 5, 4):
        rows.append(hang(n))
        print(rows[-1], flush=True)
    with open(sys.argv[1], "w") as f:
        json.dump({**provenance(), "command": sys.argv, "report": rows}, f, indent=1)

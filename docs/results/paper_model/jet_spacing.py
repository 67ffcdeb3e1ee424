"""Does the jet push a cloth as hard at the paper's 1 cm spacing as at ours? The mean air
force on a pinned 1.6 m square sheet (a rigid plate, larger than the jet) facing a horizontal
jet of 1 N thrust at 0.4 m, at 48, 96 and 160 particles a side (3.3, 1.7 and 1.0 cm apart), as
tests/integration/test_physics.py's plate measures it at 48.

Run from the repository root::

    .venv/bin/python docs/results/paper_model/jet_spacing.py \
        docs/results/paper_model/jet_spacing.json
"""

import json
import math
import sys
from pathlib import Path

import numpy as np

from shared.provenance import provenance
from shared.sim.assets import rectangle
from shared.sim.cloth import ClothSim
from shared.sim.config import AirConfig, SimConfig

SIDE, DISTANCE, THRUST, FRAMES = 1.6, 0.4, 1.0, 60


def jet_force(resolution: int) -> list[float]:
    sheet = rectangle(SIDE, SIDE, resolution=resolution)
    air = AirConfig(thrust_n=THRUST, lifetime=max(0.3, 3 * DISTANCE / 5.0))
    sim = ClothSim([sheet], SimConfig(self_collision=False), air)
    p = sheet.mesh.pattern
    sim.set_positions(0, np.stack([p[:, 0], np.full(len(p), DISTANCE), 1.0 + p[:, 1]], 1))
    sim.w[:] = 0.0  # pinned everywhere
    sim.set_blower(0, on=True, position=(0.0, 0.0, 1.0), yaw=0.0, pitch=0.0, snap=True)
    sim.step(int(math.ceil(2 * DISTANCE / (air.exit_speed * sim.config.dt))) + 5)
    total = np.zeros(3)
    for _ in range(FRAMES):
        sim.step()
        total += sim.air_force(0).sum(axis=0)
    return (total / FRAMES).tolist()


def main(out: Path) -> None:
    rows = []
    for r in (48, 96, 160):
        f = jet_force(r)
        rows.append({"resolution": r, "spacing_m": SIDE / (r - 1), "force_n": f})
        print(f"{r} a side ({SIDE / (r - 1) * 100:.1f} cm): {f[1]:.3f} N along the jet")
    setup = {"side_m": SIDE, "distance_m": DISTANCE, "thrust_n": THRUST, "frames": FRAMES}
    out.write_text(json.dumps({"setup": setup, "rows": rows, **provenance()}, indent=1))


if __name__ == "__main__":
    main(Path(sys.argv[1]))

"""The fling's lay-down, filmed: a flat large-rect cloth (seed 1,000,001, as
``test_a_fling_lays_a_flat_cloth_out_flat``) flung from its near edge, every 15th frame from
the side (above) and from the top (below), the frame, the grippers' height and y in each tile;
beside the PNG a JSON of the landed cloth (coverage, highest particle, particles above 1 cm).

Run from the repository root, for the model as is and the paper's model::

    .venv/bin/python docs/results/paper_model/fling_film.py none none \
        docs/results/paper_model/fling_film_as_is.png
    .venv/bin/python docs/results/paper_model/fling_film.py 0.01 5e-6 \
        docs/results/paper_model/fling_film_paper.png
"""

import json
import sys
from pathlib import Path

import cv2
import numpy as np

from shared.envs.config import EnvConfig
from shared.envs.contract import Fling
from shared.envs.unfold import UnfoldEnv
from shared.provenance import provenance


def film(spacing: float | None, bending: float | None, path: str) -> dict[str, float]:
    cfg = EnvConfig(task="large-rect", contact="particle", spacing=spacing, bending=bending)
    env = UnfoldEnv(cfg)
    env.reset(1_000_001, crumpled=False)
    env.sim.step(20)
    near = float(env.sim.positions(0)[:, 1].min())
    tiles, count = [], [0]

    def hook() -> None:
        count[0] += 1
        if count[0] % 15:
            return
        x, tri = env.sim.positions(0), env.sim.triangles(0)
        side = cv2.resize(env.cams.side(x, tri, env.asset.color).rgb, (200, 200))
        top = cv2.resize(env.cams.top(x, tri, env.asset.color).rgb, (200, 200))
        tile = np.ascontiguousarray(np.concatenate([side, top], axis=0))
        g = env.sim.gripper_position(0, 0)
        label = f"{count[0]} z{g[2]:.2f} y{g[1]:.2f}"
        cv2.putText(tile, label, (2, 12), cv2.FONT_HERSHEY_SIMPLEX, 0.35, (255, 255, 255), 1)
        tiles.append(tile)

    env.on_frame = hook
    env.step(Fling(tuple(env.camera.world_to_top_pixel([0.0, near + 0.02])), 0.0))
    x = env.sim.positions(0)
    tiles = tiles[-(len(tiles) // 8) * 8 :]
    rows = [np.concatenate(tiles[i : i + 8], axis=1) for i in range(0, len(tiles), 8)]
    cv2.imwrite(path, cv2.cvtColor(np.concatenate(rows, axis=0), cv2.COLOR_RGB2BGR))
    return {
        "particles": len(x),
        "coverage": float(env.coverage_log[-1][1]),
        "highest_mm": 1000 * float(x[:, 2].max()),
        "above_1cm": int((x[:, 2] > 0.01).sum()),
    }


if __name__ == "__main__":
    opt = [None if a == "none" else float(a) for a in sys.argv[1:3]]
    report = {"spacing": opt[0], "bending": opt[1], **film(*opt, sys.argv[3])}
    print(report)
    record = {**provenance(), "command": sys.argv, "report": report}
    Path(sys.argv[3]).with_suffix(".json").write_text(json.dumps(record, indent=1))

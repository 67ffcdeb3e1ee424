"""The fling on crumpled cloths at both rectangle models, its stroke varied: is the flat
cloth's ridge at the paper's model (fling_sweep.json) what limits FlingBot there?

Run from the repository root::

    .venv/bin/python docs/results/paper_model/fling_crumpled.py \
        docs/results/paper_model/fling_crumpled.json

Crumpled large-rect cloths (validation seeds 1,720,000-1,720,011, crumpled as every episode
starts), one fling each at the heuristic FlingBot+ grasp (the farthest executable pair of 100,
drawn from the cloth's seed: the same grasp for every variant of a model), for each variant of
``shared.envs.unfold``'s fling constants: the start and landed coverage and the particles above
1 cm. The variants are those that lay the flat cloth flat at the paper's model (a shorter,
slower stroke; no stroke: lift and lay down) against the fling as is.
"""

import json
import sys
from pathlib import Path

import numpy as np
from tqdm import tqdm

import shared.envs.unfold as unfold
from shared.envs.config import EnvConfig
from shared.policies.heuristic import HeuristicPolicy
from shared.provenance import provenance
from shared.sim.catalog import RECT_MODELS

VARIANTS = {
    "paper": ({}, {"FLING_STROKE": 0.1, "FLING_SPEED": 0.4}, {"FLING_STROKE": 0.05},
              {"FLING_STROKE": 0.0}),
    "as-is": ({}, {"FLING_STROKE": 0.1, "FLING_SPEED": 0.4}),
}  # fmt: skip
SEEDS = range(1_720_000, 1_720_012)


def flung(seed: int, model: str) -> dict[str, float]:
    env = unfold.UnfoldEnv(EnvConfig(task="large-rect", contact="particle", **RECT_MODELS[model]))
    obs = env.reset(seed)
    start = float(env.coverage_log[-1][1])
    decision = HeuristicPolicy("flingbot-plus").fling(env, obs, np.random.default_rng(seed))
    env.step(decision.action)
    x = env.sim.positions(0)
    env.close()
    return {
        "seed": seed,
        "start": start,
        "coverage": float(env.coverage_log[-1][1]),
        "above_1cm": int((x[:, 2] > 0.01).sum()),
    }


if __name__ == "__main__":
    keys = {k for vs in VARIANTS.values() for v in vs for k in v}
    defaults = {k: getattr(unfold, k) for k in sorted(keys)}
    rows = []
    with tqdm(total=sum(len(v) for v in VARIANTS.values()) * len(SEEDS)) as bar:
        for model, variants in VARIANTS.items():
            for variant in variants:
                for k, v in {**defaults, **variant}.items():
                    setattr(unfold, k, v)
                cloths = []
                for s in SEEDS:
                    cloths.append(flung(s, model))
                    bar.update()
                cov = np.array([c["coverage"] for c in cloths])
                rows.append({"model": model, "variant": variant, "mean": float(cov.mean()),
                             "sd": float(cov.std(ddof=1)), "cloths": cloths})  # fmt: skip
                print(model, variant, f"{cov.mean():.3f}", flush=True)
    record = {**provenance(), "command": sys.argv, "defaults": defaults, "report": rows}
    Path(sys.argv[1]).write_text(json.dumps(record, indent=1))

"""``dextairity bench learner``: learner updates per second per network at the default batch
sizes, replay sampling time, and the actor's inference time per decision, on one CPU core.

Usage::

    report = run_learner_bench(repeats=5)
    report["grasp_updates_per_s"], report["blow_updates_per_s"]
"""

from __future__ import annotations

import time

import numpy as np
import torch

from shared.learning.learner import Learner, LearnerConfig, replay_spec
from shared.policies.learned import BLOW_CANDIDATES, image_tensor
from shared.schema.messages import Sample

FILL = 512
"""Entries put in each replay before timing (sampling cost does not grow with the size)."""


def _random_fields(spec, rng: np.random.Generator) -> dict:
    out = {}
    for k, (shape, dtype) in spec.items():
        if k == "image":
            out[k] = rng.integers(0, 256, shape, dtype=np.uint8)
        elif np.dtype(dtype).kind == "i":
            out[k] = np.int64(rng.integers(0, 8))
        else:
            out[k] = rng.uniform(-1, 1, shape).astype(np.float32)
    return out


def _timed(fn, repeats: int) -> float:
    fn()  # warm up
    t = time.perf_counter()
    for _ in range(repeats):
        fn()
    return (time.perf_counter() - t) / repeats


def run_learner_bench(repeats: int = 5) -> dict[str, object]:
    torch.set_num_threads(1)
    rng = np.random.default_rng(0)
    report: dict[str, object] = {"threads": 1, "repeats": repeats}
    learners = {
        m: Learner(LearnerConfig(method=m, stage="both", capacity=FILL))
        for m in ("dextairity", "flingbot", "pick-place")
    }
    for learner in learners.values():
        for name in learner.active:
            spec = replay_spec(name, learner.nets[name])
            for _ in range(FILL):
                learner.insert(Sample(name, _random_fields(spec, rng)))
            dt = _timed(lambda lr=learner, n=name: lr.update(n), repeats)
            report[f"{name}_updates_per_s"] = 1.0 / dt
            report[f"{name}_batch"] = learner.batch_size(name)
            rb, b = learner.replays[name], learner.batch_size(name)
            ds = _timed(lambda rb=rb, b=b: rb.sample(b, rng), 20 * repeats)
            report[f"{name}_replay_sample_ms"] = 1e3 * ds
            report[f"{name}_replay_gib_at_30000"] = (
                30_000
                * sum(int(np.prod(s)) * np.dtype(d).itemsize for s, d in spec.values())
                / 2**30
            )
    nets = learners["dextairity"].nets
    img = rng.integers(0, 256, (256, 256, 3), dtype=np.uint8)
    with torch.no_grad():
        report["grasp_inference_ms"] = 1e3 * _timed(
            lambda: nets["grasp"](image_tensor(img, 256)), repeats
        )
        cand = torch.from_numpy(rng.uniform(-1, 1, (BLOW_CANDIDATES, 2)).astype(np.float32))
        report["blow_inference_ms"] = 1e3 * _timed(
            lambda: nets["blow"](image_tensor(img, nets["blow"].image), cand), repeats
        )
    return report


def format_report(r: dict[str, object]) -> str:
    lines = ["learner, one CPU core:"]
    for n in ("grasp", "blow", "fling", "pick"):
        lines.append(
            f"  {n:<6} {r[f'{n}_updates_per_s']:6.2f} updates/s (batch {r[f'{n}_batch']}), "
            f"replay sample {r[f'{n}_replay_sample_ms']:.2f} ms, "
            f"replay of 30,000: {r[f'{n}_replay_gib_at_30000']:.2f} GiB"
        )
    lines.append(
        f"actor: grasp decision (8 rotations of 256 x 256) {r['grasp_inference_ms']:.0f} ms, "
        f"blow decision ({BLOW_CANDIDATES} candidates) {r['blow_inference_ms']:.1f} ms"
    )
    return "\n".join(lines)

"""``dextairity bench view``: what looking at a run costs the loop that makes it.

One real episode (dextairity, untrained networks acting greedily, so every view has its value
map or blow candidates) is run once; its steps are then encoded as the actor does, handed to a
live Rerun logger (saving to a temporary file) as the actor does, and drained by the logger's
worker. Printed: CPU ms per view to encode, microseconds per hand-over, bytes per view, views
per second the worker logs, and the share of the episode's CPU that the actor's side adds.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numba
import torch

from shared.envs.config import EnvConfig
from shared.envs.episode import run_episode
from shared.policies.learned import LearnedPolicy, make_nets
from shared.schema.messages import Headers
from shared.seeds import VALIDATION
from shared.viewing.live import LiveRerun, RerunTarget
from shared.viewing.views import encode_step


def run_view_bench(max_steps: int = 2) -> dict:
    numba.set_num_threads(1)
    torch.set_num_threads(1)
    torch.manual_seed(0)
    policy = LearnedPolicy("dextairity", make_nets("dextairity"), "both", {"grasp": 0, "blow": 0})
    from shared.envs.unfold import UnfoldEnv

    env = UnfoldEnv(EnvConfig(task="normal-rect"))
    run_episode(env, "dextairity", policy, VALIDATION.start, max_steps=1)  # warm up
    for seed in range(
        VALIDATION.start + 1, VALIDATION.start + 20
    ):  # an untrained grasp may find none
        steps: list = []
        c0 = time.process_time()
        res = run_episode(
            env, "dextairity", policy, seed, max_steps=max_steps, on_step=steps.append
        )
        episode_cpu = time.process_time() - c0
        if any(st.kind == "blow" for st in steps):
            break
    else:
        raise RuntimeError("no episode with a grasp and blows in 19 seeds")
    env.close()
    hdr = Headers("bench", "actor-0")
    cost: dict[str, list[float]] = {"grasp": [], "blow": []}
    sizes: dict[str, list[int]] = {"grasp": [], "blow": []}
    payloads = []
    for i, st in enumerate(steps):
        c = time.process_time()
        p = encode_step(hdr.next(), st, 0, i)
        cost.setdefault(st.kind, []).append(time.process_time() - c)
        sizes.setdefault(st.kind, []).append(len(p))
        payloads.append(p)
    with tempfile.TemporaryDirectory() as tmp:
        live = LiveRerun(
            RerunTarget("save", str(Path(tmp) / "b.rrd")), "bench", ["actor-0"], max_view_hz=0,
            max_queue=4096, log=lambda s: None,
        )  # fmt: skip
        reps = max(1, 200 // len(payloads))
        t = time.perf_counter()
        for _ in range(reps):
            for p in payloads:
                live.view("actor-0", p)
        put_s = time.perf_counter() - t
        live.close(timeout=120)
        drain_s = time.perf_counter() - t
        logged = live.logged
        rrd_bytes = (Path(tmp) / "b.rrd").stat().st_size
    n = len(payloads) * reps
    encode_s = sum(sum(v) for v in cost.values())
    actor_side = encode_s + put_s / reps
    return {
        "episode": {"steps": len(res.coverage) - 1, "views": len(steps), "cpu_s": episode_cpu},
        "encode_ms": {k: 1e3 * sum(v) / len(v) for k, v in cost.items() if v},
        "bytes_per_view": {k: sum(v) / len(v) for k, v in sizes.items() if v},
        "hand_over_us": 1e6 * put_s / n,
        "worker_views_per_s": logged / drain_s,
        "rrd_bytes_per_view": rrd_bytes / max(1, logged),
        "actor_side_cpu_s_per_episode": actor_side,
        "share_of_episode_cpu": actor_side / episode_cpu,
    }


def format_report(r: dict) -> str:
    e = r["episode"]
    enc = ", ".join(f"{k} {v:.2f} ms" for k, v in r["encode_ms"].items())
    size = ", ".join(f"{k} {v / 1024:.1f} KiB" for k, v in r["bytes_per_view"].items())
    return "\n".join(
        [
            f"episode: {e['steps']} steps, {e['views']} views, {e['cpu_s']:.1f} CPU-s",
            f"encode per view: {enc}; message size: {size}",
            f"hand-over to the live logger: {r['hand_over_us']:.1f} us per view",
            f"live worker: {r['worker_views_per_s']:.0f} views/s logged "
            f"({r['rrd_bytes_per_view'] / 1024:.1f} KiB per view in the .rrd)",
            f"actor side: {1e3 * r['actor_side_cpu_s_per_episode']:.1f} ms per episode = "
            f"{100 * r['share_of_episode_cpu']:.2f}% of the episode's CPU",
        ]
    )

"""``dextairity bench transport``: transitions per second from K actor processes into a
learner-side receiver through our code (encode, reliable publisher, subscriber, validating
decode, queue), next to raw Zenoh put/subscribe of the same bytes in the same run, and the time
for a new weights version to reach (decoded and loaded) every actor.

Usage::

    report = run_transport_bench(actors=2, messages=400)
    report["ratio_vs_raw"]      # ours / raw transitions per second (goal >= 0.7)
"""

from __future__ import annotations

import multiprocessing as mp
import queue
import threading
import time

import numpy as np

from shared.schema import keys
from shared.schema.messages import (
    Headers,
    Sample,
    decode_transition,
    decode_weights,
    encode_transition,
    encode_weights,
)
from shared.transport.session import free_port, open_session, reliable_publisher

RUN = "bench"


def _sample(side: int) -> Sample:
    img = np.random.default_rng(0).integers(0, 256, (side, side, 3), dtype=np.uint8)
    return Sample("blow", {"image": img, "a": np.zeros(2, np.float32), "target": np.float32(0.5)})


def _publisher(endpoint: str, actor: str, n: int, side: int, ours: bool, go) -> None:
    session = open_session(connect=[endpoint])
    pub = reliable_publisher(session, keys.transitions(RUN, actor))
    sample, hdr = _sample(side), Headers(RUN, actor)
    raw = encode_transition(hdr.next(), sample, 0, 0)
    go.wait()
    for i in range(n):
        pub.put(encode_transition(hdr.next(), sample, 0, i) if ours else raw)
    time.sleep(1.0)
    session.close()


def _actor_weights(endpoint: str, actor: str, ready, out) -> None:
    import torch

    from shared.learning.learner import load_weights
    from shared.policies.learned import make_nets

    torch.set_num_threads(1)
    nets = make_nets("dextairity")
    session = open_session(connect=[endpoint])
    done = threading.Event()

    def on_weights(s) -> None:
        m = decode_weights(s.payload.to_bytes())
        load_weights(nets, dict(m.nets))
        out.put((actor, m.version, time.time()))
        done.set()

    sub = session.declare_subscriber(keys.weights(RUN), on_weights)
    ready.set()
    done.wait(120)
    sub.undeclare()
    session.close()


def _throughput(actors: int, messages: int, side: int, ours: bool) -> dict[str, float]:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    session = open_session(listen=[endpoint])
    total = actors * messages
    inbox: queue.Queue = queue.Queue()
    got = {"n": 0, "bytes": 0, "first": 0.0, "last": 0.0}
    finished = threading.Event()

    def consume() -> None:  # the learner's main loop: decode and validate
        while got["n"] < total:
            payload = inbox.get()
            if ours:
                decode_transition(payload)
            got["n"] += 1
            got["bytes"] += len(payload)
            got["last"] = time.perf_counter()
            if got["n"] == 1:
                got["first"] = got["last"]
        finished.set()

    threading.Thread(target=consume, daemon=True).start()
    sub = session.declare_subscriber(
        keys.transitions(RUN, "*"), lambda s: inbox.put(s.payload.to_bytes())
    )
    ctx = mp.get_context("spawn")
    go = ctx.Event()
    procs = [
        ctx.Process(target=_publisher, args=(endpoint, f"b{k}", messages, side, ours, go))
        for k in range(actors)
    ]
    for p in procs:
        p.start()
    time.sleep(2.5)  # sessions connect
    t0 = time.perf_counter()
    go.set()
    ok = finished.wait(300)
    t1 = got["last"] if ok else time.perf_counter()
    for p in procs:
        p.join(30)
    sub.undeclare()
    session.close()
    dt = max(t1 - t0, 1e-9)
    return {
        "received": got["n"],
        "sent": total,
        "transitions_per_s": got["n"] / dt,
        "mb_per_s": got["bytes"] / dt / 1e6,
    }


def _weights_latency(actors: int) -> dict[str, float]:
    from shared.learning.learner import Learner, LearnerConfig

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    session = open_session(listen=[endpoint])
    pub = reliable_publisher(session, keys.weights(RUN))
    from shared.policies.learned import arch_of

    cfg = LearnerConfig()
    learner = Learner(cfg)
    version, blobs = learner.weights()
    arch = arch_of(learner.nets, cfg.width, cfg.blocks)
    payload = encode_weights(
        Headers(RUN, "learner").next(), version + 1, blobs, "dextairity", "both", 0, arch
    )
    ctx = mp.get_context("spawn")
    out = ctx.Queue()
    readies = [ctx.Event() for _ in range(actors)]
    procs = [
        ctx.Process(target=_actor_weights, args=(endpoint, f"w{k}", readies[k], out))
        for k in range(actors)
    ]
    for p in procs:
        p.start()
    for r in readies:
        r.wait(120)
    time.sleep(2.0)
    t0 = time.time()
    pub.put(payload)
    arrivals = [out.get(timeout=120)[2] - t0 for _ in range(actors)]
    for p in procs:
        p.join(30)
    session.close()
    return {"weights_mb": len(payload) / 1e6, "weights_to_all_actors_s": max(arrivals)}


def run_transport_bench(actors: int = 2, messages: int = 400, side: int = 128) -> dict:
    raw = _throughput(actors, messages, side, ours=False)
    ours = _throughput(actors, messages, side, ours=True)
    report = {
        "actors": actors,
        "messages_per_actor": messages,
        "image_side": side,
        "payload_kb": len(encode_transition(Headers(RUN, "x").next(), _sample(side), 0, 0)) / 1e3,
        "ours": ours,
        "raw": raw,
        "ratio_vs_raw": ours["transitions_per_s"] / raw["transitions_per_s"],
        "goal_ratio": 0.7,
        "lost": (ours["sent"] - ours["received"]) + (raw["sent"] - raw["received"]),
    }
    report.update(_weights_latency(actors))
    report["met"] = report["ratio_vs_raw"] >= 0.7 and report["lost"] == 0
    return report


def format_report(r: dict) -> str:
    return "\n".join(
        [
            f"transport, {r['actors']} actor processes x {r['messages_per_actor']} transitions "
            f"of {r['payload_kb']:.0f} kB:",
            f"  ours {r['ours']['transitions_per_s']:8.0f} transitions/s "
            f"{r['ours']['mb_per_s']:7.1f} MB/s  (received {r['ours']['received']}/"
            f"{r['ours']['sent']})",
            f"  raw  {r['raw']['transitions_per_s']:8.0f} transitions/s "
            f"{r['raw']['mb_per_s']:7.1f} MB/s  (received {r['raw']['received']}/"
            f"{r['raw']['sent']})",
            f"  ratio ours/raw {r['ratio_vs_raw']:.2f} (goal >= {r['goal_ratio']}): "
            f"{'met' if r['met'] else 'NOT met'}",
            f"weights ({r['weights_mb']:.1f} MB) reach all {r['actors']} actors, decoded and "
            f"loaded, in {r['weights_to_all_actors_s']:.2f} s",
        ]
    )

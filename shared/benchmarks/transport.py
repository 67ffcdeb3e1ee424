"""``dextairity bench transport``: how many blow transitions one learner takes in from many
sources through the real path, next to raw Zenoh moving the same bytes from the same sources in
the same run, and how fast a weights version reaches many actors on one host, through shared
memory and over TCP.

Usage::

    report = run_transport_bench(TransportBenchConfig(sources=64, processes=8))
    report["ingest"]["ours"]["transitions_per_s"], report["ingest"]["ratio_vs_raw"]
    report["weights"]["shm"]["to_all_ms"]

- **Ingest, ours**: ``sources`` episode sources (each an actor's sending half: its own outbox
  on disk, reliable publishers, ack subscriber: ``shared.transport.sender.EpisodeSender``) in
  ``processes`` processes, one Zenoh session each, replaying blow transitions recorded from the
  simulator's top camera (crumpled cloths, 128 x 128 RGB) into a real learner process
  (``python -m services.learner``, storing every episode to MCAP and into its replay,
  acknowledging it; ``--updates-per-episode 0``: no training, so that only the ingest is
  measured). Every transition is encoded, appended to the outbox and put; a source keeps at most
  ``window`` episodes unacknowledged. The rate is every transition over the time from the start
  to the last acknowledgement. Nothing lost: the learner stored every episode once (its files),
  took every transition (its metrics) and rejected none.
- **Ingest, raw**: the same sources in as many processes put the same bytes on the same keys
  (reliable, blocking) into a subscriber that only counts them: the transport's ceiling here.
- **Weights**: one publisher puts a weights version of ``weights_mb`` (the real networks at the
  width that makes that size) to ``subscribers`` processes, ``repeats`` times: through a shared-
  memory pool of its own (``SharedPut``, what the learner does) and, side by side, with shared
  memory off (TCP on loopback). Per put, the time until the last subscriber had it (its callback
  ran and could read every byte) and until the last had decoded it.

CPU per transition (each process's user + system time over the phase) says where the cost is.
"""

from __future__ import annotations

import json
import math
import multiprocessing as mp
import os
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from shared.options import opt
from shared.schema import keys
from shared.schema.messages import (
    Headers,
    Sample,
    decode_weights,
    encode_episode_end,
    encode_transition,
    encode_weights,
)
from shared.transport.session import free_port, reliable_publisher, zenoh_config
from shared.validation import check_range

RUN = "bench-transport"
GOAL_RATE = 5000.0
"""Transitions per second one learner takes in (the scale issue's goal)."""
GOAL_RATIO = 0.7
"""Ours over raw Zenoh."""
GOAL_WEIGHTS_MS = 50.0
"""A weights version to every subscriber on one host, through shared memory."""
IMAGE_SIDE = 128
"""A blow transition's image (49 kB)."""


@dataclass(frozen=True)
class TransportBenchConfig:
    sources: int = opt(64)
    """Episode sources (each with its own outbox, publishers and ack subscriber, as an actor)."""
    processes: int = opt(8)
    """Processes the sources run in (one Zenoh session each, a thread per source)."""
    episodes: int = opt(20)
    """Episodes each source sends."""
    steps: int = opt(20)
    """Blow transitions per episode (a dextairity episode makes ~20)."""
    window: int = opt(4)
    """Episodes a source may have unacknowledged before it waits for an ack."""
    subscribers: int = opt(16)
    """Weights subscriber processes."""
    weights_mb: float = opt(10.0)
    """The weights version's size, MB (the networks' width is chosen to make it)."""
    repeats: int = opt(5)
    """Weights puts per mode."""
    cloths: int = opt(8)
    """Crumpled cloths rendered for the transitions' images (each in 8 orientations)."""
    quick: bool = opt(False)
    """Fewer episodes and puts (noisier numbers)."""

    def __post_init__(self) -> None:
        check_range("sources", self.sources, lo=1, hi=1024)
        check_range("processes", self.processes, lo=1, hi=self.sources)
        check_range("episodes", self.episodes, lo=1)
        check_range("steps", self.steps, lo=1, hi=1000)
        check_range("window", self.window, lo=1)
        check_range("subscribers", self.subscribers, lo=1, hi=256)
        check_range("weights_mb", self.weights_mb, lo=0.1, hi=200.0)
        check_range("repeats", self.repeats, lo=1)
        check_range("cloths", self.cloths, lo=1, hi=64)


# ------------------------------------------------------------------------------ the payloads
def recorded_images(cloths: int) -> list[np.ndarray]:
    """Top-camera images (IMAGE_SIDE, RGB) of ``cloths`` crumpled cloths (validation seeds),
    each in its 8 orientations: what blow transitions carry, as compressible as real ones."""
    from shared.envs.config import EnvConfig
    from shared.envs.unfold import UnfoldEnv
    from shared.policies.learned import resized
    from shared.seeds import VALIDATION

    env = UnfoldEnv(EnvConfig(task="normal-rect"))
    out = []
    try:
        for k in range(cloths):
            img = resized(env.reset(VALIDATION.start + 500_000 + k).rgb, IMAGE_SIDE)
            for flip in (img, img[:, ::-1]):
                out += [np.ascontiguousarray(np.rot90(flip, r)) for r in range(4)]
    finally:
        env.close()
    return out


def _samples(images: list[np.ndarray], j: int, n: int) -> list[Sample]:
    """Source ``j``'s ``n`` transitions (images in its own order, actions spread over [-1, 1])."""
    rng = np.random.default_rng(j)
    out = []
    for i in range(n):
        a = rng.uniform(-1, 1, 2).astype(np.float32)
        img = images[(7 * j + i) % len(images)]
        out.append(Sample("blow", {"image": img, "a": a, "target": np.float32(rng.uniform())}))
    return out


def _cpu() -> float:
    t = os.times()
    return t.user + t.system


def _proc_cpu(pid: int) -> float | None:
    """CPU seconds (user + system) of process ``pid`` so far; None once it is gone."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


# ------------------------------------------------------------------------------ ingest
def _sources(endpoint: str, root: str, names: list[int], images, cfg: dict, ours: bool,
             ready, go, finish, out) -> None:  # fmt: skip
    import zenoh

    from shared.transport.outbox import END, TRANSITION
    from shared.transport.sender import EpisodeSender

    session = zenoh.open(zenoh_config(connect=[endpoint]))
    episodes, steps, window = cfg["episodes"], cfg["steps"], cfg["window"]
    results: list[dict] = []

    def one(j: int) -> None:
        name = f"bench-{j:04d}"
        hdr = Headers(RUN, name)
        samples = _samples(images, j, steps)
        sent = 0
        if ours:
            sender = EpisodeSender(session, RUN, name, Path(root) / name, log=lambda s: None)
            sender.learner_seen.wait(120)
            sender.learner_seen.clear()
        else:
            pub_t = reliable_publisher(session, keys.transitions(RUN, name))
            pub_e = reliable_publisher(session, keys.episodes(RUN, name))
            raw = [encode_transition(hdr.next(), s, 0, i) for i, s in enumerate(samples)]
            end = encode_episode_end(hdr.next(), episode=0, transitions=steps, complete=True,
                                     coverage=[0.4, 0.6])  # fmt: skip
        barrier.wait()
        go.wait()
        for e in range(episodes):
            if ours:
                while not sender.wait_for_acks(e - window + 1, 1.0):
                    sender.pump()  # resends what waited too long (none while all goes well)
                ep = sender.begin()
                for i, s in enumerate(samples):
                    sender.send(ep, TRANSITION, encode_transition(hdr.next(), s, ep, i))
                end = encode_episode_end(hdr.next(), episode=ep, transitions=steps,
                                         complete=True, method="dextairity", task="normal-rect",
                                         seed=e, coverage=[0.4, 0.6])  # fmt: skip
                sender.send(ep, END, end)
            else:
                for p in raw:
                    pub_t.put(p)
                pub_e.put(end)
            sent += steps
        acked, t_done = 0, time.time()
        if ours:
            deadline = time.time() + 300
            while not sender.wait_for_acks(episodes, 1.0) and time.time() < deadline:
                sender.pump()
            t_done, acked = time.time(), sender.stats["acked"]
            resent = sender.stats["resent"]
            sender.close()
        results.append({"source": name, "sent": sent, "acked": acked, "t_done": t_done,
                        "resent": resent if ours else 0})  # fmt: skip

    barrier = threading.Barrier(len(names) + 1)
    threads = [threading.Thread(target=one, args=(j,)) for j in names]
    for t in threads:
        t.start()
    barrier.wait()  # every source ready (ours: each has seen the learner)
    ready.put(os.getpid())
    go.wait()
    c0 = _cpu()
    for t in threads:
        t.join()
    out.put({"cpu_s": _cpu() - c0, "sources": results})
    finish.wait(600)  # a put is queued, not delivered: closing at once would drop the last
    session.close()


def _start_sources(ctx, endpoint, root, images, cfg: TransportBenchConfig, ours: bool):
    ready, out, go, finish = ctx.Queue(), ctx.Queue(), ctx.Event(), ctx.Event()
    groups = [list(range(k, cfg.sources, cfg.processes)) for k in range(cfg.processes)]
    shape = {"episodes": cfg.episodes, "steps": cfg.steps, "window": cfg.window}
    procs = [
        ctx.Process(
            target=_sources, args=(endpoint, root, g, images, shape, ours, ready, go, finish, out)
        )
        for g in groups
    ]
    for p in procs:
        p.start()
    for _ in procs:
        ready.get(timeout=300)
    time.sleep(1.0)  # the last declarations reach the other side
    return procs, go, finish, out


def _collect(procs, out) -> tuple[list[dict], float]:
    per = [out.get(timeout=600) for _ in procs]
    return [s for r in per for s in r["sources"]], sum(r["cpu_s"] for r in per)


def _stop(procs, finish) -> None:
    finish.set()
    for p in procs:
        p.join(60)
        if p.is_alive():
            p.kill()


def _ingest_raw(ctx, images, cfg: TransportBenchConfig) -> dict:
    import zenoh

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    session = zenoh.open(zenoh_config(listen=[endpoint]))
    total = cfg.sources * cfg.episodes * cfg.steps
    got = {"n": 0, "bytes": 0, "ends": 0, "last": 0.0}
    done, lock = threading.Event(), threading.Lock()

    def on_t(s) -> None:  # Zenoh may call from more than one thread
        n = len(s.payload)
        with lock:
            got["n"] += 1
            got["bytes"] += n
            if got["n"] == total:
                got["last"] = time.time()
                done.set()

    def on_e(_s) -> None:
        with lock:
            got["ends"] += 1

    subs = [
        session.declare_subscriber(keys.transitions(RUN, "*"), on_t),
        session.declare_subscriber(keys.episodes(RUN, "*"), on_e),
    ]
    procs, go, finish, out = _start_sources(ctx, endpoint, "", images, cfg, ours=False)
    c0, t0 = _cpu(), time.time()
    go.set()
    sources, cpu_pub = _collect(procs, out)
    done.wait(120)
    t1 = got["last"] or time.time()
    cpu_sub = _cpu() - c0
    _stop(procs, finish)
    for s in subs:
        s.undeclare()
    session.close()
    dt = max(t1 - t0, 1e-9)
    return {
        "sent": sum(s["sent"] for s in sources),
        "received": got["n"],
        "transitions_per_s": got["n"] / dt,
        "mb_per_s": got["bytes"] / dt / 1e6,
        "wall_s": dt,
        "cpu_us_per_transition": {
            "sources": 1e6 * cpu_pub / max(1, got["n"]),
            "receiver": 1e6 * cpu_sub / max(1, got["n"]),
        },
    }


def _last_progress(log: Path) -> dict:
    lines = [x for x in log.read_text().splitlines() if x.startswith("progress ")]
    return json.loads(lines[-1][len("progress ") :]) if lines else {}


def _ingest_ours(ctx, images, cfg: TransportBenchConfig, tmp: Path) -> dict:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    n_eps = cfg.sources * cfg.episodes
    total = n_eps * cfg.steps
    log = tmp / "learner.log"
    cmd = [
        sys.executable, "-m", "services.learner", "--run", RUN, "--runs-root", str(tmp / "runs"),
        "--listen", endpoint, "--stage", "blow", "--updates-per-episode", "0",
        "--capacity", "1024", "--episodes", str(n_eps), "--checkpoint-every", str(n_eps),
    ]  # fmt: skip
    root = Path(__file__).resolve().parents[2]
    with log.open("w") as f:
        learner = subprocess.Popen(cmd, stdout=f, stderr=subprocess.STDOUT, cwd=root)
    try:
        procs, go, finish, out = _start_sources(ctx, endpoint, str(tmp / "outboxes"), images,
                                                cfg, True)  # fmt: skip
        c0, t0 = _proc_cpu(learner.pid), time.time()
        go.set()
        sources, cpu_pub = _collect(procs, out)
        t1 = max(s["t_done"] for s in sources)
        c1 = _proc_cpu(learner.pid)
        _stop(procs, finish)
        code = learner.wait(120)
    finally:
        if learner.poll() is None:
            learner.kill()
            learner.wait()
    files = sorted((tmp / "runs" / RUN / "episodes").glob("*/*.mcap"))
    m = _last_progress(log)
    dt = max(t1 - t0, 1e-9)
    acked = sum(s["acked"] for s in sources)
    stored = len(files)
    took = int(m.get("transitions", 0))
    return {
        "sent": sum(s["sent"] for s in sources),
        "episodes_sent": n_eps,
        "episodes_acked": acked,
        "episodes_stored": stored,
        "transitions_stored": took,
        "rejected": int(m.get("rejected", -1)),
        "resent_episodes": sum(s["resent"] for s in sources),
        "learner_exit": code,
        "transitions_per_s": total / dt if acked == n_eps else took / dt,
        "mb_per_s": total * _payload_bytes(images) / dt / 1e6,
        "wall_s": dt,
        "episode_mb_on_disk": sum(p.stat().st_size for p in files) / max(1, stored) / 1e6,
        "cpu_us_per_transition": {
            "sources": 1e6 * cpu_pub / total,
            "learner": 1e6 * (c1 - c0) / total if c0 is not None and c1 is not None else None,
        },
        "lost": n_eps - min(acked, stored) + (total - took),
        "complete": acked == n_eps and stored == n_eps and took == total and code == 0,
    }


def recorded_episodes(images, cfg: TransportBenchConfig) -> list[tuple[str, list[bytes], bytes]]:
    """(source, transition payloads, episode end payload) of ``processes`` sources' first 8
    episodes: what ``intake`` (the learner's handlers, given by the caller) is timed on."""
    out = []
    for j in range(cfg.processes):
        name = f"bench-{j:04d}"
        hdr, samples = Headers(RUN, name), _samples(images, j, cfg.steps)
        for e in range(min(cfg.episodes, 8)):
            ts = [encode_transition(hdr.next(), s, e, i) for i, s in enumerate(samples)]
            end = encode_episode_end(hdr.next(), episode=e, transitions=cfg.steps,
                                     complete=True, coverage=[0.4, 0.6])  # fmt: skip
            out.append((name, ts, end))
    return out


def _payload_bytes(images) -> int:
    return len(encode_transition(Headers(RUN, "x").next(), _samples(images, 0, 1)[0], 0, 0))


# ------------------------------------------------------------------------------ weights
def _weights_payload(mb: float) -> tuple[bytes, int]:
    """A real weights version (the dextairity networks, both stages) near ``mb`` MB (the
    grasp network's width in steps of 16), and that width."""
    import torch

    from shared.learning.learner import Learner, LearnerConfig
    from shared.policies.learned import arch_of

    torch.set_num_threads(1)

    def make(width: int) -> bytes:
        cfg = LearnerConfig(width=width, capacity=1)
        learner = Learner(cfg)
        version, blobs = learner.weights()
        arch = arch_of(learner.nets, width, cfg.blocks)
        return encode_weights(Headers(RUN, "learner").next(), version + 1, blobs, "dextairity",
                              "both", 0, arch)  # fmt: skip

    width, payload = 16, make(16)  # the widths go in 16s (the group norms')
    while len(payload) < mb * 1e6 and width < 512:
        width += 16
        payload = make(width)
    return payload, width


def _subscriber_conf(endpoint: str, shm: bool):
    conf = zenoh_config(connect=[endpoint])
    conf.insert_json5("transport/shared_memory/enabled", json.dumps(bool(shm)))
    return conf


def _weights_sub(endpoint: str, shm: bool, ready, out) -> None:
    import zenoh

    session = zenoh.open(_subscriber_conf(endpoint, shm))

    def on_weights(s) -> None:
        t = time.time()
        n, via_shm = len(s.payload), s.payload.as_shm() is not None
        m = decode_weights(s.payload.to_bytes())
        out.put((os.getpid(), m.version, t, time.time(), n, via_shm))

    sub = session.declare_subscriber(keys.weights(RUN), on_weights)
    ready.put(os.getpid())
    time.sleep(3600)  # until terminated
    sub.undeclare()


def _weights_fanout(ctx, payload: bytes, cfg: TransportBenchConfig, shm: bool) -> dict:
    import zenoh

    from shared.transport.session import SharedPut

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    conf = zenoh_config(listen=[endpoint])
    conf.insert_json5("transport/shared_memory/enabled", json.dumps(bool(shm)))
    session = zenoh.open(conf)
    pub = reliable_publisher(session, keys.weights(RUN))
    shared = SharedPut(pool_bytes=3 * len(payload)) if shm else None
    ready, out = ctx.Queue(), ctx.Queue()
    procs = [
        ctx.Process(target=_weights_sub, args=(endpoint, shm, ready, out), daemon=True)
        for _ in range(cfg.subscribers)
    ]
    for p in procs:
        p.start()
    try:
        for _ in procs:
            ready.get(timeout=300)
        time.sleep(1.5)
        arrive, decoded, via = [], [], []
        for _ in range(cfg.repeats):
            t0 = time.time()
            if shared is not None:
                shared.put(pub, payload)
            else:
                pub.put(payload)
            got = [out.get(timeout=120) for _ in procs]
            arrive.append(1e3 * (max(g[2] for g in got) - t0))
            decoded.append(1e3 * (max(g[3] for g in got) - t0))
            via.append(all(g[5] for g in got))
            time.sleep(0.3)
    finally:
        for p in procs:
            p.terminate()
        for p in procs:
            p.join(10)
        session.close()
    return {
        "to_all_ms": float(np.median(arrive)),
        "to_all_ms_each": arrive,
        "decoded_by_all_ms": float(np.median(decoded)),
        "through_shared_memory": all(via),
        "shared_pool": bool(shared and shared.enabled),
    }


# ------------------------------------------------------------------------------ the report
def run_transport_bench(cfg: TransportBenchConfig, progress=print, intake=None) -> dict:
    """``intake(episodes, run, folder) -> dict``: the learner's own cost on
    ``recorded_episodes`` (services.learner.service.intake_cost; the library does not import
    the services)."""
    if cfg.quick:
        cfg = TransportBenchConfig(**(asdict(cfg) | {"episodes": max(2, cfg.episodes // 4),
                                                     "repeats": 3, "quick": False}))  # fmt: skip
    ctx = mp.get_context("spawn")
    progress(f"transport: rendering {cfg.cloths} crumpled cloths for the transitions ...")
    images = recorded_images(cfg.cloths)
    load = os.getloadavg()[0]
    tmp = Path(tempfile.mkdtemp(prefix="dextairity-transport-"))
    try:
        progress(f"transport: raw Zenoh, {cfg.sources} sources in {cfg.processes} processes ...")
        raw = _ingest_raw(ctx, images, cfg)
        progress("transport: ours: outboxes, reliable puts, a learner storing and acking ...")
        ours = _ingest_ours(ctx, images, cfg, tmp)
        alone = None
        if intake is not None:
            progress("transport: the learner alone (its handlers, no transport) ...")
            alone = intake(recorded_episodes(images, cfg), RUN, tmp / "alone")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    progress(f"transport: a {cfg.weights_mb:g} MB weights version to {cfg.subscribers} "
             "subscribers, shared memory and TCP ...")  # fmt: skip
    payload, width = _weights_payload(cfg.weights_mb)
    shm = _weights_fanout(ctx, payload, cfg, shm=True)
    tcp = _weights_fanout(ctx, payload, cfg, shm=False)
    ratio = ours["transitions_per_s"] / max(1e-9, raw["transitions_per_s"])
    per = ours["cpu_us_per_transition"]
    report = {
        "config": asdict(cfg),
        "cpus": os.cpu_count(),
        "load_before": load,
        "payload_kb": _payload_bytes(images) / 1e3,
        "ingest": {"ours": ours, "raw": raw, "ratio_vs_raw": ratio, "learner_alone": alone},
        "weights": {"mb": len(payload) / 1e6, "width": width, "shm": shm, "tcp": tcp},
        "goals": {
            "transitions_per_s": GOAL_RATE,
            "ratio_vs_raw": GOAL_RATIO,
            "weights_to_all_ms": GOAL_WEIGHTS_MS,
        },
    }
    report["met"] = {
        "transitions_per_s": ours["complete"] and ours["transitions_per_s"] >= GOAL_RATE,
        "ratio_vs_raw": ratio >= GOAL_RATIO and raw["received"] == raw["sent"],
        "nothing_lost": ours["lost"] == 0 and raw["received"] == raw["sent"],
        "weights_to_all_ms": shm["through_shared_memory"] and shm["to_all_ms"] < GOAL_WEIGHTS_MS,
    }
    if per["learner"]:  # what one learner core could take in at the CPU it spent in the run
        report["learner_core_transitions_per_s"] = 1e6 / per["learner"]
    return report


def _yes(ok: bool) -> str:
    return "met" if ok else "NOT met"


def format_report(r: dict) -> str:
    c, o, w = r["config"], r["ingest"]["ours"], r["ingest"]["raw"]
    a = r["ingest"]["learner_alone"] or {}
    met = r["met"]
    lines = [
        f"transport: {c['sources']} sources in {c['processes']} processes x {c['episodes']} "
        f"episodes x {c['steps']} transitions of {r['payload_kb']:.0f} kB ({r['cpus']} CPUs, "
        f"load {r['load_before']:.2f} before)",
        f"  ours {o['transitions_per_s']:8.0f} transitions/s {o['mb_per_s']:7.1f} MB/s  "
        f"(episodes acked {o['episodes_acked']}/{o['episodes_sent']}, stored "
        f"{o['episodes_stored']}, transitions {o['transitions_stored']}/{o['sent']}, rejected "
        f"{o['rejected']}, resent {o['resent_episodes']})",
        f"  raw  {w['transitions_per_s']:8.0f} transitions/s {w['mb_per_s']:7.1f} MB/s  "
        f"(received {w['received']}/{w['sent']})",
        f"  CPU per transition: ours {o['cpu_us_per_transition']['sources']:.0f} us in the "
        f"sources + {o['cpu_us_per_transition']['learner'] or float('nan'):.0f} us in the "
        f"learner; raw {w['cpu_us_per_transition']['sources']:.0f} + "
        f"{w['cpu_us_per_transition']['receiver']:.0f} us",
        f"  the learner alone: {a.get('cpu_us_per_transition', math.nan):.0f} us CPU per "
        f"transition ({a.get('take_in_us', math.nan):.0f} taking in, "
        f"{a.get('store_us', math.nan):.0f} storing): "
        f"{a.get('transitions_per_core_s', math.nan):.0f} transitions per core-second",
        f"  goal >= {r['goals']['transitions_per_s']:.0f}/s with nothing lost: "
        f"{_yes(met['transitions_per_s'] and met['nothing_lost'])}; ratio ours/raw "
        f"{r['ingest']['ratio_vs_raw']:.2f} (goal >= {r['goals']['ratio_vs_raw']}): "
        f"{_yes(met['ratio_vs_raw'])}",
    ]
    ww = r["weights"]
    for mode in ("shm", "tcp"):
        m = ww[mode]
        lines.append(
            f"weights {ww['mb']:.1f} MB to {c['subscribers']} subscribers, "
            f"{'shared memory' if mode == 'shm' else 'TCP (shared memory off)'}: "
            f"{m['to_all_ms']:.1f} ms to all, decoded by all {m['decoded_by_all_ms']:.1f} ms "
            f"(median of {c['repeats']}; through shared memory: {m['through_shared_memory']})"
        )
    lines.append(f"  goal < {r['goals']['weights_to_all_ms']:.0f} ms through shared memory: "
                 f"{_yes(met['weights_to_all_ms'])}")  # fmt: skip
    return "\n".join(lines)

"""``dextairity actor``: runs episodes with the newest weights and streams labelled transitions
to the learner over Zenoh.

Usage::

    run_actor(ActorConfig(run="r1", connect=["tcp/127.0.0.1:7447"], task="normal-rect",
                          method="dextairity", actor_id="actor-0"))

- Never waits for weights: it starts from fresh networks (eps = 1 explores at first anyway)
  or the learner's latest (asked once, 1 s timeout), and follows every newer version put.
- Every transition is sent as soon as its label is known and appended to the outbox on disk,
  and so is every step view (what each primitive saw and chose, for viewers); the episode end
  follows. An episode stays in the outbox until the learner acknowledges it,
  and is sent again after RESEND_S without an ack, and at once when a learner (re)appears.
- After a crash, the episode that was cut short is reported as incomplete (the learner
  discards its transitions) and its number is never reused.
"""

from __future__ import annotations

import signal
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numba
import torch

from services.learner.inprocess import exploration
from shared.envs.episode import MAX_STEPS, TEST_SEED0, run_episode
from shared.learning.learner import load_weights
from shared.policies.learned import LearnedPolicy, check_stage, make_nets
from shared.schema import keys
from shared.schema.messages import (
    Headers,
    check_id,
    decode_ack,
    decode_weights,
    encode_episode_end,
    encode_transition,
)
from shared.sim.catalog import ASSET_KINDS, CONTACT_AUTO, task_contact
from shared.transport.outbox import END, TRANSITION, VIEW, Outbox
from shared.transport.session import DEFAULT_ENDPOINT, open_session, reliable_publisher
from shared.validation import check_range
from shared.viewing.live import LiveRerun, RerunTarget
from shared.viewing.views import encode_step

RESEND_S = 20.0


class _Stopped(Exception):
    """Raised by SIGTERM/SIGINT to leave the running episode at once."""


@dataclass(frozen=True)
class ActorConfig:
    run: str = "run"
    """The run id (also the folder name under ``runs_root``)."""
    connect: tuple[str, ...] = (DEFAULT_ENDPOINT,)
    task: str = "normal-rect"
    method: str = "dextairity"
    stage: str = "both"
    actor_id: str = "actor-0"
    seed: int = 0
    """This actor's episode e uses cloth seed ``seed + e``."""
    episodes: int | None = None
    """Stop after this many episodes (None: until stopped)."""
    resolution: int = 40
    max_steps: int = MAX_STEPS
    runs_root: str = "runs"
    mode: str = "peer"
    width: int = 32
    blocks: int = 2
    keep_sent: bool = False
    """Keep acknowledged episodes in the outbox's ``sent/`` folder."""
    rerun: RerunTarget | None = None
    """Stream this actor's views to Rerun (see shared.viewing.live)."""
    contact: str = CONTACT_AUTO
    """The simulator's self-collision model (SimConfig.contact); ``"auto"``: the task's
    (``task_contact``), stored resolved."""

    def __post_init__(self) -> None:
        check_id("run", self.run)
        check_id("actor_id", self.actor_id)
        check_stage(self.method, self.stage)
        if self.task not in ASSET_KINDS:
            raise ValueError(f"task = {self.task!r}: expected one of {list(ASSET_KINDS)}")
        check_range("seed", self.seed, lo=0, hi=TEST_SEED0 - 1)
        check_range("resolution", self.resolution, lo=16, hi=200)
        object.__setattr__(self, "contact", task_contact(self.task, self.contact))


@dataclass
class _Weights:
    lock: threading.Lock = field(default_factory=threading.Lock)
    version: int = -1
    episodes: int = 0
    blobs: dict[str, bytes] | None = None
    learner_seen: threading.Event = field(default_factory=threading.Event)


def run_actor(cfg: ActorConfig, log=print) -> dict[str, int]:
    numba.set_num_threads(1)
    torch.set_num_threads(1)
    box = Outbox(Path(cfg.runs_root) / cfg.run / "actors" / cfg.actor_id, cfg.keep_sent)
    lock = threading.Lock()
    w = _Weights()
    stop = threading.Event()

    def on_signal(*_) -> None:
        stop.set()
        raise _Stopped

    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, on_signal)
    hdr = Headers(cfg.run, cfg.actor_id)
    session = open_session(mode=cfg.mode, connect=list(cfg.connect))
    stats = {"episodes": 0, "transitions": 0, "acked": 0, "resent": 0}

    def on_weights(sample) -> None:
        try:
            m = decode_weights(sample.payload.to_bytes())
        except ValueError as e:
            log(f"{cfg.actor_id}: ignored weights: {e}")
            return
        if (m.method, m.stage) != (cfg.method, cfg.stage):
            log(f"{cfg.actor_id}: ignored weights for {m.method}/{m.stage}")
            return
        with w.lock:
            if m.version > w.version:
                w.version, w.episodes, w.blobs = m.version, m.episodes, dict(m.nets)

    def on_ack(sample) -> None:
        try:
            a = decode_ack(sample.payload.to_bytes())
        except ValueError as e:
            log(f"{cfg.actor_id}: ignored ack: {e}")
            return
        if a.actor_id == cfg.actor_id:
            with lock:
                if box.ack(a.episode):
                    stats["acked"] += 1

    def on_learner(sample) -> None:
        if str(sample.kind).endswith("PUT"):
            w.learner_seen.set()

    subs = [
        session.declare_subscriber(keys.weights(cfg.run), on_weights),
        session.declare_subscriber(keys.acks(cfg.run, cfg.actor_id), on_ack),
        session.liveliness().declare_subscriber(
            keys.alive(cfg.run, "learner", "*"), on_learner, history=True
        ),
    ]
    token = session.liveliness().declare_token(keys.alive(cfg.run, "actor", cfg.actor_id))
    pub_t = reliable_publisher(session, keys.transitions(cfg.run, cfg.actor_id))
    pub_e = reliable_publisher(session, keys.episodes(cfg.run, cfg.actor_id))
    pub_v = reliable_publisher(session, keys.views(cfg.run, cfg.actor_id))
    pubs = {TRANSITION: pub_t, VIEW: pub_v, END: pub_e}
    live = LiveRerun(cfg.rerun, cfg.run, [cfg.actor_id], log=log) if cfg.rerun else None
    log(
        f"{cfg.actor_id}: {cfg.method}/{cfg.stage} on {cfg.task} (resolution {cfg.resolution}, "
        f"{cfg.contact} contact), cloth seeds from {cfg.seed}"
    )
    try:
        for reply in session.get(keys.weights_latest(cfg.run), timeout=1.0):
            if reply.ok is not None:
                on_weights(reply.ok)
    except Exception as e:  # no learner yet: start without its weights
        log(f"{cfg.actor_id}: no weights yet ({e})")

    # An episode cut short by a crash: tell the learner, never reuse its number.
    for e, recs in box.abandoned():
        n = {k: sum(1 for kind, _ in recs if kind == k) for k in (TRANSITION, VIEW)}
        end = encode_episode_end(
            hdr.next(), episode=e, transitions=n[TRANSITION], views=n[VIEW], complete=False
        )
        box.close_abandoned(e, end)
        log(f"{cfg.actor_id}: episode {e} was cut short; reported as incomplete")

    # Routes form in a moment: wait (at most 5 s) to see the learner, so that the first
    # transitions are not put before anyone can receive them (they would wait for a resend).
    w.learner_seen.wait(5.0)
    nets = make_nets(cfg.method, cfg.width, cfg.blocks)
    version = -1
    last_send: dict[int, float] = {}

    def resend(force: bool) -> None:
        now = time.time()
        with lock:
            todo = box.unacked()
        for e, recs in todo:
            if force or now - last_send.get(e, 0.0) > RESEND_S:
                for kind, payload in recs:
                    pubs[kind].put(payload)
                last_send[e] = now
                stats["resent"] += 1

    resend(force=True)
    try:
        while not stop.is_set() and (cfg.episodes is None or stats["episodes"] < cfg.episodes):
            if w.learner_seen.is_set():
                w.learner_seen.clear()
                resend(force=True)
            else:
                resend(force=False)
            with w.lock:
                if w.version != version and w.blobs is not None:
                    load_weights(nets, w.blobs)
                    version = w.version
                learned_episodes = w.episodes
            policy = LearnedPolicy(cfg.method, nets, cfg.stage, exploration(learned_episodes))
            with lock:
                e = box.begin()
            step, views = [0], [0]

            acted = max(version, 0)  # the weights this episode acts with

            def emit(kind, obs, decision, target, e=e, policy=policy, step=step, v=acted) -> None:
                for s in policy.samples(kind, obs, decision, target):
                    payload = encode_transition(hdr.next(), s, e, step[0], v)
                    with lock:
                        box.append(e, TRANSITION, payload)
                    pub_t.put(payload)
                    step[0] += 1

            def show(st, e=e, views=views, v=acted) -> None:
                payload = encode_step(hdr.next(), st, e, views[0], v)
                with lock:
                    box.append(e, VIEW, payload)
                pub_v.put(payload)
                views[0] += 1
                if live:
                    live.view(cfg.actor_id, payload)

            seed = cfg.seed + e
            if seed >= TEST_SEED0:
                raise ValueError(f"actor seed {seed} reached the held-out test seeds")
            res = run_episode(
                cfg.method,
                cfg.task,
                seed,
                cfg.resolution,
                cfg.max_steps,
                policy,
                emit,
                show,
                contact=cfg.contact,
            )
            end = encode_episode_end(
                hdr.next(),
                episode=e,
                transitions=step[0],
                views=views[0],
                complete=True,
                **res.end_fields(),
            )
            with lock:
                box.append(e, END, end, sync=True)
            pub_e.put(end)
            if live:
                live.episode(cfg.actor_id, end, version=max(version, 0))
            last_send[e] = time.time()
            stats["episodes"] += 1
            stats["transitions"] += step[0]
            log(
                f"{cfg.actor_id}: episode {e} seed {seed} coverage {res.coverage[0]:.2f} -> "
                f"{res.final:.2f}, {step[0]} transitions, weights v{version}"
            )
        # Give the learner a moment to acknowledge the last episodes (they stay on disk).
        deadline = time.time() + 5.0
        while box.pending() and time.time() < deadline and not stop.is_set():
            resend(force=False)
            time.sleep(0.1)
    except _Stopped:
        log(f"{cfg.actor_id}: stopped; an episode in progress is reported incomplete next time")
    finally:
        for sig in (signal.SIGTERM, signal.SIGINT):
            signal.signal(sig, signal.SIG_IGN)
        token.undeclare()
        for s in subs:
            s.undeclare()
        session.close()
        if live:
            live.close()
            stats["rerun_dropped"] = live.dropped
    stats["unacked"] = box.pending()
    return stats

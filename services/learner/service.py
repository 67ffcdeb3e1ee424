"""``dextairity learner``: ingests transitions over Zenoh, stores every episode (MCAP + replay),
acknowledges it, trains, and publishes versioned weights.

Usage::

    run_learner(LearnerServiceConfig(run="r1", listen=["tcp/127.0.0.1:7447"]))

- Transitions and step views are held per (source, episode) until the episode's end arrives
  with all of them; then the episode is written to
  ``runs/RUN/episodes/SOURCE/EPISODE.mcap``, its samples go into the replays, and the actor
  gets an ack. Duplicates (a resend) are dropped by (source, episode, step); an episode
  already stored is acknowledged again, never stored twice.
  An episode reported incomplete is recorded (marked so) but never trained on; with
  ``--validation-every N`` one episode in N of each source is held out (its samples are the
  validation data: the loss on them is taken at every checkpoint and reported).
- A message that does not decode, has another schema version, is oversize, comes from another
  run or names a sender other than its key's is rejected, logged and counted.
- Weights: a put on every new version and a queryable answering the latest.
- The run complete (``--episodes`` stored): after its last checkpoint it tells every source
  (a run end on ``keys.run_end``, once a second for up to ``END_LINGER_S`` s, until none is
  left); they stop and exit 0.
- Actors are tracked through liveliness (joined, lost); metrics are published every 2 s,
  appended to ``runs/RUN/learner/metrics-*.mcap`` and printed as one JSON line
  (``progress {...}``) for ``dextairity launch``.
- ``rerun``: every view as it arrives, every stored episode and the metrics stream to Rerun
  (one tab per actor that joined), from a worker that never holds the loop up.
- A full disk: an episode that cannot be written is not acknowledged (its partial file is
  removed), kept in memory and retried every ``RETRY_S`` s (and on each resend); the log says
  so once per episode, the metrics count it (``unstored``, ``store_error``); a checkpoint or
  a metrics record that cannot be written is skipped (the previous checkpoint stays whole)
  and taken again later. It goes on by itself when space returns.
- Checkpoints every ``checkpoint_every`` stored episodes and on SIGTERM/SIGINT; ``resume``
  continues from the last one and first stores any episode file on disk that the checkpoint
  does not hold (it was acknowledged after the checkpoint was taken). A run that crashed
  before its first checkpoint resumes too: its networks start again as ``RUN/learner/
  start.json`` says (fresh or ``--init``'s, written before anything is taken in) and the
  replay is rebuilt from every stored episode.
"""

from __future__ import annotations

import json
import os
import queue
import signal
import threading
import time
from collections import deque
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import TYPE_CHECKING

import numba
import torch
import zenoh

from shared.learning.learner import (
    START_FILE,
    Learner,
    LearnerConfig,
    check_continue,
    check_start,
    continue_from,
    has_checkpoint,
    init_nets,
    net_hashes,
)
from shared.options import Command, nested, opt
from shared.policies.learned import arch_of
from shared.recording.episodes import EpisodeWriter, MetricsLog, read_episode
from shared.runs import DEFAULT_ROOT, resolve_run
from shared.schema import dextairity_pb2 as pb
from shared.schema import keys
from shared.schema.messages import (
    Headers,
    decode_episode_end,
    decode_transition,
    decode_view,
    encode_ack,
    encode_metrics,
    encode_run_end,
    encode_weights,
)
from shared.transport.session import (
    DEFAULT_ENDPOINT,
    SharedPut,
    open_session,
    reliable_publisher,
)
from shared.validation import ConfigError, check_file, check_range
from shared.viewing.target import RerunTarget, parse_target

if TYPE_CHECKING:
    from shared.viewing.live import LiveRerun

METRICS_S = 2.0
END_LINGER_S = 10.0
"""How long a learner that completed its run tells its sources so before it exits, s."""
RETRY_S = 2.0
"""How often episodes that could not be written (a full disk) are tried again, s."""
UPDATES_PER_TURN = 4
"""Updates per network between two looks at the inbox and the stop signal."""
QUARANTINE = "quarantine"
"""The run's folder for episode files found unreadable on a restart (never deleted)."""


@dataclass(frozen=True)
class LearnerServiceConfig:
    run: str = opt("run")
    """The run: an id (its folder is RUNS_ROOT/RUN) or a path to its folder."""
    runs_root: str = opt(DEFAULT_ROOT)
    """Where run ids live."""
    listen: tuple[str, ...] = opt((DEFAULT_ENDPOINT,))
    """Zenoh endpoints to listen on (peer mode)."""
    connect: tuple[str, ...] = opt(())
    """Routers to connect to (across hosts; with mode client, listen is not used)."""
    mode: str = opt("peer", choices=("peer", "client"))
    """Zenoh mode: peer (one host) or client (through a router)."""
    zenoh_config: str | None = opt(None, metavar="FILE.json5")
    """A Zenoh JSON5 config to start from (TLS certificates and the like, deploy/); --mode,
    --connect and --listen still set theirs."""
    resume: bool = opt(False)
    """Continue from the run's checkpoint (or, before its first one, from how it started and
    its stored episodes)."""
    resume_if_any: bool = opt(False)
    """Resume the run if it was started before, else start it (a service manager's restart
    line: one command for the first start and every restart)."""
    episodes: int | None = opt(None)
    """Stop (checkpoint, exit 0) once this many episodes are stored."""
    checkpoint_every: int = opt(8)
    """Stored episodes between checkpoints (and one at the end)."""
    learner: LearnerConfig = nested(LearnerConfig)
    rerun: RerunTarget | None = opt(None, nargs="+", parse=parse_target, metavar="MODE")
    """Stream every source's views, the stored episodes and the metrics to Rerun: spawn (a
    native viewer), connect [ADDR] (default rerun+http://127.0.0.1:9876/proxy) or save
    FILE.rrd."""
    init: str | None = opt(None, metavar="CKPT")
    """A new run starts from this checkpoint's (or ``dextairity export`` folder's) networks,
    with a fresh replay."""
    explore_from: int = opt(0, metavar="N")
    """Explore as if N episodes had been learned before this run's first (a run that
    continues another's networks with --init continues its schedule too); a resumed run keeps
    the one it started with."""
    continue_run: bool = opt(False, flag="--continue")
    """With --init of an export written with --optimiser: go on where that run stopped, in a
    later session or on another machine: its networks, Adam's state and its exploration
    schedules (the replay starts empty and refills)."""
    blow_explore_from: int | None = opt(None, metavar="N")
    """The blow network's schedule from N episodes instead (none: explore_from's): a run that
    continues a trained grasp with a new blow network explores the blow from the start."""

    def __post_init__(self) -> None:
        run = resolve_run(self.run, self.runs_root)
        check_file("zenoh_config", self.zenoh_config)
        if self.resume_if_any:
            started = has_checkpoint(run.dir / "checkpoint") or (run.dir / START_FILE).is_file()
            object.__setattr__(self, "resume", self.resume or started)
            if self.resume:  # a resumed run keeps its own networks and schedule
                object.__setattr__(self, "init", None)
                object.__setattr__(self, "explore_from", 0)
                object.__setattr__(self, "blow_explore_from", None)
                object.__setattr__(self, "continue_run", False)
        init = check_start(
            run.dir / "checkpoint", self.resume, self.init, self.explore_from, self.runs_root
        )
        if self.blow_explore_from is not None:
            check_start(run.dir / "checkpoint", self.resume, None, self.blow_explore_from)
        object.__setattr__(self, "init", init)
        check_continue(
            self.continue_run, init, self.explore_from, self.blow_explore_from, self.learner
        )
        check_range("checkpoint_every", self.checkpoint_every, lo=1)
        if self.episodes is not None:
            check_range("episodes", self.episodes, lo=1)


class LearnerService:
    def __init__(self, cfg: LearnerServiceConfig, log=print) -> None:
        self.cfg, self.log = cfg, log
        r = resolve_run(cfg.run, cfg.runs_root)
        self.run_id, self.dir = r.id, r.dir
        self.ckpt = self.dir / "checkpoint"
        if cfg.resume and has_checkpoint(self.ckpt):
            self.learner = Learner.load(self.ckpt, expect=cfg.learner)
        elif cfg.resume:  # it crashed before its first checkpoint: start as it started
            start = read_start(self.dir, cfg.learner)
            self._start(LearnerConfig(**start["learner"]), start["init"],
                        start["continue_run"], start["explore_from"],
                        start["blow_explore_from"])  # fmt: skip
            self.log(
                f"learner: run {self.run_id} has no checkpoint yet: networks as it started "
                f"({start['init'] or 'fresh'}), the replay rebuilt from its stored episodes"
            )
        else:
            self._start(cfg.learner, cfg.init, cfg.continue_run, cfg.explore_from,
                        cfg.blow_explore_from)  # fmt: skip
        self.stored: set[tuple[str, int]] = {
            (s, int(e)) for s, e in self.learner.extra.get("stored", [])
        }
        self.pending: dict[tuple[str, int], dict] = {}
        self.unstored: set[tuple[str, int]] = set()
        """Episodes complete in memory whose file could not be written: retried, not acked."""
        self.store_error = ""
        self.counts = {
            "transitions": 0, "duplicates": 0, "rejected": 0, "incomplete": 0, "quarantined": 0
        }  # fmt: skip
        self.actors: dict[str, str] = {}
        """The sources alive now and their roles ("actor", "bridge")."""
        self.seen_actors: set[str] = set()
        self.live: LiveRerun | None = None
        self.lags: deque[int] = deque(maxlen=256)
        """The policy lag of the last transitions stored (bounded: a long run's memory stays
        flat)."""
        self.inbox: queue.Queue = queue.Queue()
        self.hdr = Headers(self.run_id, "learner")
        self._weights_lock = threading.Lock()
        self._shared: SharedPut | None = None
        self._weights_payload = b""
        self._published = -1
        self.t0 = time.time()

    def _start(self, config: LearnerConfig, init: str | None, continue_run: bool,
               explore_from: int, blow_explore_from: int | None) -> None:  # fmt: skip
        """A new learner: fresh networks or ``init``'s, and the exploration schedule."""
        self.learner = Learner(config)
        if init is not None:
            self._init_from(init)
            if continue_run:
                continue_from(self.learner, init)
                self.log(f"learner: continues {init}'s optimiser and schedules "
                         f"{self.learner.extra['explore_from']}/"
                         f"{self.learner.extra['blow_explore_from']}")  # fmt: skip
        if explore_from:
            self.learner.extra["explore_from"] = explore_from  # kept when resumed
        if blow_explore_from is not None:
            self.learner.extra["blow_explore_from"] = blow_explore_from

    def _init_from(self, path: str) -> None:
        """Start the new run's networks from another run's (``init_nets``)."""
        state = init_nets(self.learner.nets, self.cfg.learner.method, path)
        own = int(state["episodes"])
        self.learner.extra["init"] = {
            "from": str(path),
            "episodes": own,
            "episodes_total": int(state.get("episodes_total", own)),  # with its own ancestry
            "nets_sha256": net_hashes(path),  # exactly which networks it started from
        }
        self.log(f"learner: networks from {path} ({state['episodes']} episodes of training)")

    # ---------------------------------------------------------------- storing
    def _rebuild_from_disk(self) -> None:
        """Store episode files the checkpoint does not hold (acked after it was taken)."""
        for path in sorted((self.dir / "episodes").glob("*/*.mcap")):
            key = (path.parent.name, int(path.stem))
            if key in self.stored:
                continue
            try:
                ep = read_episode(path)
            except Exception as e:  # truncated while writing: not acked, it will come again
                self._quarantine(path, e)
                continue
            if ep["end"] is None or not ep["end"].complete:
                continue
            held = self.learner.held_out(*key)
            for _h, sample, _m in ep["transitions"]:
                self.learner.insert(sample, held)
            self.learner.end_episode()
            self.stored.add(key)
            self.log(f"learner: stored {path} again from disk")

    def _quarantine(self, path: Path, err: Exception) -> None:
        """Move an unreadable episode file aside (never delete what might be evidence): to
        RUN/quarantine/SOURCE/, with a timestamp if that name is taken; say so and count it."""
        dest = self.dir / QUARANTINE / path.parent.name / path.name
        if dest.exists():
            dest = dest.with_name(f"{path.stem}.{time.strftime('%Y%m%dT%H%M%S')}{path.suffix}")
        dest.parent.mkdir(parents=True, exist_ok=True)
        path.rename(dest)
        self.counts["quarantined"] += 1
        self.log(
            f"learner: {path} is unreadable ({err}); moved to {dest} (its source resends the "
            "episode if it was not acknowledged; `dextairity mcap recover` reads what is left)"
        )

    def _reject(self, what: str, key: str, why: str) -> None:
        self.counts["rejected"] += 1
        self.log(f"learner: rejected {what} on {key}: {why}")

    def _check_sender(self, header: pb.Header, key: str) -> str:
        if header.run_id != self.run_id:
            return f"run_id = {header.run_id!r}: expected {self.run_id!r}"
        if header.source_id != keys.source_of(key):
            return f"unknown source: header.source_id = {header.source_id!r} on key {key}"
        return ""

    def on_transition(self, key: str, payload: bytes) -> None:
        try:
            header, sample, meta = decode_transition(payload)
        except ValueError as e:
            return self._reject("transition", key, str(e))
        why = self._check_sender(header, key)
        if not why and sample.net not in self.learner.replays:
            why = f"net = {sample.net!r}: this learner trains {list(self.learner.replays)}"
        if not why:
            want = self.learner.replays[sample.net].spec["image"][0]
            if sample.fields["image"].shape != want:
                why = f"image has shape {sample.fields['image'].shape}: expected {want}"
        if why:
            return self._reject("transition", key, why)
        ep = (header.source_id, meta["episode"])
        if ep in self.stored:
            self.counts["duplicates"] += 1
            return None
        steps = self._pending(ep)["steps"]
        if meta["step"] in steps:
            self.counts["duplicates"] += 1
            return None
        steps[meta["step"]] = (payload, sample, meta)
        self.counts["transitions"] += 1
        self._try_store(ep)
        return None

    def _pending(self, ep: tuple[str, int]) -> dict:
        return self.pending.setdefault(ep, {"steps": {}, "views": {}, "end": None})

    def on_view(self, key: str, payload: bytes) -> None:
        try:
            view = decode_view(payload)
        except ValueError as e:
            return self._reject("step view", key, str(e))
        why = self._check_sender(view.header, key)
        if why:
            return self._reject("step view", key, why)
        ep = (view.header.source_id, view.episode)
        if ep in self.stored or view.index in self._pending(ep)["views"]:
            self.counts["duplicates"] += 1
            return None
        self.pending[ep]["views"][view.index] = payload
        if self.live:
            self.live.view(ep[0], payload)
        self._try_store(ep)
        return None

    def on_episode_end(self, key: str, payload: bytes) -> None:
        try:
            end = decode_episode_end(payload)
        except ValueError as e:
            return self._reject("episode end", key, str(e))
        why = self._check_sender(end.header, key)
        if why:
            return self._reject("episode end", key, why)
        ep = (end.header.source_id, end.episode)
        if ep in self.stored:
            self.counts["duplicates"] += 1
            self._ack(ep)
            return None
        self._pending(ep)["end"] = end
        self._try_store(ep)
        return None

    def _try_store(self, ep: tuple[str, int]) -> None:
        p = self.pending[ep]
        end = p["end"]
        if end is None:
            return
        if end.complete and (
            sorted(p["steps"]) != list(range(end.transitions))
            or sorted(p["views"]) != list(range(end.views))
        ):
            return  # more to come
        if self.unstored and ep not in self.unstored:
            self.retry_unstored()  # what a full disk held back is stored first, in order
        stored_index = self.learner.episodes if end.complete else None
        if not self._write(ep, p, end, stored_index):
            return  # not acknowledged: the actor keeps it, and it is tried again
        if self.live:
            versions = [meta["weights_version"] for _p, _s, meta in p["steps"].values()]
            version = max(versions) if versions else -1
            self.live.episode(ep[0], end.SerializeToString(), stored_index, version)
        del self.pending[ep]
        self.stored.add(ep)
        if end.complete:
            held = self.learner.held_out(*ep)  # validation data: stored, never trained on
            for step in sorted(p["steps"]):
                _payload, sample, meta = p["steps"][step]
                self.learner.insert(sample, held)
                self.lags.append(self.learner.version - meta["weights_version"])
            self.learner.end_episode()
            self.log(
                f"learner: stored {ep[0]} episode {ep[1]} ({end.transitions} transitions, "
                f"coverage {end.coverage[0]:.2f} -> {end.coverage[-1]:.2f})"
                + (", held out for validation" if held else "")
            )
        else:
            self.counts["incomplete"] += 1
            self.log(f"learner: {ep[0]} episode {ep[1]} is incomplete: recorded, not trained on")
        self._ack(ep)
        if end.complete and self.learner.episodes % self.cfg.checkpoint_every == 0:
            self.checkpoint()

    def _write(self, ep: tuple[str, int], p: dict, end, stored_index: int | None) -> bool:
        """The episode's file; False (nothing left on disk) when it cannot be written."""
        w = None
        try:
            w = EpisodeWriter(self.dir / "episodes", ep[0], ep[1],
                              run_config=asdict(self.cfg.learner), staged=True)  # fmt: skip
            for step in sorted(p["steps"]):
                w.transition(p["steps"][step][0])
            for index in sorted(p["views"]):
                w.view(p["views"][index])
            w.finish(end, stored=stored_index)
        except OSError as e:
            if w is not None:
                w.discard()
            if ep not in self.unstored:
                self.log(f"learner: could not store {ep[0]} episode {ep[1]}: {e}; not "
                         f"acknowledged, kept in memory, tried again every {RETRY_S:g} s (free "
                         f"space under {self.dir})")  # fmt: skip
            self.unstored.add(ep)
            self.store_error = str(e)
            return False
        if ep in self.unstored:
            self.unstored.discard(ep)
            self.log(f"learner: stored {ep[0]} episode {ep[1]} on a retry")
            if not self.unstored:
                self.store_error = ""
        return True

    def retry_unstored(self) -> None:
        """Try again to write every episode a full disk held back."""
        for ep in sorted(self.unstored):
            if ep in self.pending:
                self._try_store(ep)

    def _ack(self, ep: tuple[str, int]) -> None:
        self.session.put(
            keys.acks(self.run_id, ep[0]),
            encode_ack(self.hdr.next(), ep[0], ep[1]),
            congestion_control=zenoh.CongestionControl.BLOCK,
        )

    def checkpoint(self) -> None:
        """Save the learner (atomically: a failed save leaves the previous checkpoint whole);
        a full disk skips it, saying so (it is taken again at the next one)."""
        self.learner.extra["stored"] = sorted([s, e] for s, e in self.stored)
        from safetensors import SafetensorError  # what its writer raises for an I/O error

        try:
            self.learner.validate()
            self.learner.save(self.ckpt)
            if not self.unstored:
                self.store_error = ""  # the disk takes writes again
        except (OSError, SafetensorError) as e:
            import shutil

            shutil.rmtree(Path(self.ckpt).with_name(Path(self.ckpt).name + ".new"),
                          ignore_errors=True)  # fmt: skip
            self.store_error = str(e)
            self.log(f"learner: checkpoint not written: {e}; the previous one stays, the next "
                     "is tried at the next checkpoint")  # fmt: skip

    # ---------------------------------------------------------------- weights & metrics
    @property
    def schedule_episodes(self) -> int:
        """Where the grasp's exploration schedule is (stored + explore_from)."""
        return self.learner.schedule_episodes[0]

    def _publish_weights(self) -> None:
        version, blobs = self.learner.weights()
        c = self.cfg.learner
        payload = encode_weights(
            self.hdr.next(),
            version,
            blobs,
            c.method,
            c.stage,
            self.schedule_episodes,
            arch_of(self.learner.nets, c.width, c.blocks),
            self.learner.eps(),
        )
        with self._weights_lock:
            self._weights_payload = payload
        if self._shared is None:  # room for three versions: slow actors may still map one
            self._shared = SharedPut(pool_bytes=max(32 << 20, 3 * len(payload)))
        self._shared.put(self.pub_w, payload)  # actors on this host map it, others get a copy
        self._published = version

    def _on_query(self, query) -> None:
        with self._weights_lock:
            payload = self._weights_payload
        query.reply(keys.weights_latest(self.run_id), payload)

    def metrics(self) -> dict:
        lag = sum(self.lags) / max(1, len(self.lags))
        return {
            "episodes": self.learner.episodes,
            "transitions": self.counts["transitions"],
            "transitions_per_s": self.counts["transitions"] / max(1e-9, time.time() - self.t0),
            "replay_sizes": {n: len(r) for n, r in self.learner.replays.items()},
            "losses": {n: v for n, v in self.learner.last_loss.items() if v == v},
            "updates": dict(self.learner.updates),
            "weights_version": self.learner.version,
            "policy_lag": lag,
            "actors": len(self.actors),
            "rejected": self.counts["rejected"],
            "actor_ids": sorted(self.actors),
            "quarantined": self.counts["quarantined"],
            "source_roles": dict(sorted(self.actors.items())),
            "unstored": len(self.unstored),
            "store_error": self.store_error,
            "eps": {n: v for n, v in self.learner.eps().items() if n in self.learner.replays},
            "val_sizes": {n: len(r) for n, r in self.learner.held.items()},
            "val_losses": {n: v for n, v in self.learner.val_loss.items() if v == v},
        }

    def _on_alive(self, key: str, kind: str) -> None:
        """A source's liveliness token appeared (joined) or went (lost); roles other than the
        learner's are sources, told apart only by their id and role."""
        role, source = keys.role_of(key), keys.source_of(key)
        if role == "learner":
            return
        if kind.endswith("PUT"):
            self.actors[source] = role
            self.seen_actors.add(source)
            self.log(f"learner: {role} {source} joined")
        else:
            self.actors.pop(source, None)
            self.log(f"learner: {role} {source} lost")
        if self.live:
            self.live.set_sources(sorted(self.seen_actors))

    # ---------------------------------------------------------------- main loop
    def run(self) -> dict:
        numba.set_num_threads(1)
        torch.set_num_threads(1)
        stop = threading.Event()
        for sig in (signal.SIGTERM, signal.SIGINT):
            signal.signal(sig, lambda *_: stop.set())
        listen = [] if self.cfg.mode == "client" else list(self.cfg.listen)
        self.session = open_session(
            mode=self.cfg.mode,
            listen=listen,
            connect=list(self.cfg.connect),
            config_file=self.cfg.zenoh_config,
        )
        run = self.run_id
        if self.cfg.resume:
            self._rebuild_from_disk()
        else:  # before anything is taken in: a crash before the first checkpoint resumes
            write_start(self.dir, self.cfg)
        put = self.inbox.put
        subs = [
            self.session.declare_subscriber(
                keys.transitions(run, "*"),
                lambda s: put(("t", str(s.key_expr), s.payload.to_bytes())),
            ),
            self.session.declare_subscriber(
                keys.episodes(run, "*"), lambda s: put(("e", str(s.key_expr), s.payload.to_bytes()))
            ),
            self.session.declare_subscriber(
                keys.views(run, "*"), lambda s: put(("v", str(s.key_expr), s.payload.to_bytes()))
            ),
            self.session.liveliness().declare_subscriber(  # every source role
                keys.alive(run, "*", "*"),
                lambda s: put(("alive", str(s.key_expr), str(s.kind))),
                history=True,
            ),
            self.session.declare_queryable(keys.weights_latest(run), self._on_query),
        ]
        self.pub_w = reliable_publisher(self.session, keys.weights(run))
        pub_m = self.session.declare_publisher(keys.metrics(run))
        self._publish_weights()
        token = self.session.liveliness().declare_token(keys.alive(run, "learner", "learner"))
        metrics_log = MetricsLog(self.dir / "learner")
        if self.cfg.rerun:
            from shared.viewing.live import LiveRerun

            self.live = LiveRerun(self.cfg.rerun, run, log=self.log)
        where = f"connected to {list(self.cfg.connect)}" if not listen else f"on {listen}"
        self.log(f"learner: run {run} in {self.dir}, listening {where}")
        last_metrics = last_retry = 0.0
        finished = False
        try:
            while not stop.is_set():
                if self.cfg.episodes is not None and self.learner.episodes >= self.cfg.episodes:
                    finished = True
                    break
                behind = any(self.learner.due(n) for n in self.learner.active)
                try:  # no wait while updates are due
                    kind, key, data = self.inbox.get(timeout=0.0 if behind else 0.2)
                except queue.Empty:
                    kind = None
                if kind == "t":
                    self.on_transition(key, data)
                elif kind == "e":
                    self.on_episode_end(key, data)
                elif kind == "v":
                    self.on_view(key, data)
                elif kind == "alive":
                    self._on_alive(key, data)
                if self.inbox.empty():
                    # A few at a time: transitions, acks and Ctrl-C are answered between them
                    # (a learner behind by hundreds of updates once took minutes to stop).
                    self.learner.train_due(limit=UPDATES_PER_TURN)
                    if self.learner.version != self._published:
                        self._publish_weights()
                if self.unstored and time.time() - last_retry > RETRY_S:
                    self.retry_unstored()
                    last_retry = time.time()
                if time.time() - last_metrics > METRICS_S:
                    m = self._report(pub_m, metrics_log)
                    last_metrics = time.time()
        finally:
            self.checkpoint()
            m = self._report(pub_m, metrics_log)
            if finished:
                self._tell_sources(stop)
            try:
                metrics_log.close()
            except OSError as e:  # a full disk: the records before stay readable
                self.log(f"learner: the metrics file could not be closed: {e}")
            if self.live:
                self.live.close()
            token.undeclare()
            for s in subs:
                s.undeclare()
            self.session.close()
        return m

    def _tell_sources(self, stop: threading.Event) -> None:
        """The run is complete: tell every source (a run end each second) until all have gone
        or END_LINGER_S passed; what they send meanwhile is neither stored nor acknowledged."""
        n = self.learner.episodes
        reason = f"the run is complete: {n} episodes stored (--episodes {self.cfg.episodes})"
        pub = reliable_publisher(self.session, keys.run_end(self.run_id))
        deadline = time.time() + END_LINGER_S
        while time.time() < deadline and not stop.is_set():
            pub.put(encode_run_end(self.hdr.next(), n, reason))
            t = time.time() + 1.0
            while time.time() < t:
                try:
                    kind, key, data = self.inbox.get(timeout=0.1)
                except queue.Empty:
                    continue
                if kind == "alive":
                    self._on_alive(key, data)
            if not self.actors:
                break
        left = sorted(self.actors)
        self.log(f"learner: {reason}; told the sources to stop"
                 + (f" ({len(left)} still connected after {END_LINGER_S:g} s: {left})"
                    if left else ", all have gone"))  # fmt: skip
        pub.undeclare()

    def _report(self, pub_m, metrics_log: MetricsLog) -> dict:
        """Metrics: published, appended to the metrics file, streamed, printed."""
        m = self.metrics()
        payload = encode_metrics(self.hdr.next(), **m)
        pub_m.put(payload)
        try:
            metrics_log.write(payload)
        except OSError as e:  # a full disk: this record is lost, the next ones are tried
            self.store_error = str(e)
        if self.live:
            self.live.metrics(payload)
        self.log("progress " + json.dumps(m))
        return m


def write_start(run_dir: Path, cfg: LearnerServiceConfig) -> None:
    """``START_FILE``: what this run's learner starts from, before it takes anything in."""
    path = run_dir / START_FILE
    path.parent.mkdir(parents=True, exist_ok=True)
    record = {
        "learner": asdict(cfg.learner),
        "init": cfg.init,
        "continue_run": cfg.continue_run,
        "explore_from": cfg.explore_from,
        "blow_explore_from": cfg.blow_explore_from,
    }
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(record, indent=2))
    os.replace(tmp, path)


def read_start(run_dir: Path, expect: LearnerConfig) -> dict:
    """``START_FILE`` of a run, checked against the resuming learner's method and stage."""
    path = run_dir / START_FILE
    try:
        start = json.loads(path.read_text())
        known = {f.name for f in fields(LearnerConfig)}
        start["learner"] = {k: v for k, v in start["learner"].items() if k in known}
        config = LearnerConfig(**start["learner"])
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise ConfigError(f"{path}: unreadable ({e}): the run cannot be resumed") from None
    for key in ("method", "stage"):
        if getattr(expect, key) != getattr(config, key):
            raise ConfigError(
                f"{path}: {key} = {getattr(config, key)!r}: expected {getattr(expect, key)!r} "
                "(use another --run folder)"
            )
    return start


def run_learner(cfg: LearnerServiceConfig, log=print) -> dict:
    return LearnerService(cfg, log).run()


def main(cfg: LearnerServiceConfig, args) -> int:
    run_learner(cfg, log=lambda s: print(s, flush=True))
    return 0


COMMAND = Command(
    "learner",
    "the learner service: stores episodes, trains, publishes weights over Zenoh",
    LearnerServiceConfig,
    main,
    description="Ingest transitions from actors and bridges over Zenoh, store each episode "
    "(MCAP and replay), acknowledge it, train, and publish versioned weights.",
)


def intake_cost(episodes, run: str, folder: Path) -> dict:
    """The learner's own cost of taking episodes in, without transport or other processes
    (``dextairity bench transport``): ``episodes`` ((source, transition payloads, end
    payload), e.g. shared.benchmarks.transport.recorded_episodes) handed straight to a blow
    learner's handlers (its Zenoh session real, connected to nothing); CPU per transition
    taking in (decode, validate, keep) and storing (the MCAP file and its fsync, the replay,
    the ack)."""
    lc = LearnerConfig(stage="blow", updates_per_episode=0.0, capacity=1024)
    cfg = LearnerServiceConfig(run=run, runs_root=str(folder), learner=lc,
                               checkpoint_every=1 << 30)  # fmt: skip
    svc = LearnerService(cfg, log=lambda s: None)
    svc.session = open_session(listen=[])
    take = store = 0.0
    n = 0
    try:
        for source, transitions, end in episodes:
            kt, ke = keys.transitions(run, source), keys.episodes(run, source)
            c0 = time.process_time()
            for p in transitions:
                svc.on_transition(kt, p)
            c1 = time.process_time()
            svc.on_episode_end(ke, end)
            take, store = take + c1 - c0, store + time.process_time() - c1
            n += len(transitions)
    finally:
        svc.session.close()
    if svc.counts["rejected"] or svc.learner.episodes != len(episodes):
        raise RuntimeError(f"intake_cost: {svc.learner.episodes} of {len(episodes)} episodes "
                           f"stored, {svc.counts['rejected']} messages rejected")  # fmt: skip
    per = 1e6 * (take + store) / max(1, n)
    return {
        "transitions": n,
        "cpu_us_per_transition": per,
        "take_in_us": 1e6 * take / max(1, n),
        "store_us": 1e6 * store / max(1, n),
        "transitions_per_core_s": 1e6 / per if per else 0.0,
    }

"""The loop every episode source runs (a sim actor, the robot bridge): follow the learner's
weights, run episodes on its environment, send every labelled transition.

Usage::

    stats = run_source(SourceConfig(run="r1", source_id="actor-0", slot=0), env, log=print)

Three parts, the way Acme splits an actor: a ``WeightsFollower`` (the newest weights of the
run's method and stage, refused when their architecture differs), an ``EpisodeSender``
(outbox on disk, reliable puts, acks and resends) and the environment loop
(``shared.envs.episode.run_episode`` with a ``LearnedPolicy`` at the learner's exploration
rates). A source announces itself with a liveliness token of its ``role`` ("actor" or
"bridge"); the learner tells sources apart by their id and role only. It never waits for
weights: it starts from fresh networks (eps = 1 explores at first anyway) or the learner's
latest (asked once), and loads every newer version between episodes. SIGTERM/SIGINT leave the
running episode at once; it is reported incomplete at the next start. A full disk (the outbox
cannot be written) stops it cleanly the same way, saying so (``stats["disk_full"]``): what the
outbox holds stays, and is sent once the source starts again with space. The learner's run end
(the run is complete) stops it at the next step, exit 0 (``stats["run_over"]``). Without a
learner it collects up to a bounded outbox (``max_unacked`` episodes, ``max_outbox_mb``), then
waits, saying why, and goes on once acknowledgements come (``stats["waited_s"]``).
"""

from __future__ import annotations

import errno
import signal
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from shared.envs.config import MAX_STEPS
from shared.envs.contract import Environment
from shared.envs.episode import run_episode
from shared.options import opt
from shared.policies.learned import LEARNED_METHODS, STAGES, LearnedPolicy, arch_of, make_nets
from shared.policies.nets import DEFAULT_BLOCKS, DEFAULT_WIDTH
from shared.runs import DEFAULT_ROOT, resolve_run
from shared.schema import keys
from shared.schema.messages import (
    Headers,
    decode_run_end,
    encode_episode_end,
    encode_transition,
)
from shared.seeds import MAX_SLOTS, training_seed
from shared.transport.follower import WeightsFollower
from shared.transport.outbox import END, TRANSITION, VIEW
from shared.transport.sender import EpisodeSender
from shared.transport.session import DEFAULT_ENDPOINT, open_session
from shared.validation import ConfigError, check_choice, check_file, check_id, check_range
from shared.viewing.target import RerunTarget, parse_target

ROLES = ("actor", "bridge")
"""What a source is: a sim actor or the robot bridge."""


def check_env_stage(env: Environment, stage: str) -> None:
    """A bag cell runs stage ``bag`` (the bag network) and only a bag cell does."""
    bag = "bag-blow" in env.action_spec().kinds
    if bag != (stage == "bag"):
        raise ConfigError(
            f"stage = {stage!r} on task {env.task!r}: "
            + ("a bag cell learns the bag network: use --stage bag" if bag
               else "stage 'bag' needs a bag task (--task bag-train, ...)")
        )  # fmt: skip


class _Stopped(Exception):
    """Raised by SIGTERM/SIGINT to leave the running episode at once."""


class _RunOver(Exception):
    """Raised between two steps once the learner says the run is complete."""


@dataclass(frozen=True)
class SourceConfig:
    run: str = opt("run")
    """The run: an id (its folder is RUNS_ROOT/RUN) or a path to its folder."""
    runs_root: str = opt(DEFAULT_ROOT)
    """Where run ids live."""
    connect: tuple[str, ...] = opt((DEFAULT_ENDPOINT,))
    """Zenoh endpoints to connect to: the learner (one host) or a router."""
    mode: str = opt("peer", choices=("peer", "client"))
    """Zenoh mode: peer (one host) or client (through a router)."""
    zenoh_config: str | None = opt(None, metavar="FILE.json5")
    """A Zenoh JSON5 config to start from (TLS certificates and the like, deploy/); --mode,
    --connect still set theirs."""
    source_id: str = opt("actor-0", flag="--id")
    """This source's id: names its outbox, its keys and its tab in the viewer."""
    slot: int = opt(0)
    """Its training seed range: episode e uses cloth seed shared.seeds.training_seed(slot, e);
    every source of a run needs its own slot."""
    method: str = opt("dextairity", choices=LEARNED_METHODS)
    """The method whose networks the learner trains."""
    stage: str = opt("both", choices=STAGES)
    """dextairity: grasp (with the fixed blow), blow (with the heuristic grasp) or both; bag
    (the bag network, on a bag cell)."""
    episodes: int | None = opt(None)
    """Stop after this many episodes (none: until stopped)."""
    max_steps: int = opt(MAX_STEPS)
    """Interaction steps per episode (a bag cell: blows at most, up to 4)."""
    width: int = opt(DEFAULT_WIDTH)
    """Channels of the grasp (fling, pick) networks' FCN: must match the learner's."""
    blocks: int = opt(DEFAULT_BLOCKS)
    """Dilated residual blocks of that FCN: must match the learner's."""
    keep_sent: bool = opt(False)
    """Keep acknowledged episodes in the outbox's ``sent/`` folder."""
    max_unacked: int = opt(64)
    """With this many episodes in the outbox unacknowledged (no learner, or one far behind),
    wait before the next episode, saying why, and go on once acknowledgements come."""
    max_outbox_mb: float = opt(2048.0)
    """Likewise for the outbox's size on disk, MB."""
    rerun: RerunTarget | None = opt(None, nargs="+", parse=parse_target, metavar="MODE")
    """Stream this source's views to Rerun: spawn (a native viewer), connect [ADDR] (default
    rerun+http://127.0.0.1:9876/proxy) or save FILE.rrd."""

    def __post_init__(self) -> None:
        resolve_run(self.run, self.runs_root)
        check_file("zenoh_config", self.zenoh_config)
        check_id("source id", self.source_id)
        check_range("slot", self.slot, lo=0, hi=MAX_SLOTS - 1)
        from shared.policies.learned import check_stage

        check_stage(self.method, self.stage)
        check_range("max_steps", self.max_steps, lo=1, hi=MAX_STEPS)
        check_range("max_unacked", self.max_unacked, lo=1)
        check_range("max_outbox_mb", self.max_outbox_mb, lo=0.001)
        if self.episodes is not None:
            check_range("episodes", self.episodes, lo=1)

    @property
    def run_id(self) -> str:
        return resolve_run(self.run, self.runs_root).id


def run_source(
    cfg: SourceConfig,
    env: Environment,
    role: str = "actor",
    log: Callable[[str], None] = print,
    between_episodes: Callable[[int], None] | None = None,
) -> dict[str, Any]:
    """Run episodes on ``env`` until ``cfg.episodes`` or a stop signal (see the module
    docstring); the counts. ``between_episodes(e)`` runs before episode e (the bridge asks its
    operator to reset the cloth there)."""
    import numba
    import torch

    check_choice("role", role, ROLES)
    check_env_stage(env, cfg.stage)
    numba.set_num_threads(1)
    torch.set_num_threads(1)
    run = resolve_run(cfg.run, cfg.runs_root)
    stop = threading.Event()

    def on_signal(*_: Any) -> None:
        stop.set()
        raise _Stopped

    before = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGTERM, signal.SIGINT)}
    hdr = Headers(run.id, cfg.source_id)
    session = open_session(mode=cfg.mode, connect=list(cfg.connect), config_file=cfg.zenoh_config)
    nets = make_nets(cfg.method, cfg.width, cfg.blocks, cfg.stage)
    sender = EpisodeSender(
        session, run.id, cfg.source_id, run.dir / "actors" / cfg.source_id, cfg.keep_sent, log
    )
    follower = WeightsFollower(
        session, run.id, cfg.method, cfg.stage, arch_of(nets, cfg.width, cfg.blocks), log
    )
    token = session.liveliness().declare_token(keys.alive(run.id, role, cfg.source_id))
    over: dict[str, Any] = {}
    run_over = threading.Event()

    def on_run_end(sample: Any) -> None:
        try:
            m = decode_run_end(sample.payload.to_bytes())
        except ValueError as e:
            log(f"{cfg.source_id}: ignored run end: {e}")
            return
        if m.header.run_id == run.id and not run_over.is_set():
            over.update(episodes=m.episodes, reason=m.reason)
            run_over.set()

    end_sub = session.declare_subscriber(keys.run_end(run.id), on_run_end)
    live = None
    if cfg.rerun:
        from shared.viewing.live import LiveRerun

        live = LiveRerun(cfg.rerun, run.id, [cfg.source_id], log=log, bags=cfg.stage == "bag")
    stats = {"episodes": 0, "transitions": 0}
    log(
        f"{cfg.source_id}: {role}, {cfg.method}/{cfg.stage} on {env.task}, training seeds of "
        f"slot {cfg.slot}"
    )
    try:
        follower.ask_latest(timeout=1.0)
        sender.report_abandoned(hdr)
        # Routes form in a moment: wait (at most 5 s) to see the learner, so that the first
        # transitions are not put before anyone can receive them (they would wait for a resend).
        sender.learner_seen.wait(5.0)
        sender.resend_all()
        while not stop.is_set() and (cfg.episodes is None or stats["episodes"] < cfg.episodes):
            sender.pump()
            _wait_for_room(cfg, sender, stop, run_over, stats, log)
            if run_over.is_set():
                raise _RunOver
            if follower.version < 0 and not follower.has_weights():  # started before it
                follower.ask_latest(timeout=0.5)
            version = follower.load_into(nets)
            policy = LearnedPolicy(cfg.method, nets, cfg.stage, follower.eps)
            e = sender.begin()
            if between_episodes is not None:
                between_episodes(e)
            n = _episode(cfg, env, policy, sender, hdr, e, max(version, 0), live, stats,
                         run_over)  # fmt: skip
            log(
                f"{cfg.source_id}: episode {e} seed {n['seed']} coverage {n['start']:.2f} -> "
                f"{n['final']:.2f}, {n['transitions']} transitions, weights v{version}"
                + (f"; incomplete, {n['ended']}" if n["ended"] else "")
            )
        sender.drain(5.0, stop)  # a moment for the last acks (the rest stays on disk)
    except _Stopped:
        log(f"{cfg.source_id}: stopped; an episode in progress is reported incomplete next time")
    except _RunOver:
        stats["run_over"] = over["reason"]
        log(f"{cfg.source_id}: the learner says {over['reason']}; stopping"
            + (f" ({sender.pending()} episodes in its outbox were not needed)"
               if sender.pending() else ""))  # fmt: skip
    except OSError as e:
        if e.errno not in (errno.ENOSPC, errno.EDQUOT):
            raise
        stats["disk_full"] = str(e)
        log(f"{cfg.source_id}: stopped: its outbox cannot be written ({e}); the episodes in "
            f"{sender.box.root} stay and are sent when it starts again with free space; "
            "the episode in progress is reported incomplete then")  # fmt: skip
    finally:
        for sig in before:  # a second signal must not cut the clean-up short
            signal.signal(sig, signal.SIG_IGN)
        token.undeclare()
        end_sub.undeclare()
        follower.close()
        sender.close()
        session.close()
        if live:
            live.close()
            stats["rerun_dropped"] = live.dropped
        for sig, handler in before.items():
            signal.signal(sig, handler)
    stats |= sender.stats
    stats["unacked"] = sender.pending()
    return stats


def _wait_for_room(cfg, sender, stop, run_over, stats, log) -> None:
    """Hold the next episode while the outbox is at its bound (``max_unacked`` episodes or
    ``max_outbox_mb``): no learner, or one far behind. Says why once, resends as due, and
    goes on when acknowledgements make room (or on a stop or the run's end)."""

    def full() -> tuple[int, float] | None:
        n, mb = sender.box.pending(), sender.box.size_bytes() / 1e6
        return (n, mb) if n >= cfg.max_unacked or mb >= cfg.max_outbox_mb else None

    at = full()
    if at is None:
        return
    t0 = time.time()
    log(f"{cfg.source_id}: waiting: its outbox holds {at[0]} unacknowledged episodes "
        f"({at[1]:.1f} MB; the bound is --max-unacked {cfg.max_unacked}, --max-outbox-mb "
        f"{cfg.max_outbox_mb:g}): no learner acknowledges them; it goes on when one "
        "does")  # fmt: skip
    while full() is not None and not stop.is_set() and not run_over.is_set():
        sender.pump()
        time.sleep(0.5)
    waited = time.time() - t0
    stats["waited_s"] = stats.get("waited_s", 0.0) + waited
    if not stop.is_set() and not run_over.is_set():
        log(f"{cfg.source_id}: the learner acknowledges again ({sender.box.pending()} "
            f"episodes pending); collecting again after {waited:.0f} s")  # fmt: skip


def _episode(cfg, env, policy, sender, hdr, e, version, live, stats, run_over) -> dict[str, Any]:
    """One episode, every transition and view sent as it is made, then its end (left at the
    next step once the learner says the run is complete)."""
    from shared.viewing.views import encode_step

    step, views = [0], [0]

    def emit(kind, obs, decision, target) -> None:
        if run_over.is_set():
            raise _RunOver
        for s in policy.samples(kind, obs, decision, target):
            sender.send(e, TRANSITION, encode_transition(hdr.next(), s, e, step[0], version))
            step[0] += 1

    def show(st) -> None:
        if run_over.is_set():
            raise _RunOver
        payload = encode_step(hdr.next(), st, e, views[0], version)
        sender.send(e, VIEW, payload)
        views[0] += 1
        if live:
            live.view(cfg.source_id, payload)

    seed = training_seed(cfg.slot, e)
    if cfg.stage == "bag":
        from shared.envs.bag import MAX_BLOWS, run_bag_episode

        res = run_bag_episode(env, cfg.method, seed, policy, None, min(cfg.max_steps, MAX_BLOWS),
                              emit, show)  # fmt: skip
    else:
        res = run_episode(env, cfg.method, policy, seed, cfg.max_steps, emit, show)
    end = encode_episode_end(
        hdr.next(),
        episode=e,
        transitions=step[0],
        views=views[0],
        complete=not res.interrupted,  # an interrupted episode is kept, never trained on
        **res.end_fields(),
    )
    sender.send(e, END, end)
    if live:
        live.episode(cfg.source_id, end, version=version)
    stats["episodes"] += 1
    stats["transitions"] += step[0]
    if res.interrupted:
        stats["interrupted"] = stats.get("interrupted", 0) + 1
    return {"seed": seed, "start": res.coverage[0], "final": res.final, "transitions": step[0],
            "ended": res.ended if res.interrupted else ""}  # fmt: skip

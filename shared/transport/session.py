"""Zenoh sessions as dextairity uses them.

Usage::

    session = open_session(listen=["tcp/127.0.0.1:7447"])              # the learner
    session = open_session(connect=["tcp/127.0.0.1:7447"])             # an actor
    pub = reliable_publisher(session, keys.transitions(run, me))       # never drops

One host needs nothing started by hand: peers with explicit endpoints, multicast scouting off
(so runs on one machine do not find each other by accident). Across hosts, actors connect to a
router in client mode (``mode="client"``; see deploy/).

Congestion: Zenoh's default for puts is DROP (a full queue silently discards the sample).
Transitions, episode ends, acks and weights use BLOCK with RELIABLE delivery: a publisher
waits for room instead of losing data. The learner never blocks on its subscribers: their
callbacks only append to a queue that its main loop drains.

Shared memory: between processes on one host Zenoh moves a put of 3 kB or more through its
implicit shared-memory pool (16 MB, one per session) instead of the socket. A weights version
(6-10 MB) does not fit that pool twice, so the learner puts it from a pool of its own
(``SharedPut``): every actor on the learner's host maps the same buffer instead of receiving a
copy over TCP; to other hosts Zenoh sends it over the network as usual.
"""

from __future__ import annotations

import json
from collections.abc import Sequence

import zenoh

MODES = ("peer", "client", "router")
DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
"""Where a one-host learner listens and its actors connect unless told otherwise."""


def zenoh_config(
    mode: str = "peer",
    listen: Sequence[str] = (),
    connect: Sequence[str] = (),
    multicast: bool = False,
    config_file: str | None = None,
) -> zenoh.Config:
    if mode not in MODES:
        raise ValueError(f"zenoh mode = {mode!r}: expected one of {list(MODES)}")
    for name, eps in (("listen", listen), ("connect", connect)):
        for ep in eps:
            if "/" not in ep:
                raise ValueError(
                    f"{name} endpoint = {ep!r}: expected PROTOCOL/ADDRESS, e.g. tcp/127.0.0.1:7447"
                )
    conf = zenoh.Config.from_file(config_file) if config_file else zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    if listen:
        conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
    if connect:
        conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
    if mode == "client" and not config_file:
        # A client started before its router waits for it instead of exiting.
        conf.insert_json5("connect/timeout_ms", "-1")
        conf.insert_json5("connect/exit_on_failure", "false")
    conf.insert_json5("scouting/multicast/enabled", json.dumps(bool(multicast)))
    return conf


def free_port() -> int:
    """A TCP port free on loopback now (for a one-host run's learner)."""
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def open_session(**kw) -> zenoh.Session:
    return zenoh.open(zenoh_config(**kw))


def reliable_publisher(session: zenoh.Session, key: str):
    return session.declare_publisher(
        key,
        congestion_control=zenoh.CongestionControl.BLOCK,
        reliability=zenoh.Reliability.RELIABLE,
    )


class SharedPut:
    """Puts large payloads (weights) through a shared-memory pool of its own.

    Usage::

        shared = SharedPut(pool_bytes=64 << 20)
        shared.put(pub, payload)        # falls back to a plain put without shared memory

    ``pool_bytes`` should hold two or three payloads (one may still be mapped by slow
    subscribers while the next is written). Where shared memory is not available (a container
    without /dev/shm, a platform without it) every put is a plain one; ``enabled`` says which.
    """

    def __init__(self, pool_bytes: int) -> None:
        self.pool_bytes = int(pool_bytes)
        self.error = ""
        try:
            import zenoh.shm as shm

            self._shm = shm
            self._provider = shm.ShmProvider.default_backend(self.pool_bytes)
        except Exception as e:  # no shared memory here: plain puts
            self._provider, self.error = None, f"{type(e).__name__}: {e}"

    @property
    def enabled(self) -> bool:
        return self._provider is not None

    def put(self, pub, payload: bytes) -> bool:
        """Put ``payload`` on ``pub``; True when it went through shared memory."""
        if self._provider is None or len(payload) > self.pool_bytes:
            pub.put(payload)
            return False
        shm = self._shm
        try:  # buffers no subscriber maps any more are collected; never waits for one
            buf = self._provider.alloc(len(payload), policy=shm.GarbageCollect())
            buf[:] = payload
        except Exception as e:
            self.error = f"{type(e).__name__}: {e}"
            pub.put(payload)
            return False
        pub.put(buf)
        return True


def run_router(
    listen: Sequence[str], config_file: str | None = None, log=print, ready=None
) -> None:
    """A Zenoh router in this process until SIGTERM/SIGINT (PyPI ships no zenohd binary)."""
    import signal
    import threading

    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    conf = zenoh_config(mode="router", listen=listen, config_file=config_file)
    session = zenoh.open(conf)
    where = list(listen) or json.loads(conf.get_json("listen/endpoints"))
    log(f"router: listening on {where}")
    if ready is not None:
        ready()
    try:
        stop.wait()
    finally:
        session.close()
        log("router: stopped")

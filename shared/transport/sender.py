"""The episode sender: every message of a source's episodes reaches the learner, exactly once.

Usage::

    sender = EpisodeSender(session, run="r1", source="actor-0", root="runs/r1/actors/actor-0")
    sender.report_abandoned(headers)      # episodes a crash cut short: reported incomplete
    e = sender.begin()                    # a new episode number (never reused)
    sender.send(e, TRANSITION, payload)   # on disk first, then put (VIEW, END likewise)
    sender.pump()                         # resend what waited RESEND_S without an ack
    sender.wait_for_acks(3, timeout=1.0)  # until 3 episodes were acknowledged in all
    sender.drain(5.0)                     # at the end: wait a moment for the last acks
    sender.close()

- Every transition, step view and episode end is appended to the outbox on disk before it is
  put (RELIABLE, congestion control BLOCK), and stays there until the learner acknowledges
  the episode; an episode without an ack after RESEND_S is sent again, and every unacked
  episode is sent again at once when a learner (re)appears (its liveliness token).
- After a crash, the episode that was cut short is reported as incomplete (the learner
  discards its transitions) and its number is never reused.
"""

from __future__ import annotations

import threading
import time
from pathlib import Path
from typing import Any

from shared.schema import keys
from shared.schema.messages import decode_ack, encode_episode_end
from shared.transport.outbox import END, TRANSITION, VIEW, Outbox
from shared.transport.session import reliable_publisher

RESEND_S = 20.0
"""Seconds an episode waits for its ack before it is sent again."""


class EpisodeSender:
    def __init__(
        self,
        session: Any,
        run: str,
        source: str,
        root: str | Path,
        keep_sent: bool = False,
        log=print,
    ) -> None:
        self.run, self.source, self.log = run, source, log
        self.box = Outbox(root, keep_sent)
        self._lock = threading.Lock()
        self._acked = threading.Condition(self._lock)
        self._last_send: dict[int, float] = {}
        self.learner_seen = threading.Event()
        """Set when a learner's liveliness token appears (cleared by ``pump``)."""
        self.stats = {"acked": 0, "resent": 0, "rejected_acks": 0}
        self._pubs = {
            TRANSITION: reliable_publisher(session, keys.transitions(run, source)),
            VIEW: reliable_publisher(session, keys.views(run, source)),
            END: reliable_publisher(session, keys.episodes(run, source)),
        }
        self._subs = [
            session.declare_subscriber(keys.acks(run, source), self._on_ack),
            session.liveliness().declare_subscriber(
                keys.alive(run, "learner", "*"), self._on_learner, history=True
            ),
        ]

    # ---------------------------------------------------------------- callbacks
    def _on_ack(self, sample: Any) -> None:
        try:
            a = decode_ack(sample.payload.to_bytes())
        except ValueError as e:
            with self._lock:
                self.stats["rejected_acks"] += 1
            self.log(f"{self.source}: ignored ack: {e}")
            return
        if a.actor_id == self.source:
            with self._lock:
                if self.box.ack(a.episode):
                    self.stats["acked"] += 1
                    self._acked.notify_all()
                self._last_send.pop(a.episode, None)  # bounded over a long run

    def _on_learner(self, sample: Any) -> None:
        if str(sample.kind).endswith("PUT"):
            self.learner_seen.set()

    # ---------------------------------------------------------------- episodes
    def report_abandoned(self, headers: Any) -> list[int]:
        """End every episode a crash cut short as incomplete (its records are kept); their
        numbers."""
        done = []
        for e, recs in self.box.abandoned():
            n = {k: sum(1 for kind, _ in recs if kind == k) for k in (TRANSITION, VIEW)}
            end = encode_episode_end(
                headers.next(), episode=e, transitions=n[TRANSITION], views=n[VIEW], complete=False
            )
            with self._lock:
                self.box.close_abandoned(e, end)
            self.log(f"{self.source}: episode {e} was cut short; reported as incomplete")
            done.append(e)
        return done

    def begin(self) -> int:
        with self._lock:
            return self.box.begin()

    def send(self, episode: int, kind: bytes, payload: bytes) -> None:
        """Keep ``payload`` in the outbox (an END is synced to disk), then put it."""
        with self._lock:
            self.box.append(episode, kind, payload, sync=kind == END)
        self._pubs[kind].put(payload)
        if kind == END:
            with self._lock:
                self._last_send[episode] = time.time()

    def pump(self) -> None:
        """Resend every unacknowledged episode at once if a learner (re)appeared, else those
        that waited RESEND_S (only their files are read: a full outbox is gigabytes)."""
        force = self.learner_seen.is_set()
        self.learner_seen.clear()
        now = time.time()
        with self._lock:
            due = None if force else [
                e for e, t in self._last_send.items() if now - t > RESEND_S
            ]  # fmt: skip
            if due == []:
                return
            todo = self.box.unacked(due)
            for e in set(due or ()) - {e for e, _ in todo}:
                self._last_send.pop(e, None)  # acknowledged meanwhile
        for e, recs in todo:
            for kind, payload in recs:
                self._pubs[kind].put(payload)
            with self._lock:
                if e in self._last_send or force:
                    self._last_send[e] = now
            self.stats["resent"] += 1

    def resend_all(self) -> None:
        """Send every unacknowledged episode now (at start-up)."""
        self.learner_seen.set()
        self.pump()

    def pending(self) -> int:
        return self.box.pending()

    def wait_for_acks(self, count: int, timeout: float) -> bool:
        """Wait (without polling) until this sender has had ``count`` acknowledgements in all;
        False if ``timeout`` s passed first."""
        with self._acked:
            return self._acked.wait_for(lambda: self.stats["acked"] >= count, timeout)

    def drain(self, timeout: float, stop: threading.Event | None = None) -> None:
        """Wait up to ``timeout`` s for the learner to acknowledge what is pending (resending
        as due); what stays unacknowledged stays on disk for the next start."""
        deadline = time.time() + timeout
        while self.box.pending() and time.time() < deadline and not (stop and stop.is_set()):
            self.pump()
            time.sleep(0.1)

    def close(self) -> None:
        for s in self._subs:
            s.undeclare()

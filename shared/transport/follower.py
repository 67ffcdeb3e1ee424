"""The weights follower: a source's copy of the learner's networks, kept at the newest version.

Usage::

    follower = WeightsFollower(session, run="r1", method="dextairity", stage="both",
                               arch=arch_of(nets, 32, 2), log=print)
    follower.ask_latest(timeout=1.0)      # the learner's current weights, if it is up
    version = follower.load_into(nets)    # loads a newer version if one arrived; its number
    follower.eps                          # each network's exploration rate, the learner's

It subscribes to the run's weights puts and keeps the newest decoded message (decoding,
validation and the checks happen in Zenoh's callback thread, loading in the caller's). A
message for another method or stage is ignored and counted; weights of another architecture
(width, blocks, image sizes) are refused at the first such message: ``load_into`` raises
``ArchitectureMismatch`` naming both, so a misconfigured source stops with a clear message
instead of failing to load tensors.
"""

from __future__ import annotations

import threading
from typing import Any

from shared.learning.learner import load_weights
from shared.learning.schedule import exploration
from shared.schema import keys
from shared.schema.messages import decode_weights, weights_arch
from shared.validation import ConfigError


class ArchitectureMismatch(ConfigError):
    """The learner's networks are not the shape this source was started with."""


class WeightsFollower:
    def __init__(
        self, session: Any, run: str, method: str, stage: str, arch: dict, log=print
    ) -> None:
        self.run, self.method, self.stage, self.arch = run, method, stage, arch
        self.log = log
        self._lock = threading.Lock()
        self._msg = None
        self._mismatch: str | None = None
        self.version = -1
        """The version loaded last (-1: none yet)."""
        self.episodes = 0
        """The learner's position on the exploration schedule at that version."""
        self.eps: dict[str, float] = exploration(0)
        """The exploration rates that version came with (before any: every network's 1)."""
        self.ignored = 0
        self._sub = session.declare_subscriber(keys.weights(run), self._on_sample)
        self._session = session

    def _on_sample(self, sample: Any) -> None:
        self.offer(sample.payload.to_bytes())

    def offer(self, payload: bytes) -> None:
        """A weights message as it arrived (from a put or a query's reply)."""
        try:
            m = decode_weights(payload)
        except ValueError as e:
            self.ignored += 1
            self.log(f"weights: ignored: {e}")
            return
        if (m.method, m.stage) != (self.method, self.stage):
            self.ignored += 1
            self.log(
                f"weights: ignored version {m.version} for {m.method}/{m.stage} (this source "
                f"runs {self.method}/{self.stage})"
            )
            return
        theirs = weights_arch(m)
        mine = {**self.arch, "images": dict(sorted(self.arch["images"].items()))}
        if theirs != mine:
            with self._lock:
                self._mismatch = (
                    f"the learner's networks are width {theirs['width']}, blocks "
                    f"{theirs['blocks']}, images {theirs['images']}; this source's are width "
                    f"{mine['width']}, blocks {mine['blocks']}, images {mine['images']}: start "
                    f"it with --width {theirs['width']} --blocks {theirs['blocks']}"
                )
            return
        with self._lock:
            if self._msg is None or m.version > self._msg.version:
                self._msg = m

    def ask_latest(self, timeout: float = 1.0) -> bool:
        """Query the learner's latest weights once; False when no learner answered."""
        got = False
        try:
            for reply in self._session.get(keys.weights_latest(self.run), timeout=timeout):
                if reply.ok is not None:
                    self.offer(reply.ok.payload.to_bytes())
                    got = True
        except Exception as e:  # no learner yet: go on without its weights
            self.log(f"weights: none yet ({e})")
        return got

    def has_weights(self) -> bool:
        """A version has arrived (loaded or not yet)."""
        with self._lock:
            return self._msg is not None

    def load_into(self, nets: dict) -> int:
        """Load the newest version into ``nets`` if it is newer than the last loaded; the
        version now loaded. Raises ArchitectureMismatch when the learner's networks differ."""
        with self._lock:
            if self._mismatch is not None:
                raise ArchitectureMismatch(self._mismatch)
            m = self._msg
        if m is not None and m.version != self.version:
            load_weights(nets, dict(m.nets))
            self.version, self.episodes = int(m.version), int(m.episodes)
            self.eps = exploration(self.episodes) | dict(m.eps)
        return self.version

    def close(self) -> None:
        self._sub.undeclare()

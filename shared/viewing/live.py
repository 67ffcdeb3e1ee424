"""Streaming to Rerun while a run goes on, without slowing or stalling it.

Usage::

    target = parse_target(["connect", "rerun+http://127.0.0.1:9876/proxy"])  # or spawn, save F
    live = LiveRerun(target, run="r1", sources=["actor-0"])
    live.view("actor-0", view_payload)           # StepView bytes, as sent to the learner
    live.episode("actor-0", end_payload, stored=3)
    live.metrics(metrics_payload)
    live.close()

The caller only puts payloads on a bounded queue (never blocks: when it is full the item is
dropped and counted); a worker thread decodes and logs them. Views are rate-limited per
source (``max_view_hz`` on average, bursts of ``burst``); images go as the JPEG they were
recorded as. Every process of a run logs to the recording id ``run``, so a viewer merges them
(``rerun a.rrd b.rrd`` too).
"""

from __future__ import annotations

import queue
import threading
import time

import rerun as rr

from shared.schema.messages import decode_episode_end, decode_metrics, decode_view
from shared.viewing.rerun_log import APP, RunLogger, blueprint
from shared.viewing.target import DEFAULT_VIEWER, RerunTarget, check_display, parse_target

__all__ = ["DEFAULT_VIEWER", "LiveRerun", "RerunTarget", "check_display", "parse_target"]


class LiveRerun:
    def __init__(
        self,
        target: RerunTarget,
        run: str,
        sources: list[str] | None = None,
        max_queue: int = 256,
        max_view_hz: float = 5.0,
        burst: int = 32,
        log=print,
        training: bool = True,
        bags: bool = False,
    ) -> None:
        self.rec = rr.RecordingStream(APP, recording_id=run)
        self.sources = list(sources or [])
        self._training, self._bags = training, bags
        target.attach(self.rec, blueprint(self.sources, training=training, bags=bags))
        self.logger = RunLogger(self.rec)
        self._q: queue.Queue = queue.Queue(max_queue)
        self._rate, self._burst = max_view_hz, float(burst)
        self._tokens: dict[str, tuple[float, float]] = {}
        self.dropped = 0
        self.logged = 0
        self.errors = 0
        self._log = log
        self._thread = threading.Thread(target=self._work, name="rerun-log", daemon=True)
        self._thread.start()

    # ---------------------------------------------------------------- callers' side
    def _put(self, item: tuple) -> bool:
        try:
            self._q.put_nowait(item)
            return True
        except queue.Full:
            self.dropped += 1
            return False

    def view(self, source: str, payload: bytes, stored: int | None = None) -> bool:
        """Queue a view: per source at most ``max_view_hz`` on average, in bursts of up to
        ``burst`` (a step's views come together); 0 Hz: no limit."""
        if self._rate > 0:
            now = time.monotonic()
            tokens, then = self._tokens.get(source, (self._burst, now))
            tokens = min(self._burst, tokens + (now - then) * self._rate)
            if tokens < 1.0:
                self._tokens[source] = (tokens, now)
                self.dropped += 1
                return False
            self._tokens[source] = (tokens - 1.0, now)
        return self._put(("view", source, payload, stored))

    def episode(self, source: str, payload: bytes, stored: int | None = None, version=-1) -> bool:
        return self._put(("episode", source, payload, stored, version))

    def metrics(self, payload: bytes) -> bool:
        return self._put(("metrics", payload))

    def set_sources(self, sources: list[str]) -> None:
        """A new layout when the set of sources changes (e.g. an actor joined)."""
        if sorted(sources) != sorted(self.sources):
            self.sources = sorted(sources)
            self._put(("blueprint", list(self.sources)))

    def close(self, timeout: float = 5.0) -> None:
        """Log what is queued (for at most ``timeout`` s), flush and disconnect."""
        deadline = time.monotonic() + timeout
        while True:
            try:
                self._q.put(None, timeout=max(0.01, deadline - time.monotonic()))
                break
            except queue.Full:
                if time.monotonic() > deadline:
                    break
        self._thread.join(max(0.0, deadline - time.monotonic()))
        try:
            # Bounded: rerun's flush waits forever for a viewer that is not there (seen with
            # rerun-sdk 0.41: a connect target nobody listens on, after views were logged).
            self.rec.flush(timeout_sec=max(0.5, deadline - time.monotonic()))
        except Exception:  # a viewer that went away, or the wait ran out
            pass
        self.rec.disconnect()

    # ---------------------------------------------------------------- worker
    def _work(self) -> None:
        while True:
            item = self._q.get()
            if item is None:
                return
            try:
                kind = item[0]
                if kind == "view":
                    self.logger.view(item[1], decode_view(item[2]), item[3])
                elif kind == "episode":
                    self.logger.episode(item[1], decode_episode_end(item[2]), item[3], item[4])
                elif kind == "metrics":
                    self.logger.metrics(decode_metrics(item[1]))
                elif kind == "blueprint":
                    self.rec.send_blueprint(
                        blueprint(item[1], training=self._training, bags=self._bags)
                    )
                self.logged += 1
            except Exception as e:  # never let the viewer take the run down
                self.errors += 1
                if self.errors <= 3:
                    self._log(f"rerun: could not log {item[0]}: {e}")

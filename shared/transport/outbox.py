"""The actor's outbox: every episode on disk until the learner acknowledges it.

Usage::

    box = Outbox("runs/r1/actors/actor-0")
    e = box.begin()                          # a new episode number, never reused after a crash
    box.append(e, TRANSITION, payload)       # as each transition is sent (VIEW: a step view)
    box.append(e, END, payload, sync=True)   # the episode end
    box.unacked()                            # [(episode, [(kind, payload), ...]), ...] to resend
    box.ack(e)                               # the learner has it: forget it
    box.abandoned()                          # episodes cut short by a crash (no end record)

One file per episode, ``<episode>.log``: records of 1 kind byte, a 4-byte little-endian length
and the payload, appended and flushed as they are made. ``state.json`` holds the next episode
number, written before an episode starts.
"""

from __future__ import annotations

import json
import os
import struct
from pathlib import Path

TRANSITION = b"T"
VIEW = b"V"
END = b"E"
_HEAD = struct.Struct("<cI")
Record = tuple[bytes, bytes]
"""(kind, payload)."""


class Outbox:
    def __init__(self, root: str | os.PathLike[str], keep_sent: bool = False) -> None:
        self.root = Path(root)
        self.keep_sent = keep_sent
        """Move acknowledged episodes to ``sent/`` instead of deleting them (for audits)."""
        (self.root / "outbox").mkdir(parents=True, exist_ok=True)
        self._state = self.root / "state.json"
        self._files: dict[int, object] = {}

    def _path(self, episode: int) -> Path:
        return self.root / "outbox" / f"{episode:06d}.log"

    def next_episode(self) -> int:
        if self._state.exists():
            return int(json.loads(self._state.read_text())["next_episode"])
        return 0

    def begin(self) -> int:
        e = self.next_episode()
        tmp = self._state.with_suffix(".tmp")
        tmp.write_text(json.dumps({"next_episode": e + 1}))
        os.replace(tmp, self._state)
        return e

    def append(self, episode: int, kind: bytes, payload: bytes, sync: bool = False) -> None:
        f = self._files.get(episode)
        if f is None:
            f = self._files[episode] = self._path(episode).open("ab")
        f.write(_HEAD.pack(kind, len(payload)) + payload)
        f.flush()
        if sync:
            os.fsync(f.fileno())
        if kind == END:
            f.close()
            del self._files[episode]

    @staticmethod
    def _read(path: Path) -> list[tuple[bytes, bytes]]:
        data, out, i = path.read_bytes(), [], 0
        while i + _HEAD.size <= len(data):
            kind, n = _HEAD.unpack_from(data, i)
            if i + _HEAD.size + n > len(data):
                break  # a record cut by a crash
            out.append((kind, data[i + _HEAD.size : i + _HEAD.size + n]))
            i += _HEAD.size + n
        return out

    def _episodes(self, only: set[int] | None = None) -> list[tuple[int, list[Record]]]:
        out = []
        for p in sorted((self.root / "outbox").glob("*.log")):
            e = int(p.stem)
            if e not in self._files and (only is None or e in only):
                try:
                    out.append((e, self._read(p)))
                except FileNotFoundError:  # acknowledged meanwhile
                    pass
        return out

    def unacked(self, only=None) -> list[tuple[int, list[tuple[bytes, bytes]]]]:
        """Finished episodes the learner has not acknowledged, oldest first (``only``: of
        these episode numbers; the others' files are not read)."""
        pick = None if only is None else set(only)
        return [(e, recs) for e, recs in self._episodes(pick) if recs and recs[-1][0] == END]

    def abandoned(self) -> list[tuple[int, list[tuple[bytes, bytes]]]]:
        """Episodes without an end record (the actor stopped in the middle)."""
        return [(e, recs) for e, recs in self._episodes() if not recs or recs[-1][0] != END]

    def close_abandoned(self, episode: int, end_payload: bytes) -> int:
        """End an abandoned episode: keep its complete records (a crash may have cut the last
        one in the middle), then the end record. Returns the records kept."""
        p = self._path(episode)
        recs = self._read(p) if p.exists() else []
        tmp = p.with_suffix(".tmp")
        with tmp.open("wb") as f:
            for kind, payload in [*recs, (END, end_payload)]:
                f.write(_HEAD.pack(kind, len(payload)) + payload)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, p)
        return len(recs)

    def ack(self, episode: int) -> bool:
        p = self._path(episode)
        if episode in self._files or not p.exists():
            return False
        if self.keep_sent:
            (self.root / "sent").mkdir(exist_ok=True)
            os.replace(p, self.root / "sent" / p.name)
        else:
            p.unlink()
        return True

    def sent(self) -> list[tuple[int, list[tuple[bytes, bytes]]]]:
        """Acknowledged episodes kept with ``keep_sent``."""
        return [(int(p.stem), self._read(p)) for p in sorted((self.root / "sent").glob("*.log"))]

    def pending(self) -> int:
        return len(list((self.root / "outbox").glob("*.log")))

    def size_bytes(self) -> int:
        """What the outbox holds on disk, bytes."""
        total = 0
        for p in (self.root / "outbox").glob("*.log"):
            try:
                total += p.stat().st_size
            except FileNotFoundError:  # acknowledged meanwhile
                pass
        return total

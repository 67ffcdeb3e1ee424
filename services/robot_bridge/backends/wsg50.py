"""The left gripper: a Schunk WSG50 driven over its TCP text protocol (GCL), one command per
line (``ACK``/``FIN``/``ERR`` answers; ``services.robot_bridge.simulated.wsg50`` simulates it).

Usage::

    g = WSG50Gripper.from_spec("left", cell.grippers["left"], force=40.0)
    g.close()            # GRIP(force[, part_width, speed]); returns when it holds or is shut
    g.open()             # RELEASE(pullback, speed) if it holds, then MOVE(open_width, speed)
    g.stop()             # FASTSTOP(); the next command acknowledges it (FSACK()) first
    g.home(); g.move(30.0)
    g.state()            # WSG50State: readable while disconnected (the last known values)
    g.disconnect()       # BYE(): leaves without the fast stop a dropped connection causes

It connects on the first command (and again after a lost connection), acknowledges the fast
stop that a disconnect leaves the gripper in (``FSACK()``), and reads the width and grip
state after every motion. Failures are the bridge's typed errors (``devices``):
NotConnected (nothing listens, or the connection was lost during a command), DeviceTimeout
(no answer within ``timeout``, or no FIN within ``motion_timeout``: the connection is dropped
so late answers cannot be mistaken for the next command's; the drop puts the gripper into
fast stop, which the next command acknowledges), WSG50Error (the gripper answered ERR: the
command, the code and what it means) and WSG50ProtocolError (an answer that is not GCL).
A grip that closes on nothing (GRIPSTATE 2, no part found) is not an error: the fingers are
shut; ``state().grip_state`` and ``holding`` tell.

One connection, one reader thread: answers go to the waiting command by name, so ``stop()``
from another thread ends a blocking ``close()`` (which then raises WSG50Error, code 19).
"""

from __future__ import annotations

import contextlib
import math
import re
import socket
import threading
import time
from dataclasses import dataclass

from services.robot_bridge.cell_file import GripperSpec
from services.robot_bridge.devices import DeviceError, DeviceTimeout, Gripper, NotConnected
from shared.validation import ConfigError

WIDTH_MAX = 110.0
"""The WSG50's stroke, mm."""

GRIP_STATES = ("idle", "grasping", "no part found", "part lost", "holding", "releasing",
               "positioning", "error")  # fmt: skip
"""GRIPSTATE values 0-7."""
IDLE, GRASPING, NO_PART_FOUND, PART_LOST, HOLDING, RELEASING, POSITIONING, ERROR = range(8)

STATUS = (
    ("E_SUCCESS", "no error"),
    ("E_NOT_AVAILABLE", "device, service or data not available"),
    ("E_NO_SENSOR", "no sensor connected"),
    ("E_NOT_INITIALIZED", "not initialized: HOME() first"),
    ("E_ALREADY_RUNNING", "another motion is running"),
    ("E_FEATURE_NOT_SUPPORTED", "feature not supported"),
    ("E_INCONSISTENT_DATA", "dependent parameters mismatch"),
    ("E_TIMEOUT", "timeout"),
    ("E_READ_ERROR", "read error"),
    ("E_WRITE_ERROR", "write error"),
    ("E_INSUFFICIENT_RESOURCES", "no memory available"),
    ("E_CHECKSUM_ERROR", "checksum error"),
    ("E_NO_PARAM_EXPECTED", "no parameters expected"),
    ("E_NOT_ENOUGH_PARAMS", "not enough parameters"),
    ("E_CMD_UNKNOWN", "unknown command"),
    ("E_CMD_FORMAT_ERROR", "command format error"),
    ("E_ACCESS_DENIED", "access denied (in fast stop, or not allowed in this grip state)"),
    ("E_ALREADY_OPEN", "interface already open"),
    ("E_CMD_FAILED", "command failed (GRIP: no part found)"),
    ("E_CMD_ABORTED", "aborted (a STOP or FASTSTOP)"),
    ("E_INVALID_HANDLE", "invalid handle"),
    ("E_NOT_FOUND", "not found"),
    ("E_NOT_OPEN", "not open"),
    ("E_IO_ERROR", "I/O error"),
    ("E_INVALID_PARAMETER", "invalid parameter"),
    ("E_INDEX_OUT_OF_BOUNDS", "index out of bounds"),
    ("E_CMD_PENDING", "command pending"),
    ("E_OVERRUN", "data overrun"),
    ("E_RANGE_ERROR", "a value out of range (width 0-110 mm, speed 5-420 mm/s, force 5-80 N)"),
    ("E_AXIS_BLOCKED", "axis blocked"),
    ("E_FILE_EXISTS", "file exists"),
)
"""The WSG status codes by number (the ``NN`` of ``ERR <CMD> NN``): name, meaning."""

_ERR = re.compile(r"^ERR\s+(\S+)\s+(\d+)\s*:?\s*(.*)$")
_GCL = re.compile(r"^(?:(?:ACK|FIN|ERR)\s+\S+(?:\s.*)?|@?[A-Z_][A-Z0-9_]*=.*)$")
"""What a GCL answer looks like; anything else is a protocol error."""


class WSG50Error(DeviceError):
    """The WSG50 answered ERR: ``command`` (what was sent), ``code`` (the WSG status code),
    ``answer`` (the line)."""

    def __init__(self, message: str, command: str, code: int, answer: str) -> None:
        super().__init__(message)
        self.command, self.code, self.answer = command, code, answer


class WSG50ProtocolError(DeviceError):
    """An answer that is not the GCL text protocol (the connection is dropped)."""


@dataclass(frozen=True)
class WSG50State:
    """The gripper's last known state (``connected`` says whether it is live)."""

    name: str
    connected: bool
    width: float | None
    """Finger opening, mm (None before the first answer)."""
    grip_state: int | None
    """GRIPSTATE 0-7 (``GRIP_STATES``; None before the first answer)."""
    received: float
    """This host's monotonic time of the last answer (0.0: none yet)."""
    fast_stop: bool
    """Whether the gripper may be in fast stop as far as this client knows (before the first
    connection, after a lost one, after stop()): the next command acknowledges it first."""

    @property
    def holding(self) -> bool:
        return self.grip_state == HOLDING


class _Waiter:
    """One command waiting for its answers: ``ACK``/``FIN``/``ERR <name>`` for a motion or an
    immediate command, ``<name>=`` or ``ERR <name>`` for a query."""

    def __init__(self, name: str, kind: str) -> None:
        self.name, self.kind = name, kind
        self.acked = False
        self.answer: str | None = None
        """The final line (FIN, ERR, NAME=value, or ACK for an immediate command)."""
        self.failure: DeviceError | None = None

    def take(self, line: str) -> bool:
        words = line.split()
        head, tag = (words + ["", ""])[:2]
        if head == "ERR" and tag == self.name:
            self.answer = line
        elif self.kind == "query":
            if not line.removeprefix("@").startswith(f"{self.name}="):
                return False
            self.answer = line.removeprefix("@")
        elif head == "ACK" and tag == self.name and not self.acked:
            self.acked = True
            if self.kind == "immediate":
                self.answer = line
        elif head == "FIN" and tag == self.name and self.kind == "motion" and self.acked:
            self.answer = line
        else:
            return False
        return True

    @property
    def done(self) -> bool:
        return self.answer is not None or self.failure is not None


class _Link:
    """One TCP connection: a reader thread splits the answers into lines and hands each to
    the first waiting command that takes it; a lost connection fails every waiter.

    Closing is orderly: this side shuts its half and the reader waits (at most ``linger`` s)
    for the gripper to close its own, so the gripper has seen the disconnect (and gone into
    fast stop) before a new connection acknowledges that fast stop; ``closed`` is set then.
    """

    POLL = 0.1
    """The reader's recv timeout, s (how often it checks the linger deadline)."""

    def __init__(self, sock: socket.socket, label: str, on_line, linger: float) -> None:
        self.sock, self.label, self.on_line, self.linger = sock, label, on_line, linger
        self.cond = threading.Condition()
        self.send_lock = threading.Lock()
        self.waiters: list[_Waiter] = []
        self.error: DeviceError | None = None
        self.closed = threading.Event()
        self._linger_until: float | None = None
        sock.settimeout(self.POLL)
        self.thread = threading.Thread(target=self._read, daemon=True, name=f"wsg50-{label}")
        self.thread.start()

    @property
    def alive(self) -> bool:
        return self.error is None

    def _read(self) -> None:
        buf = b""
        try:
            while True:
                try:
                    chunk = self.sock.recv(4096)
                except TimeoutError:
                    if self._linger_until is not None and time.monotonic() > self._linger_until:
                        return
                    continue
                except OSError as e:
                    self.fail(NotConnected(f"{self.label}: connection lost ({e})"))
                    return
                if not chunk:
                    self.fail(NotConnected(f"{self.label}: the gripper closed the connection"))
                    return
                if self.error is not None:
                    continue  # closing: drain until the gripper closes its side
                buf += chunk
                while b"\n" in buf:
                    raw, buf = buf.split(b"\n", 1)
                    line = raw.decode("ascii", errors="replace").strip()
                    if line and self.error is None:
                        self._dispatch(line)
        finally:
            with contextlib.suppress(OSError):
                self.sock.close()
            self.closed.set()

    def _dispatch(self, line: str) -> None:
        if not _GCL.match(line):
            self.fail(WSG50ProtocolError(f"{self.label}: unexpected answer {line!r}: expected "
                                         "'ACK <CMD>', 'FIN <CMD>', 'ERR <CMD> <code>' or "
                                         "'<NAME>=<value>' (the GCL text protocol)"))  # fmt: skip
            return
        self.on_line(line)
        with self.cond:
            for w in self.waiters:
                if not w.done and w.take(line):
                    break
            self.cond.notify_all()

    def fail(self, error: DeviceError) -> None:
        """Close the connection (orderly, see the class); every waiting command fails with
        ``error``."""
        with self.cond:
            first = self.error is None
            if first:
                self.error = error
            for w in self.waiters:
                if not w.done:
                    w.failure = self.error
            self.cond.notify_all()
        if first:
            self._linger_until = time.monotonic() + self.linger
            with contextlib.suppress(OSError):
                self.sock.shutdown(socket.SHUT_WR)

    def add(self, waiter: _Waiter) -> None:
        with self.cond:
            self.waiters.append(waiter)

    def remove(self, waiter: _Waiter) -> None:
        with self.cond:
            if waiter in self.waiters:
                self.waiters.remove(waiter)

    def send(self, text: str) -> None:
        if self.error is not None:
            raise self.error
        with self.send_lock:
            try:
                self.sock.sendall(text.encode("ascii") + b"\n")
            except OSError as e:
                self.fail(NotConnected(f"{self.label}: sending {text} failed ({e})"))
                raise self.error from None  # type: ignore[misc]

    def wait(self, waiter: _Waiter, until, deadline: float) -> bool:
        """Wait until ``until(waiter)``; False when ``deadline`` (monotonic) passes first."""
        with self.cond:
            while not until(waiter):
                if waiter.failure is not None:
                    raise waiter.failure
                if self.error is not None:
                    raise self.error
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self.cond.wait(left)
        if waiter.failure is not None and waiter.answer is None:
            raise waiter.failure
        return True


def _check(field: str, value, lo: float, hi: float, unit: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ConfigError(f"WSG50Gripper {field} = {value!r}: expected a number in {lo:g}-{hi:g}"
                          f" {unit}")  # fmt: skip
    if not lo <= value <= hi:
        raise ConfigError(f"WSG50Gripper {field} = {value!r}: expected {lo:g}-{hi:g} {unit}")
    return float(value)


def _num(x: float) -> str:
    return f"{x:.1f}"


class WSG50Gripper(Gripper):
    """A WSG50 on ``host``:``port``. ``force`` (N) is the grip force of ``close()``;
    ``part_width`` (mm) an optional nominal width for GRIP (None: grip whatever is between
    the fingers); ``speed`` (mm/s) of every motion; ``open_width`` (mm) what ``open()`` opens
    to; ``pullback`` (mm) the RELEASE travel; ``timeout`` (s) for connecting and for every
    answer but a FIN, ``motion_timeout`` (s) for a motion's FIN after its ACK."""

    def __init__(
        self,
        name: str,
        host: str,
        port: int = 1000,
        *,
        force: float = 40.0,
        part_width: float | None = None,
        speed: float = 200.0,
        open_width: float = WIDTH_MAX,
        pullback: float = 10.0,
        timeout: float = 1.0,
        motion_timeout: float = 5.0,
    ) -> None:
        if not isinstance(host, str) or not host:
            raise ConfigError(f"WSG50Gripper {name} host = {host!r}: expected the gripper's "
                              "address")  # fmt: skip
        if isinstance(port, bool) or not isinstance(port, int) or not 1 <= port <= 65535:
            raise ConfigError(f"WSG50Gripper {name} port = {port!r}: expected 1-65535")
        self.name, self.host, self.port = name, host, port
        self.force = _check("force", force, 5.0, 80.0, "N")
        self.part_width = (None if part_width is None
                           else _check("part_width", part_width, 0.0, WIDTH_MAX, "mm"))  # fmt: skip
        self.speed = _check("speed", speed, 5.0, 420.0, "mm/s")
        self.open_width = _check("open_width", open_width, 0.0, WIDTH_MAX, "mm")
        self.pullback = _check("pullback", pullback, 0.0, WIDTH_MAX, "mm")
        self.timeout = _check("timeout", timeout, 1e-3, 60.0, "s")
        self.motion_timeout = _check("motion_timeout", motion_timeout, 1e-3, 600.0, "s")
        self._label = f"gripper {name} (WSG50 at {host}:{port})"
        self._link: _Link | None = None
        self._conn_lock = threading.Lock()
        self._motion_lock = threading.Lock()
        self._state_lock = threading.Lock()
        self._width: float | None = None
        self._grip_state: int | None = None
        self._received = 0.0
        self._fast_stop = True
        """A fresh connection may find the gripper in fast stop: acknowledge it first."""

    @classmethod
    def from_spec(cls, name: str, spec: GripperSpec, **kw) -> WSG50Gripper:
        """From the cell file's ``[grippers.NAME]`` (host, port); ``kw``: the other options."""
        if spec.kind != "wsg50":
            raise ConfigError(f"grippers.{name}.kind = {spec.kind!r}: expected 'wsg50' for a "
                              "WSG50Gripper")  # fmt: skip
        return cls(name, spec.host, spec.port, **kw)

    # ------------------------------------------------------------------ state
    def state(self) -> WSG50State:
        """The last known state; never raises."""
        with self._state_lock:
            return WSG50State(self.name, self.connected, self._width, self._grip_state,
                              self._received, self._fast_stop)  # fmt: skip

    @property
    def connected(self) -> bool:
        link = self._link
        return link is not None and link.alive

    @property
    def width(self) -> float | None:
        """The last known finger opening, mm."""
        return self.state().width

    @property
    def holding(self) -> bool:
        """Whether it last reported holding a part (GRIPSTATE 4)."""
        return self.state().holding

    def _on_line(self, line: str) -> None:
        text = line.removeprefix("@")
        key, _, value = text.partition("=")
        with self._state_lock:
            self._received = time.monotonic()
            try:
                if key == "POS":
                    self._width = float(value)
                elif key == "GRIPSTATE":
                    self._grip_state = int(value)
            except ValueError:
                pass  # the query that asked for it reports the bad value

    # ------------------------------------------------------------------ connection
    def _connect(self) -> _Link:
        """The live connection, opened if there is none (no FSACK here)."""
        with self._conn_lock:
            if self._link is not None and self._link.alive:
                return self._link
            if self._link is not None:  # let the gripper see the old one go first
                self._link.closed.wait(self._link.linger + 2 * _Link.POLL)
            try:
                sock = socket.create_connection((self.host, self.port), timeout=self.timeout)
            except TimeoutError:
                why = f"no connection within {self.timeout} s"
                raise NotConnected(f"{self._label}: {why}: expected the gripper's text "
                                   "interface (GCL) listening there") from None  # fmt: skip
            except OSError as e:
                why = f"cannot connect ({e.strerror or e})"
                raise NotConnected(f"{self._label}: {why}: expected the gripper's text "
                                   "interface (GCL) listening there") from None  # fmt: skip
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            self._link = _Link(sock, self._label, self._on_line, linger=self.timeout)
            self._fast_stop = True  # a connection of ours was lost, or this is the first
            return self._link

    def _ready(self) -> _Link:
        """The connection, with any fast stop acknowledged (FSACK())."""
        link = self._connect()
        if self._fast_stop:
            answer = self._request(link, "FSACK()", "FSACK", "immediate")
            if answer.startswith("ERR"):
                raise self._refused("FSACK()", answer)
            self._fast_stop = False
        return link

    def _drop(self, link: _Link, error: DeviceError) -> None:
        link.fail(error)

    def disconnect(self) -> None:
        """Say BYE() (no fast stop on the gripper) and close the connection."""
        link = self._link
        if link is None or not link.alive:
            return
        with contextlib.suppress(DeviceError):
            self._request(link, "BYE()", "BYE", "immediate")
        link.fail(NotConnected(f"{self._label}: disconnected (BYE)"))

    def __enter__(self) -> WSG50Gripper:
        return self

    def __exit__(self, *exc) -> None:
        self.disconnect()

    # ------------------------------------------------------------------ requests
    def _request(self, link: _Link, text: str, name: str, kind: str) -> str:
        """Send ``text`` and wait for its answer; returns the final line (ERR included)."""
        w = _Waiter(name, kind)
        link.add(w)
        try:
            link.send(text)
            deadline = time.monotonic() + self.timeout
            if not link.wait(w, lambda w: w.done or w.acked, deadline):
                expected = f"'{name}=<value>'" if kind == "query" else f"'ACK {name}'"
                raise self._timeout(link, text, expected, self.timeout)
            if not w.done:
                if not link.wait(w, lambda w: w.done, time.monotonic() + self.motion_timeout):
                    raise self._timeout(link, text, f"'FIN {name}'", self.motion_timeout)
        except NotConnected as e:  # the connection's error, shared: name this command
            raise NotConnected(f"{e} (during {text}: it may not have been done)") from None
        except WSG50ProtocolError as e:
            raise WSG50ProtocolError(f"{e} (waiting for the answer to {text})") from None
        finally:
            link.remove(w)
        assert w.answer is not None
        return w.answer

    def _timeout(self, link: _Link, text: str, expected: str, limit: float) -> DeviceTimeout:
        err = DeviceTimeout(f"{self._label}: no {expected} to {text} within {limit} s; the "
                            "connection is dropped (the gripper goes into fast stop) and the "
                            "next command reconnects")  # fmt: skip
        self._drop(link, NotConnected(f"{self._label}: dropped after no answer to {text}"))
        return err

    def _refused(self, text: str, answer: str) -> WSG50Error:
        m = _ERR.match(answer)
        code = int(m.group(2)) if m else -1
        what, meaning = STATUS[code] if 0 <= code < len(STATUS) else ("?", "unknown code")
        detail = f"; the gripper says {m.group(3)!r}" if m and m.group(3) else ""
        return WSG50Error(f"{self._label}: {text} refused: {answer!r} ({what}: {meaning}"
                          f"{detail})", text, code, answer)  # fmt: skip

    def _query(self, link: _Link, name: str) -> float:
        answer = self._request(link, f"{name}?", name, "query")
        if answer.startswith("ERR"):
            raise self._refused(f"{name}?", answer)
        value = answer.partition("=")[2]
        try:
            return float(value)
        except ValueError:
            raise WSG50ProtocolError(f"{self._label}: {name}? answered {answer!r}: expected "
                                     f"{name}=<number>") from None  # fmt: skip

    def _refresh(self, link: _Link) -> tuple[float, int]:
        """Read the width and grip state (kept as the last known)."""
        width = self._query(link, "POS")
        state = int(self._query(link, "GRIPSTATE"))
        if not 0 <= state < len(GRIP_STATES):
            raise WSG50ProtocolError(f"{self._label}: GRIPSTATE={state}: expected 0-7")
        return width, state

    def _motion(self, link: _Link, text: str, name: str) -> str:
        answer = self._request(link, text, name, "motion")
        if _code(answer) == 19:
            self._fast_stop = True  # a stop ended it, maybe a FASTSTOP: acknowledge next time
        return answer

    def refresh(self) -> WSG50State:
        """Connect if need be and read the width and grip state (POS?, GRIPSTATE?): moves
        nothing and acknowledges no fast stop (``dextairity bridge check``)."""
        self._refresh(self._connect())
        return self.state()

    # ------------------------------------------------------------------ the Gripper
    def close(self) -> None:
        """GRIP with the configured force (and part width, speed); blocks until it holds a
        part or is shut on nothing (both return; ``holding`` tells which)."""
        with self._motion_lock:
            link = self._ready()
            args = [self.force] if self.part_width is None else [self.force, self.part_width,
                                                                 self.speed]  # fmt: skip
            text = f"GRIP({', '.join(_num(a) for a in args)})"
            answer = self._motion(link, text, "GRIP")
            _, state = self._refresh(link)
            if answer.startswith("ERR") and not (state == NO_PART_FOUND and
                                                 _code(answer) == 18):  # fmt: skip
                raise self._refused(text, answer)

    def open(self) -> None:
        """RELEASE the part (if it holds or tried to), then MOVE to ``open_width``."""
        with self._motion_lock:
            link = self._ready()
            width, state = self._refresh(link)
            if state in (HOLDING, NO_PART_FOUND, PART_LOST):
                text = f"RELEASE({_num(self.pullback)}, {_num(self.speed)})"
                answer = self._motion(link, text, "RELEASE")
                if answer.startswith("ERR"):
                    raise self._refused(text, answer)
                width, state = self._refresh(link)
            if abs(width - self.open_width) > 0.5:
                self._move(link, self.open_width, self.speed)

    def stop(self) -> None:
        """FASTSTOP() now (also while another thread waits in close() or open()); the next
        command acknowledges the fast stop first."""
        try:
            link = self._connect()
        except NotConnected as e:
            raise NotConnected(f"{e} (a WSG50 that lost its client is in fast stop by "
                               "default)") from None  # fmt: skip
        self._fast_stop = True
        answer = self._request(link, "FASTSTOP()", "FASTSTOP", "immediate")
        if answer.startswith("ERR"):
            raise self._refused("FASTSTOP()", answer)

    def home(self) -> None:
        """HOME(): reference the fingers (they end fully open)."""
        with self._motion_lock:
            link = self._ready()
            answer = self._motion(link, "HOME()", "HOME")
            self._refresh(link)
            if answer.startswith("ERR"):
                raise self._refused("HOME()", answer)

    def move(self, width: float, speed: float | None = None) -> None:
        """MOVE(width, speed) (not for gripping: the gripper refuses it while holding). The
        values go as given: the gripper checks them (ERR ... 28 out of range)."""
        for field, v in (("width", width), ("speed", speed)):
            if v is not None and (isinstance(v, bool) or not isinstance(v, int | float)
                                  or not math.isfinite(v)):  # fmt: skip
                raise ConfigError(f"{self._label}: move {field} = {v!r}: expected a number")
        with self._motion_lock:
            self._move(self._ready(), width, self.speed if speed is None else speed)

    def _move(self, link: _Link, width: float, speed: float) -> None:
        text = f"MOVE({_num(width)}, {_num(speed)})"
        answer = self._motion(link, text, "MOVE")
        self._refresh(link)
        if answer.startswith("ERR"):
            raise self._refused(text, answer)


def _code(answer: str) -> int:
    m = _ERR.match(answer)
    return int(m.group(2)) if m else -1

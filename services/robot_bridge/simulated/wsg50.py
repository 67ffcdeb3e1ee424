"""A simulated Schunk WSG50 that speaks the gripper's TCP text protocol (GCL), so the WSG50
backend (``services.robot_bridge.backends.wsg50``) and the bridge can be tested over real
sockets without the gripper.

Usage::

    sim = SimWSG50(port=0, part_width=40.0).start()    # port 0: an ephemeral port (tests)
    host, port = sim.address
    ...                                                # a client connects, HOME(), GRIP(40) ...
    sim.width, sim.grip_state, sim.fast_stop, sim.log  # what the gripper does and was told
    sim.part_width = None                              # take the part away
    sim.silent = True      # fault: read commands, answer and do nothing (a hung controller)
    sim.garbage = True     # fault: answer every line with a garbage line
    sim.drop_clients()     # fault: the cable is pulled (the gripper goes into fast stop)
    sim.stop()             # or: with SimWSG50(port=0) as sim: ...

    python -m services.robot_bridge.simulated.wsg50 --port 1000 --part-width 40

The protocol as simulated (the real gripper's GCL, as far as the public material says):

- one command per line (LF; a CR before it is ignored); names are case-insensitive;
- motions ``HOME([dir])``, ``MOVE(width[, speed])``, ``GRIP(force[, width[, speed]])``,
  ``RELEASE([pullback[, speed]])`` answer ``ACK <CMD>`` at once and ``FIN <CMD>`` when done,
  or ``ERR <CMD> <code>``; they take the time of a trapezoidal profile (``acceleration``,
  the speed given or ``default_speed``) over the distance;
- ``STOP()``, ``FASTSTOP()``, ``FSACK()``, ``BYE()`` answer ``ACK <CMD>``; a motion that a
  stop ends answers ``ERR <CMD> 19`` (E_CMD_ABORTED); ``BYE()`` closes the connection without
  the fast stop that any other disconnect causes (``fast_stop_on_disconnect``);
- queries ``POS?`` (mm), ``GRIPSTATE?``, ``SPEED?`` (mm/s), ``FORCE?`` (N), ``CLT?`` (the
  clamping travel, mm), ``VERBOSE?`` answer ``NAME=value``; ``VERBOSE=0|1`` and ``CLT=mm``
  set and echo;
- errors are ``ERR <CMD> <NN>`` with the WSG's two-digit status code (``VERBOSE=1`` appends
  ``: <why>``): 03 not homed, 04 another motion is running, 13 too few parameters, 14
  unknown command (also for an unknown query), 15 format error, 16 access denied (fast stop;
  MOVE while holding a part), 18 command failed (GRIP found no part), 19 aborted, 28 out of
  range (width 0-110 mm, speed 5-420 mm/s, force 5-80 N);
- GRIPSTATE: 0 idle, 1 grasping, 2 no part found, 3 part lost, 4 holding, 5 releasing,
  6 positioning, 7 error (the fast stop);
- GRIP closes on the part (``part_width``) when there is one between the fingers; with a
  nominal width, the part must lie within the clamping travel of it. Without a part the
  fingers close to 0 (to nominal width - clamping travel when one is given) and the grip
  fails (state 2, ``ERR GRIP 18``). MOVE while holding is refused (RELEASE first).

Assumptions where the public material is silent (the GCL reference manual ships with the
gripper's web interface): the exact ERR wording for an unknown command and for a grip that
found no part, and that the text interface uses the binary protocol's status codes.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import re
import socket
import threading
import time
from dataclasses import dataclass, field

WIDTH_MAX = 110.0
"""The WSG50's stroke, mm."""
SPEED_RANGE = (5.0, 420.0)
"""Finger speed, mm/s."""
FORCE_RANGE = (5.0, 80.0)
"""Grip force, N."""

IDLE, GRASPING, NO_PART_FOUND, PART_LOST, HOLDING, RELEASING, POSITIONING, ERROR = range(8)

E_NOT_INITIALIZED = 3
E_ALREADY_RUNNING = 4
E_NO_PARAM_EXPECTED = 12
E_NOT_ENOUGH_PARAMS = 13
E_CMD_UNKNOWN = 14
E_CMD_FORMAT_ERROR = 15
E_ACCESS_DENIED = 16
E_CMD_FAILED = 18
E_CMD_ABORTED = 19
E_RANGE_ERROR = 28

MOTIONS = {"HOME": (0, 1), "MOVE": (1, 2), "GRIP": (1, 3), "RELEASE": (0, 2)}
"""Motion commands and their (least, most) parameters."""
IMMEDIATE = ("STOP", "FASTSTOP", "FSACK", "BYE")
GARBAGE = "~#%&*! 0xBADF00D ?!"

_CALL = re.compile(r"^([A-Za-z_][A-Za-z0-9_]*)\s*\((.*)\)$")
_QUERY = re.compile(r"^([A-Za-z_][A-Za-z0-9_]*)\s*\?$")
_SET = re.compile(r"^([A-Za-z_][A-Za-z0-9_]*)\s*=\s*(.*)$")


def travel_time(distance: float, speed: float, acceleration: float) -> float:
    """Seconds a trapezoidal (or triangular) profile takes over ``distance`` mm."""
    if distance <= 0:
        return 0.0
    if distance >= speed * speed / acceleration:
        return distance / speed + speed / acceleration
    return 2.0 * math.sqrt(distance / acceleration)


def travelled(t: float, distance: float, speed: float, acceleration: float) -> float:
    """How far (mm) that profile has come after ``t`` s."""
    total = travel_time(distance, speed, acceleration)
    if t <= 0 or distance <= 0:
        return 0.0
    if t >= total:
        return distance
    ramp = min(speed / acceleration, total / 2.0)
    peak = acceleration * ramp
    if t < ramp:
        return 0.5 * acceleration * t * t
    if t < total - ramp:
        return 0.5 * acceleration * ramp * ramp + peak * (t - ramp)
    return distance - 0.5 * acceleration * (total - t) ** 2


class _Refused(Exception):
    """A command the simulated gripper answers with ERR (code, why)."""

    def __init__(self, code: int, why: str) -> None:
        super().__init__(why)
        self.code, self.why = code, why


@dataclass
class _Client:
    sock: socket.socket
    peer: str
    send_lock: threading.Lock = field(default_factory=threading.Lock)
    bye: bool = False
    alive: bool = True


@dataclass
class _Motion:
    name: str
    client: _Client
    t0: float
    w0: float
    w1: float
    speed: float
    end_state: int
    fails: tuple[int, str] | None
    """ERR (code, why) instead of FIN when it ends (a grip that found no part)."""
    force: float = 0.0
    timer: threading.Timer | None = None


class SimWSG50:
    """The simulated gripper: a TCP server on ``host``:``port`` (a thread per client), the
    fingers' state behind one lock, each motion ended by a timer."""

    def __init__(
        self,
        host: str = "127.0.0.1",
        port: int = 1000,
        *,
        part_width: float | None = None,
        width: float = WIDTH_MAX,
        homed: bool = True,
        acceleration: float = 5000.0,
        default_speed: float = 100.0,
        clamp_travel: float = 10.0,
        fast_stop_on_disconnect: bool = True,
    ) -> None:
        for fname, v, lo, hi in (("width", width, 0.0, WIDTH_MAX),
                                 ("default_speed", default_speed, *SPEED_RANGE),
                                 ("clamp_travel", clamp_travel, 0.0, WIDTH_MAX),
                                 ("acceleration", acceleration, 1.0, 1e5)):  # fmt: skip
            if not (isinstance(v, int | float) and math.isfinite(v) and lo <= v <= hi):
                raise ValueError(f"SimWSG50 {fname} = {v!r}: expected {lo}-{hi}")
        if part_width is not None and not 0.0 <= part_width <= WIDTH_MAX:
            raise ValueError(f"SimWSG50 part_width = {part_width!r}: expected None (no part) "
                             f"or 0-{WIDTH_MAX} mm")  # fmt: skip
        if not 0 <= port <= 65535:
            raise ValueError(f"SimWSG50 port = {port!r}: expected 0-65535 (0: ephemeral)")
        self.host, self.port = host, port
        self.part_width = part_width
        """The width of the part between the fingers, mm (None: nothing there)."""
        self.acceleration = float(acceleration)
        self.default_speed = float(default_speed)
        self.fast_stop_on_disconnect = fast_stop_on_disconnect
        self.silent = False
        """Fault: read every line (it is logged) but answer and do nothing."""
        self.garbage = False
        """Fault: every answer line is replaced by ``GARBAGE``."""
        self.log: list[str] = []
        """Every line received, in order (stripped)."""
        self._lock = threading.RLock()
        self._width = float(width)
        self._state = IDLE
        self._force = 0.0
        self._homed = homed
        self._fast_stop = False
        self._verbose = False
        self._clt = float(clamp_travel)
        self._motion: _Motion | None = None
        self._clients: list[_Client] = []
        self._threads: list[threading.Thread] = []
        self._server: socket.socket | None = None
        self._running = threading.Event()

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> SimWSG50:
        """Listen and serve in background threads; returns self."""
        srv = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        srv.bind((self.host, self.port))
        srv.listen(4)
        srv.settimeout(0.1)
        self._server = srv
        self._running.set()
        t = threading.Thread(target=self._accept_loop, name="sim-wsg50-accept", daemon=True)
        t.start()
        self._threads.append(t)
        return self

    def stop(self) -> None:
        """Stop serving: close every connection (without the fast stop) and the listener."""
        self._running.clear()
        with self._lock:
            if self._motion and self._motion.timer:
                self._motion.timer.cancel()
            self._motion = None
            clients = list(self._clients)
        for c in clients:
            c.bye = True
            self._close(c)
        for t in list(self._threads):
            t.join(timeout=2.0)
        if self._server is not None:
            self._server.close()
            self._server = None

    def __enter__(self) -> SimWSG50:
        return self.start() if self._server is None else self

    def __exit__(self, *exc) -> None:
        self.stop()

    @property
    def address(self) -> tuple[str, int]:
        """(host, port) it listens on (the real port when started with port 0)."""
        if self._server is None:
            raise RuntimeError("SimWSG50: not started (call start())")
        host, port = self._server.getsockname()[:2]
        return host, port

    # ------------------------------------------------------------------ observation
    @property
    def width(self) -> float:
        """The finger opening now, mm."""
        with self._lock:
            return self._width_now()

    @property
    def grip_state(self) -> int:
        with self._lock:
            return self._state

    @property
    def fast_stop(self) -> bool:
        with self._lock:
            return self._fast_stop

    @property
    def moving(self) -> bool:
        with self._lock:
            return self._motion is not None

    @property
    def clients(self) -> int:
        """Connections open now."""
        with self._lock:
            return sum(c.alive for c in self._clients)

    # ------------------------------------------------------------------ faults
    def drop_clients(self) -> None:
        """Close every connection from the gripper's side, as a pulled cable: the gripper
        goes into fast stop (``fast_stop_on_disconnect``)."""
        with self._lock:
            clients = list(self._clients)
        for c in clients:  # nothing more reaches it; the fast stop before the socket closes
            c.alive = False
            self._disconnected(c)
            self._close(c)

    # ------------------------------------------------------------------ serving
    def _accept_loop(self) -> None:
        while self._running.is_set():
            try:
                sock, peer = self._server.accept()  # type: ignore[union-attr]
            except TimeoutError:
                continue
            except OSError:
                return
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            client = _Client(sock, f"{peer[0]}:{peer[1]}")
            with self._lock:
                self._clients = [c for c in self._clients if c.alive] + [client]
            t = threading.Thread(target=self._serve, args=(client,), daemon=True,
                                 name=f"sim-wsg50-{client.peer}")  # fmt: skip
            t.start()
            self._threads = [x for x in self._threads if x.is_alive()] + [t]

    def _serve(self, client: _Client) -> None:
        buf = b""
        while client.alive:
            try:
                chunk = client.sock.recv(4096)
            except OSError:
                break
            if not chunk:
                break
            buf += chunk
            while b"\n" in buf:
                raw, buf = buf.split(b"\n", 1)
                line = raw.decode("ascii", errors="replace").strip()
                if line:
                    self._handle(client, line)
            if len(buf) > 4096:  # no newline in 4 KiB: not this protocol; drop it
                buf = b""
        client.alive = False  # the fast stop, then close: the client sees it in that order
        self._disconnected(client)
        self._close(client)

    def _close(self, client: _Client) -> None:
        client.alive = False
        with contextlib.suppress(OSError):
            client.sock.shutdown(socket.SHUT_RDWR)
        with contextlib.suppress(OSError):
            client.sock.close()

    def _disconnected(self, client: _Client) -> None:
        with self._lock:
            if client not in self._clients:
                return
            self._clients.remove(client)
            if not client.bye and self.fast_stop_on_disconnect and self._running.is_set():
                self._enter_fast_stop()

    def _send(self, client: _Client, text: str) -> None:
        if self.silent or not client.alive:
            return
        line = GARBAGE if self.garbage else text
        with client.send_lock:
            try:
                client.sock.sendall(line.encode("ascii") + b"\n")
            except OSError:
                client.alive = False

    # ------------------------------------------------------------------ the protocol
    def _handle(self, client: _Client, line: str) -> None:
        with self._lock:
            self.log.append(line)
            if self.silent:
                return
            for answer in self._answer(client, line):
                self._send(client, answer)
            if client.bye:
                self._close(client)

    def _err(self, name: str, code: int, why: str) -> str:
        return f"ERR {name} {code:02d}" + (f": {why}" if self._verbose else "")

    def _answer(self, client: _Client, line: str) -> list[str]:
        m = _CALL.match(line)
        if m:
            name, args = m.group(1).upper(), m.group(2).strip()
            try:
                return self._call(client, name, [a.strip() for a in args.split(",")] if args
                                  else [])  # fmt: skip
            except _Refused as e:
                return [self._err(name, e.code, e.why)]
        m = _QUERY.match(line)
        if m:
            return [self._query(m.group(1).upper())]
        m = _SET.match(line)
        if m:
            return [self._set(m.group(1).upper(), m.group(2).strip())]
        name = re.split(r"[\s(?=]", line, maxsplit=1)[0].upper() or "?"
        known = name in MOTIONS or name in IMMEDIATE
        return [self._err(name, E_CMD_FORMAT_ERROR if known else E_CMD_UNKNOWN,
                          f"{line!r}: expected NAME(args), NAME? or NAME=value")]  # fmt: skip

    def _query(self, name: str) -> str:
        values = {"POS": lambda: f"{self._width_now():.1f}", "GRIPSTATE": lambda: str(self._state),
                  "SPEED": lambda: f"{self._motion.speed if self._motion else 0.0:.1f}",
                  "FORCE": lambda: f"{self._force:.1f}", "CLT": lambda: f"{self._clt:.1f}",
                  "VERBOSE": lambda: str(int(self._verbose))}  # fmt: skip
        if name not in values:
            return self._err(name, E_CMD_UNKNOWN, f"unknown query {name}?: expected one of "
                             f"{sorted(values)}")  # fmt: skip
        return f"{name}={values[name]()}"

    def _set(self, name: str, value: str) -> str:
        if name == "VERBOSE" and value in ("0", "1"):
            self._verbose = value == "1"
            return f"VERBOSE={value}"
        if name == "CLT":
            try:
                v = _number(value, "clamping travel", 0.0, WIDTH_MAX, "mm")
            except _Refused as e:
                return self._err(name, e.code, e.why)
            self._clt = v
            return f"CLT={v:.1f}"
        if name == "VERBOSE":
            return self._err(name, E_RANGE_ERROR, f"VERBOSE={value}: expected 0 or 1")
        return self._err(name, E_CMD_UNKNOWN, f"unknown setting {name}: expected VERBOSE or CLT")

    def _call(self, client: _Client, name: str, args: list[str]) -> list[str]:
        if name in IMMEDIATE:
            if args:
                raise _Refused(E_NO_PARAM_EXPECTED, f"{name}() takes no parameters")
            return self._immediate(client, name)
        if name not in MOTIONS:
            raise _Refused(E_CMD_UNKNOWN, f"unknown command {name}(): expected one of "
                           f"{sorted([*MOTIONS, *IMMEDIATE])}")  # fmt: skip
        least, most = MOTIONS[name]
        if len(args) < least:
            raise _Refused(E_NOT_ENOUGH_PARAMS, f"{name} needs at least {least} parameters")
        if len(args) > most:
            raise _Refused(E_CMD_FORMAT_ERROR, f"{name} takes at most {most} parameters")
        if self._fast_stop:
            raise _Refused(E_ACCESS_DENIED, "fast stop: acknowledge it with FSACK() first")
        if self._motion is not None:
            raise _Refused(E_ALREADY_RUNNING, f"{self._motion.name} is running")
        if not self._homed and name != "HOME":
            raise _Refused(E_NOT_INITIALIZED, "not homed: HOME() first")
        w = self._width_now()
        clt = self._clt
        if name == "HOME":
            d = _number(args[0], "direction", 0, 2, "") if args else 0.0
            if d != int(d):
                raise _Refused(E_RANGE_ERROR, f"direction {args[0]}: expected 0, 1 or 2")
            self._start(client, name, 0.0 if d == 2 else WIDTH_MAX, self.default_speed, IDLE)
        elif name == "MOVE":
            target = _number(args[0], "width", 0.0, WIDTH_MAX, "mm")
            speed = _number(args[1], "speed", *SPEED_RANGE, "mm/s") if len(args) > 1 else None
            if self._state == HOLDING:
                raise _Refused(E_ACCESS_DENIED, "holding a part: RELEASE() it first")
            self._start(client, name, target, speed or self.default_speed, IDLE)
        elif name == "GRIP":
            force = _number(args[0], "force", *FORCE_RANGE, "N")
            nominal = _number(args[1], "width", 0.0, WIDTH_MAX, "mm") if len(args) > 1 else None
            speed = _number(args[2], "speed", *SPEED_RANGE, "mm/s") if len(args) > 2 else None
            part = self.part_width
            if part is not None:
                stop_at = min(part, w)
                found = nominal is None or abs(part - nominal) <= clt
            else:
                stop_at = max(0.0, nominal - clt) if nominal is not None else 0.0
                stop_at, found = min(stop_at, w), False
            fails = None if found else (E_CMD_FAILED, "no part found")
            self._start(client, name, stop_at, speed or self.default_speed,
                        HOLDING if found else NO_PART_FOUND, fails, force)  # fmt: skip
            self._state = GRASPING
        else:  # RELEASE
            pullback = _number(args[0], "pullback", 0.0, WIDTH_MAX, "mm") if args else 10.0
            speed = _number(args[1], "speed", *SPEED_RANGE, "mm/s") if len(args) > 1 else None
            self._force = 0.0
            self._start(client, name, min(WIDTH_MAX, w + pullback),
                        speed or self.default_speed, IDLE)  # fmt: skip
            self._state = RELEASING
        return []  # the ACK went out in _start, before the timer can send the FIN

    def _immediate(self, client: _Client, name: str) -> list[str]:
        if name == "STOP":
            self._abort()
            if self._state != ERROR:
                self._state = IDLE
        elif name == "FASTSTOP":
            self._enter_fast_stop()
        elif name == "FSACK":
            self._fast_stop = False
            if self._state == ERROR:
                self._state = IDLE
        else:  # BYE: the connection closes after the ACK, without a fast stop
            client.bye = True
        return [f"ACK {name}"]

    def _start(self, client: _Client, name: str, target: float, speed: float, end_state: int,
               fails: tuple[int, str] | None = None, force: float = 0.0) -> None:  # fmt: skip
        w = self._width_now()
        motion = _Motion(name, client, time.monotonic(), w, target, speed, end_state, fails,
                         force)  # fmt: skip
        self._send(client, f"ACK {name}")
        self._motion = motion
        self._state = POSITIONING
        duration = travel_time(abs(target - w), speed, self.acceleration)
        motion.timer = threading.Timer(duration, self._finish, args=(motion,))
        motion.timer.daemon = True
        motion.timer.start()

    def _finish(self, motion: _Motion) -> None:
        with self._lock:
            if self._motion is not motion:
                return
            self._motion = None
            self._width = motion.w1
            self._state = motion.end_state
            if motion.name == "HOME":
                self._homed = True
            if motion.name == "GRIP":
                self._force = motion.force if motion.fails is None else 0.0
            if motion.fails:
                self._send(motion.client, self._err(motion.name, *motion.fails))
            else:
                self._send(motion.client, f"FIN {motion.name}")

    def _abort(self) -> None:
        """End the running motion where the fingers are; it answers ERR <CMD> 19."""
        motion = self._motion
        if motion is None:
            return
        self._width = self._width_now()
        self._motion = None
        if motion.timer:
            motion.timer.cancel()
        self._send(motion.client, self._err(motion.name, E_CMD_ABORTED, "stopped"))

    def _enter_fast_stop(self) -> None:
        self._abort()
        self._fast_stop = True
        self._state = ERROR
        self._force = 0.0

    def _width_now(self) -> float:
        m = self._motion
        if m is None:
            return self._width
        d = abs(m.w1 - m.w0)
        s = travelled(time.monotonic() - m.t0, d, m.speed, self.acceleration)
        return m.w0 + math.copysign(s, m.w1 - m.w0)


def _number(text: str, what: str, lo: float, hi: float, unit: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise _Refused(E_CMD_FORMAT_ERROR, f"{what} {text!r}: expected a number") from None
    if not math.isfinite(v):
        raise _Refused(E_CMD_FORMAT_ERROR, f"{what} {text!r}: expected a finite number")
    if not lo <= v <= hi:
        raise _Refused(E_RANGE_ERROR, f"{what} {v:g} {unit}: expected {lo:g}-{hi:g} {unit}")
    return v


def main(argv: list[str] | None = None) -> None:
    """Serve a simulated WSG50 until interrupted."""
    p = argparse.ArgumentParser(description="A simulated Schunk WSG50 (GCL text protocol).")
    p.add_argument("--host", default="127.0.0.1")
    p.add_argument("--port", type=int, default=1000)
    p.add_argument("--part-width", type=float, default=None,
                   help="width of the part between the fingers, mm (default: none)")  # fmt: skip
    p.add_argument("--width", type=float, default=WIDTH_MAX, help="initial opening, mm")
    a = p.parse_args(argv)
    sim = SimWSG50(a.host, a.port, part_width=a.part_width, width=a.width).start()
    print(f"simulated WSG50 on {sim.address[0]}:{sim.address[1]} (Ctrl-C stops)", flush=True)
    try:
        while True:
            time.sleep(1.0)
    except KeyboardInterrupt:
        pass
    finally:
        sim.stop()


if __name__ == "__main__":
    main()

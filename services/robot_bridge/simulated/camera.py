"""Cameras of a simulated world: frames rendered on request by whatever holds the world (a
``scene.LiveScene``), served over a loopback socket, and the bridge's backend that reads them
(cell file ``kind = "simulated"``, ``device = "HOST:PORT"``).

Usage::

    server = FrameServer({"top": render_top, "side": render_side}).start()   # port 0: any
    # [cameras.top] kind = "simulated", device = "127.0.0.1:PORT", intrinsics, extrinsics
    cam = SimulatedCamera("top", cell.cameras["top"]); cam.frame()           # Frame
    server.stop()

The protocol: the client sends the camera's name and a newline; the server answers a 32-byte
header (magic ``DXFR``, width, height, whether depth follows, a float64 stamp, 8 spare
bytes), the RGB bytes (H x W x 3, uint8) and, with depth, H x W float32 metres (0: none); an
unknown name gets width 0 and the error text in place of the image. A real camera has no
such protocol: this stands in for RealSense and OpenCV devices where the world is simulated,
as their recordings do for recorded data.
"""

from __future__ import annotations

import socket
import struct
import threading
import time
from collections.abc import Callable

import numpy as np
import numpy.typing as npt

from services.robot_bridge.cell_file import CameraSpec
from services.robot_bridge.devices import Camera, DeviceTimeout, Frame, NotConnected
from shared.validation import ConfigError

HEADER = struct.Struct("<4sIIId8x")
MAGIC = b"DXFR"
Render = Callable[[], tuple[npt.NDArray[np.uint8], npt.NDArray[np.float32] | None]]
"""A camera's frame now: rgb (H, W, 3) uint8 and depth (H, W) float32 m, or None."""


def _recv_exact(conn: socket.socket, n: int) -> bytes:
    buf = bytearray()
    while len(buf) < n:
        chunk = conn.recv(min(1 << 20, n - len(buf)))
        if not chunk:
            raise ConnectionError("the frame server closed the connection")
        buf += chunk
    return bytes(buf)


class FrameServer:
    """Answers frame requests for named cameras from one thread per client."""

    def __init__(self, cameras: dict[str, Render], host: str = "127.0.0.1", port: int = 0):
        self.cameras = cameras
        self._sock = socket.create_server((host, port))
        self.address = self._sock.getsockname()[:2]
        self._stop = threading.Event()
        self.served = dict.fromkeys(cameras, 0)
        """Frames sent per camera."""

    def start(self) -> FrameServer:
        threading.Thread(target=self._accept, daemon=True).start()
        return self

    def _accept(self) -> None:
        self._sock.settimeout(0.2)
        while not self._stop.is_set():
            try:
                conn, _ = self._sock.accept()
            except (TimeoutError, OSError):
                continue
            threading.Thread(target=self._serve, args=(conn,), daemon=True).start()

    def _serve(self, conn: socket.socket) -> None:
        with conn:
            f = conn.makefile("rb")
            while not self._stop.is_set():
                line = f.readline()
                if not line:
                    return
                name = line.decode(errors="replace").strip()
                if name not in self.cameras:
                    err = f"no camera {name!r}: this world has {sorted(self.cameras)}".encode()
                    conn.sendall(HEADER.pack(MAGIC, 0, len(err), 0, time.time()) + err)
                    continue
                rgb, depth = self.cameras[name]()
                rgb = np.ascontiguousarray(rgb, np.uint8)
                h, w = rgb.shape[:2]
                parts = [HEADER.pack(MAGIC, w, h, depth is not None, time.time()), rgb.tobytes()]
                if depth is not None:
                    parts.append(np.ascontiguousarray(depth, np.float32).tobytes())
                conn.sendall(b"".join(parts))
                self.served[name] += 1

    def stop(self) -> None:
        self._stop.set()
        self._sock.close()


class SimulatedCamera(Camera):
    """A camera of a simulated world (see the module docstring)."""

    def __init__(self, name: str, spec: CameraSpec, *, timeout: float = 5.0) -> None:
        if spec.kind != "simulated":
            raise ConfigError(f"cameras.{name}.kind = {spec.kind!r}: expected 'simulated' for a "
                              "SimulatedCamera")  # fmt: skip
        host, _, port = spec.device.rpartition(":")
        if not host or not port.isdigit():
            raise ConfigError(f"cameras.{name}.device = {spec.device!r}: expected HOST:PORT of "
                              "a simulated world's frame server")  # fmt: skip
        self.name, self.timeout = name, float(timeout)
        self.address, self.device = (host, int(port)), spec.device
        self._lock = threading.Lock()
        self._closed = False
        self._conn: socket.socket | None = None
        self._connect()

    def _connect(self) -> socket.socket:
        try:
            self._conn = socket.create_connection(self.address, timeout=self.timeout)
        except OSError as e:
            raise NotConnected(f"camera {self.name}: no frame server at {self.device} "
                               f"({e})") from e  # fmt: skip
        return self._conn

    def frame(self) -> Frame:
        with self._lock:
            if self._closed:
                raise NotConnected(f"camera {self.name}: closed")
            if self._conn is None:  # the last read failed part-way: a fresh stream
                self._connect()
            try:
                self._conn.sendall(self.name.encode() + b"\n")
                magic, w, h, has_depth, _stamp = HEADER.unpack(_recv_exact(self._conn, HEADER.size))
                if magic != MAGIC:
                    raise NotConnected(f"camera {self.name}: not a frame server's answer")
                if w == 0:
                    raise NotConnected(f"camera {self.name}: {_recv_exact(self._conn, h).decode()}")
                rgb = np.frombuffer(_recv_exact(self._conn, w * h * 3), np.uint8).reshape(h, w, 3)
                depth = None
                if has_depth:
                    raw = _recv_exact(self._conn, w * h * 4)
                    depth = np.frombuffer(raw, np.float32).reshape(h, w).copy()
            except TimeoutError as e:
                self._drop()
                raise DeviceTimeout(f"camera {self.name}: no frame within {self.timeout} s") from e
            except (ConnectionError, OSError, NotConnected) as e:
                self._drop()
                if isinstance(e, NotConnected):
                    raise
                raise NotConnected(f"camera {self.name}: the frame server went away ({e})") from e
            return Frame(rgb.copy(), depth, time.monotonic())

    def _drop(self) -> None:
        """Forget a stream a failed read left part-way (the next read reconnects)."""
        if self._conn is not None:
            self._conn.close()
            self._conn = None

    def close(self) -> None:
        with self._lock:
            self._closed = True
            self._drop()

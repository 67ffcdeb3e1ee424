"""An Intel RealSense (D4xx) through pyrealsense2: colour and depth, the depth aligned to the
colour image and in metres; or a recording of one (a rosbag2 ``.db3`` file, or a ROS1
``.bag``) played back through pyrealsense2's own file playback, as the bridge's tests do.

Usage::

    cam = RealSenseCamera("top", cell.cameras["top"])   # [cameras.top] kind = "realsense"
    f = cam.frame()            # Frame: rgb (H, W, 3) uint8, depth (H, W) float32 m (0: none)
    cam.intrinsics()           # the colour stream's [fx, fy, cx, cy] as the camera reports it
    cam.close()

The cell file's ``serial`` picks the device (empty: the only one connected; several connected
is refused, naming their serials); ``device`` = a recording's path plays it instead (once,
not in real time, then holding its last frame, as a camera looking at a still scene would).
``width``, ``height`` and ``fps`` of the colour and depth streams are the module constants
(the D415/D435's 1280 x 720 at 30 Hz for colour, 848 x 480 for depth); a recording keeps
its own. Depth is reprojected onto the colour image (pyrealsense2's ``align``) unless the
two streams already coincide. A device that stops sending raises DeviceTimeout; one that is
not there NotConnected, naming the serials that are.

Needs pyrealsense2 (the ``robot`` extra) and the system's libusb-1.0 (Debian:
``apt install libusb-1.0-0``): without them the backend says which is missing.
"""

from __future__ import annotations

import threading
import time
from pathlib import Path

import numpy as np

from services.robot_bridge.cell_file import CameraSpec
from services.robot_bridge.devices import Camera, DeviceTimeout, Frame, NotConnected
from shared.validation import ConfigError

COLOR = (1280, 720, 30)
"""A live device's colour stream: width, height, frames per second."""
DEPTH = (848, 480, 30)
"""Its depth stream (the D4xx's best depth resolution at 30 Hz)."""
RECORDINGS = (".db3", ".bag")


def import_realsense():
    """pyrealsense2, or NotConnected saying what to install."""
    try:
        import pyrealsense2 as rs
    except ImportError as e:
        hint = ("the system's libusb-1.0 is missing: apt install libusb-1.0-0"
                if "libusb" in str(e) else 'pip install -e ".[robot]" (pyrealsense2)')  # fmt: skip
        raise NotConnected(f"RealSense: pyrealsense2 does not import ({e}): {hint}") from e
    return rs


class RealSenseCamera(Camera):
    def __init__(self, name: str, spec: CameraSpec, *, timeout: float = 2.0) -> None:
        if spec.kind != "realsense":
            raise ConfigError(
                f"cameras.{name}.kind = {spec.kind!r}: expected 'realsense' for a RealSenseCamera"
            )
        rs = import_realsense()
        self.name, self.spec, self.timeout = name, spec, float(timeout)
        self._lock = threading.Lock()
        self._last: Frame | None = None
        self._ended = False
        cfg = rs.config()
        self.recording = bool(spec.device)
        if self.recording:
            path = Path(spec.device)
            if path.suffix not in RECORDINGS or not path.is_file():
                raise NotConnected(f"camera {name}: device = {spec.device!r}: expected a "
                                   f"RealSense recording ({', '.join(RECORDINGS)}) that "
                                   "exists")  # fmt: skip
            cfg.enable_device_from_file(str(path), repeat_playback=False)
        else:
            serials = [d.get_info(rs.camera_info.serial_number) for d in rs.context().devices]
            if spec.serial and spec.serial not in serials:
                raise NotConnected(f"camera {name}: no RealSense with serial {spec.serial!r} "
                                   f"(connected: {serials or 'none'})")  # fmt: skip
            if not spec.serial and len(serials) != 1:
                raise NotConnected(f"camera {name}: serial is empty and {len(serials)} "
                                   f"RealSenses are connected ({serials}): name one in the "
                                   "cell file")  # fmt: skip
            cfg.enable_device(spec.serial or serials[0])
            cfg.enable_stream(rs.stream.color, COLOR[0], COLOR[1], rs.format.rgb8, COLOR[2])
            cfg.enable_stream(rs.stream.depth, DEPTH[0], DEPTH[1], rs.format.z16, DEPTH[2])
        self._pipe = rs.pipeline()
        try:
            profile = self._pipe.start(cfg)
        except RuntimeError as e:
            raise NotConnected(f"camera {name}: the RealSense did not start: {e}") from e
        dev = profile.get_device()
        if self.recording:
            # The pipeline starts a playback in real time, where a slow consumer loses frames,
            # and it may have played some before it can be told otherwise (seen in CI: the
            # first frame lost on a loaded machine). Pause it, tell the device, and start again
            # from the beginning on the same device (the config keeps it). Restarting without
            # the pause sometimes plays nothing at all (librealsense 2.59).
            playback = dev.as_playback()
            playback.pause()
            playback.set_real_time(False)
            self._pipe.stop()
            profile = self._pipe.start(cfg)
            dev = profile.get_device()
            playback = dev.as_playback()
            if playback.current_status() == rs.playback_status.paused:
                playback.resume()
            assert not playback.is_real_time()
        self._scale = float(dev.first_depth_sensor().get_depth_scale())
        """Metres per depth unit (the sensor's depth_units)."""
        colour = profile.get_stream(rs.stream.color).as_video_stream_profile()
        self._intrinsics = colour.get_intrinsics()
        self._align = None if _aligned(profile, rs) else rs.align(rs.stream.color)
        """Depth reprojected onto the colour image, unless the streams already coincide (the
        same pinhole model, no transform between them: reprojecting would only punch ~4%
        holes where pixels round onto each other)."""
        self._bgr = colour.format() == rs.format.bgr8  # some recordings keep bgr8
        self.size = (self._intrinsics.width, self._intrinsics.height)

    @property
    def aligns(self) -> bool:
        """Whether depth is reprojected onto the colour image (see ``_aligned``)."""
        return self._align is not None

    def intrinsics(self) -> list[float]:
        """The colour stream's pinhole model [fx, fy, cx, cy] as the camera reports it."""
        i = self._intrinsics
        return [float(i.fx), float(i.fy), float(i.ppx), float(i.ppy)]

    def frame(self) -> Frame:
        with self._lock:
            if self._pipe is None:
                raise NotConnected(f"camera {self.name}: closed")
            if self._ended:  # a recording that ended holds its last frame, at once
                return Frame(self._last.rgb, self._last.depth, time.monotonic())
            try:
                frames = self._pipe.wait_for_frames(int(1000 * self.timeout))
            except RuntimeError as e:
                if self.recording and self._last is not None:  # the recording ended
                    self._ended = True
                    return Frame(self._last.rgb, self._last.depth, time.monotonic())
                raise DeviceTimeout(f"camera {self.name}: no frame within {self.timeout} s "
                                    f"({e})") from e  # fmt: skip
            if self._align is not None:
                frames = self._align.process(frames)
            colour, depth = frames.get_color_frame(), frames.get_depth_frame()
            if not colour:
                raise DeviceTimeout(f"camera {self.name}: a frame set without colour")
            rgb = np.array(colour.get_data(), np.uint8, copy=True)
            if self._bgr:
                rgb = np.ascontiguousarray(rgb[..., ::-1])
            d = (np.asarray(depth.get_data(), np.float32) * self._scale if depth
                 else None)  # fmt: skip
            self._last = Frame(rgb, d, time.monotonic())
            return self._last

    def close(self) -> None:
        with self._lock:
            if self._pipe is not None:
                try:
                    self._pipe.stop()
                except RuntimeError:
                    pass  # already stopped (a device unplugged)
                self._pipe = None


def _aligned(profile, rs) -> bool:
    """The depth and colour streams coincide: the same size and pinhole model, an identity
    transform between them."""
    d = profile.get_stream(rs.stream.depth).as_video_stream_profile()
    c = profile.get_stream(rs.stream.color).as_video_stream_profile()
    di, ci = d.get_intrinsics(), c.get_intrinsics()
    same = all(abs(getattr(di, k) - getattr(ci, k)) < 1e-6
               for k in ("width", "height", "fx", "fy", "ppx", "ppy"))  # fmt: skip
    try:
        ext = d.get_extrinsics_to(c)
    except RuntimeError:
        return False
    ident = np.allclose(np.asarray(ext.rotation), np.eye(3).ravel(), atol=1e-9)
    return same and ident and np.allclose(ext.translation, 0.0, atol=1e-9)

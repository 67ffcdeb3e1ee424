"""A RealSense recording without a RealSense: frames (rendered by a camera model, or kept from
a session) written through pyrealsense2's software device and recorder, so the real backend
(``backends.realsense``) plays them back through pyrealsense2's own file playback.

Usage::

    write_recording("top.db3", [(rgb, depth_m), ...], intrinsics=(fx, fy, cx, cy))
    # [cameras.top] kind = "realsense", device = "top.db3"

Colour as rgb8, depth as z16 in millimetres (depth_units 0.001: 1 mm steps, 0 where there is
none, at most 65.535 m), both streams at the same resolution with the same pinhole model and
an identity transform between them (already aligned), 30 Hz timestamps. librealsense 2.59
writes rosbag2 files: the path must end in ``.db3``.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import numpy.typing as npt

DEPTH_UNITS = 0.001
"""Metres per z16 unit of the recording."""


def write_recording(
    path: str | Path,
    frames: Sequence[tuple[npt.NDArray[np.uint8], npt.NDArray[np.floating]]],
    intrinsics: Sequence[float],
    fps: int = 30,
) -> Path:
    """Record ``frames`` ((H, W, 3) uint8 RGB, (H, W) depth in m) to ``path``."""
    from services.robot_bridge.backends.realsense import import_realsense

    rs = import_realsense()
    path = Path(path)
    if path.suffix != ".db3":
        raise ValueError(f"path = {str(path)!r}: expected a .db3 file (librealsense's rosbag2)")
    if not frames:
        raise ValueError("frames: empty: expected at least one (rgb, depth) pair")
    h, w = frames[0][0].shape[:2]
    for k, (rgb, depth) in enumerate(frames):
        if rgb.shape != (h, w, 3) or rgb.dtype != np.uint8 or np.shape(depth) != (h, w):
            raise ValueError(f"frames[{k}]: rgb {rgb.dtype} {rgb.shape}, depth "
                             f"{np.shape(depth)}: expected uint8 {(h, w, 3)} and "
                             f"{(h, w)}")  # fmt: skip
    path.parent.mkdir(parents=True, exist_ok=True)
    path.unlink(missing_ok=True)
    fx, fy, cx, cy = (float(v) for v in intrinsics)
    intr = rs.intrinsics()
    intr.width, intr.height, intr.fx, intr.fy, intr.ppx, intr.ppy = w, h, fx, fy, cx, cy
    intr.model, intr.coeffs = rs.distortion.none, [0.0] * 5
    dev = rs.software_device()
    sensors, profiles = [], []
    streams = (("Depth", rs.stream.depth, rs.format.z16, 2),
               ("Color", rs.stream.color, rs.format.rgb8, 3))  # fmt: skip
    for k, (name, kind, fmt, bpp) in enumerate(streams):
        s = dev.add_sensor(name)
        vs = rs.video_stream()
        vs.type, vs.index, vs.uid, vs.width, vs.height = kind, 0, k, w, h
        vs.fps, vs.bpp, vs.fmt, vs.intrinsics = fps, bpp, fmt, intr
        profiles.append(s.add_video_stream(vs))
        sensors.append(s)
    sensors[0].add_read_only_option(rs.option.depth_units, DEPTH_UNITS)
    ident = rs.extrinsics()
    ident.rotation, ident.translation = [1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0], [0.0, 0.0, 0.0]
    profiles[0].register_extrinsics_to(profiles[1], ident)
    recorder = rs.recorder(str(path), dev)
    queues = [rs.frame_queue(len(frames) + 1) for _ in sensors]
    for s, p, q in zip(sensors, profiles, queues, strict=True):
        s.open(p)
        s.start(q)
    for k, (rgb, depth) in enumerate(frames):
        z = np.clip(np.nan_to_num(np.asarray(depth, np.float64), nan=0.0) / DEPTH_UNITS, 0,
                    65535).round().astype(np.uint16)  # fmt: skip
        colour = np.ascontiguousarray(rgb)
        for s, p, arr, bpp in ((sensors[0], profiles[0], z, 2),
                               (sensors[1], profiles[1], colour, 3)):  # fmt: skip
            f = rs.software_video_frame()
            f.pixels, f.bpp, f.stride = arr, bpp, w * bpp
            f.timestamp, f.frame_number = 1000.0 * k / fps, k
            f.domain = rs.timestamp_domain.hardware_clock
            f.profile = p.as_video_stream_profile()
            s.on_video_frame(f)
        time.sleep(0.02)  # the recorder writes on its own thread
    for s in sensors:
        s.stop()
        s.close()
    del recorder  # closing the recorder finishes the file
    return path

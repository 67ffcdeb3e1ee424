"""A robot cell's camera streams on disk: every frame the bridge read from every camera during
one episode, one MCAP file, readable by Foxglove and Rerun.

Usage::

    log = CameraLog("runs/r1/actors/bridge-0/cameras", seed=1_001_900_000,
                    cameras={"top": CameraModel(K, (1280, 720), extrinsics=T)},
                    metadata={"who": "ada"})
    log.frame("top", rgb, depth, t_ns, label="before grasp")
    log.event("grasp: executed", t_ns)
    path = log.finish()                        # the summary and index written, fsynced
    got = read_camera_log(path)                # {"frames": {cam: [...]}, "events", "metadata"}

Topics, per camera NAME: ``/camera/NAME/color`` (foxglove.CompressedImage, JPEG),
``/camera/NAME/depth`` (foxglove.RawImage, 32FC1 metres; only for a camera that measures
depth), ``/camera/NAME/calibration`` (foxglove.CameraCalibration: the pinhole model and, in
``frame_id``, the camera's name; once, before its first frame); ``/bridge/event``
(foxglove.Log: what the cell did between frames, with the label of each frame read). Each
frame's label (why it was read: "reset", "before grasp", "after blow") is the colour image's
``frame_id`` suffix ``NAME:LABEL``. Metadata ``episode``: the seed and what the caller gave
(who reset the cloth, when); ``cameras``: each camera's extrinsics (camera to cell, 4 x 4, as
JSON). Chunks are small (256 KiB), so a crash loses at most the open chunk (``episodes.recover``
reads a truncated file).
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt
from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.Log_pb2 import Log
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
from mcap.reader import make_reader
from mcap.writer import Writer as McapWriter

from shared.recording.episodes import write_proto
from shared.validation import check_id

CHUNK_BYTES = 256 << 10
JPEG_QUALITY = 90


@dataclass(frozen=True)
class CameraModel:
    """What a camera log keeps of a camera: its pinhole model and pose."""

    intrinsics: tuple[float, float, float, float] | None
    """[fx, fy, cx, cy], px (none: not calibrated)."""
    distortion: tuple[float, ...] | None = None
    """OpenCV's [k1, k2, p1, p2, k3] (none: none)."""
    extrinsics: tuple[tuple[float, ...], ...] | None = None
    """Camera to cell, 4 x 4 (none: not calibrated)."""


def _stamp(msg: Any, t_ns: int) -> None:
    msg.timestamp.seconds, msg.timestamp.nanos = divmod(int(t_ns), 1_000_000_000)


class CameraLog:
    def __init__(
        self,
        folder: str | os.PathLike[str],
        seed: int,
        cameras: dict[str, CameraModel],
        metadata: dict[str, str] | None = None,
    ) -> None:
        for name in cameras:
            check_id("camera name", name)
        self.path = Path(folder) / f"{int(seed):010d}.mcap"
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.cameras = dict(cameras)
        self._file = self.path.open("wb")
        self._w = McapWriter(self._file, chunk_size=CHUNK_BYTES)
        self._w.start(profile="", library="dextairity")
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._seq: dict[str, int] = {}
        self._calibrated: set[str] = set()
        self.frames = 0
        self._w.add_metadata("episode", {"seed": str(int(seed)), **(metadata or {})})
        self._w.add_metadata("cameras", {
            n: json.dumps(None if m.extrinsics is None else [list(r) for r in m.extrinsics])
            for n, m in cameras.items()
        })  # fmt: skip

    def _write(self, topic: str, msg: Any, t_ns: int) -> None:
        seq = self._seq.get(topic, 0)
        self._seq[topic] = seq + 1
        write_proto(self._w, self._schemas, self._channels, topic, msg, int(t_ns), seq)

    def _calibration(self, name: str, width: int, height: int, t_ns: int) -> None:
        m = self.cameras[name]
        cal = CameraCalibration(frame_id=name, width=width, height=height)
        _stamp(cal, t_ns)
        if m.intrinsics is not None:
            fx, fy, cx, cy = m.intrinsics
            cal.K.extend([fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0])
            cal.P.extend([fx, 0.0, cx, 0.0, 0.0, fy, cy, 0.0, 0.0, 0.0, 1.0, 0.0])
            cal.R.extend([1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0])
            cal.distortion_model = "plumb_bob"
            cal.D.extend(list(m.distortion or (0.0,) * 5))
        self._write(f"/camera/{name}/calibration", cal, t_ns)
        self._calibrated.add(name)

    def frame(
        self,
        camera: str,
        rgb: npt.NDArray[np.uint8],
        depth: npt.NDArray[np.float32] | None,
        t_ns: int,
        label: str = "",
    ) -> None:
        """One frame of ``camera`` (H x W x 3 RGB, depth in m or None), read at ``t_ns``."""
        if camera not in self.cameras:
            raise ValueError(f"camera = {camera!r}: expected one of {sorted(self.cameras)}")
        rgb = np.asarray(rgb)
        if rgb.dtype != np.uint8 or rgb.ndim != 3 or rgb.shape[2] != 3:
            raise ValueError(f"camera {camera}: rgb {rgb.dtype} {rgb.shape}: expected uint8 "
                             "H x W x 3")  # fmt: skip
        h, w = rgb.shape[:2]
        d = None if depth is None else np.ascontiguousarray(np.asarray(depth, np.float32))
        if d is not None and d.shape != (h, w):  # checked before anything is written
            raise ValueError(f"camera {camera}: depth {d.shape}: expected {(h, w)}")
        if camera not in self._calibrated:
            self._calibration(camera, w, h, t_ns)
        ok, jpg = cv2.imencode(".jpg", np.ascontiguousarray(rgb[..., ::-1]),
                               [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])  # fmt: skip
        if not ok:
            raise ValueError(f"camera {camera}: the frame did not encode as JPEG")
        img = CompressedImage(frame_id=f"{camera}:{label}" if label else camera, format="jpeg",
                              data=jpg.tobytes())  # fmt: skip
        _stamp(img, t_ns)
        self._write(f"/camera/{camera}/color", img, t_ns)
        if d is not None:
            raw = RawImage(frame_id=camera, width=w, height=h, encoding="32FC1", step=4 * w,
                           data=d.tobytes())  # fmt: skip
            _stamp(raw, t_ns)
            self._write(f"/camera/{camera}/depth", raw, t_ns)
        self.frames += 1

    def event(self, message: str, t_ns: int) -> None:
        """What the cell did (a primitive executed, refused, interrupted)."""
        log = Log(level=Log.INFO, message=message, name="bridge")
        _stamp(log, t_ns)
        self._write("/bridge/event", log, t_ns)

    def finish(self) -> Path:
        """The summary and index written, the file fsynced and closed (idempotent)."""
        if self._file.closed:
            return self.path
        self._w.finish()
        self._file.flush()
        os.fsync(self._file.fileno())
        self._file.close()
        return self.path


def read_camera_log(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Every frame of a camera log decoded: ``frames[camera]`` a list of dicts (``t_ns``,
    ``label``, ``rgb``, ``depth`` or None), ``calibration[camera]``, ``events`` ((t_ns,
    message) in order) and ``metadata``."""
    out: dict[str, Any] = {"frames": {}, "calibration": {}, "events": [], "metadata": {}}
    depth: dict[tuple[str, int], npt.NDArray[np.float32]] = {}
    with open(path, "rb") as f:
        reader = make_reader(f)
        for rec in reader.iter_metadata():
            out["metadata"][rec.name] = dict(rec.metadata)
        f.seek(0)
        for _s, channel, message in make_reader(f).iter_messages(log_time_order=True):
            parts = channel.topic.split("/")
            if channel.topic == "/bridge/event":
                out["events"].append((message.log_time, Log.FromString(message.data).message))
            elif parts[-1] == "color":
                img = CompressedImage.FromString(message.data)
                bgr = cv2.imdecode(np.frombuffer(img.data, np.uint8), cv2.IMREAD_COLOR)
                label = img.frame_id.split(":", 1)[1] if ":" in img.frame_id else ""
                rgb = bgr[..., ::-1].copy()
                fr = {"t_ns": message.log_time, "label": label, "rgb": rgb, "depth": None}
                out["frames"].setdefault(parts[2], []).append(fr)
            elif parts[-1] == "depth":
                raw = RawImage.FromString(message.data)
                depth[parts[2], message.log_time] = np.frombuffer(
                    raw.data, np.float32).reshape(raw.height, raw.width)  # fmt: skip
            elif parts[-1] == "calibration":
                out["calibration"][parts[2]] = CameraCalibration.FromString(message.data)
    for cam, frames in out["frames"].items():
        for fr in frames:
            fr["depth"] = depth.get((cam, fr["t_ns"]))
    return out

"""Any camera OpenCV opens (``cv2.VideoCapture``): a device index ("0"), a stream URL, or a
recorded video file (the bridge's recorded-data tests and a replay of a session).

Usage::

    cam = OpenCVCamera("front", cell.cameras["front"])   # NotConnected if it does not open
    f = cam.frame()                                      # Frame: rgb (H, W, 3) uint8, no depth
    cam.close()

A colour-only source: ``Frame.depth`` is None (the top camera's coverage needs only colour;
the policy's depth comes from a RealSense). A recorded file (or image sequence such as
``frames/%04d.png``) plays once and then holds its last frame, as a camera looking at a still
scene would (a replay of a session); a device or stream that stops sending raises
DeviceTimeout.
"""

from __future__ import annotations

import threading
import time

import numpy as np

from services.robot_bridge.cell_file import CameraSpec
from services.robot_bridge.devices import Camera, DeviceTimeout, Frame, NotConnected
from shared.validation import ConfigError


class OpenCVCamera(Camera):
    def __init__(self, name: str, spec: CameraSpec, *, timeout: float = 2.0) -> None:
        import cv2

        if spec.kind != "opencv":
            raise ConfigError(
                f"cameras.{name}.kind = {spec.kind!r}: expected 'opencv' for an OpenCVCamera"
            )
        self.name, self.spec, self.timeout = name, spec, float(timeout)
        source: int | str = int(spec.device) if spec.device.isdigit() else spec.device
        self._cap = cv2.VideoCapture(source)
        self._lock = threading.Lock()
        if not self._cap.isOpened():
            self._cap.release()
            raise NotConnected(
                f"camera {name}: OpenCV cannot open {spec.device!r} (no such "
                "device, file or stream)"
            )
        self.recording = not spec.device.isdigit() and "://" not in spec.device
        self._last: Frame | None = None
        self.size = (
            int(self._cap.get(cv2.CAP_PROP_FRAME_WIDTH)),
            int(self._cap.get(cv2.CAP_PROP_FRAME_HEIGHT)),
        )

    def frame(self) -> Frame:
        import cv2

        deadline = time.monotonic() + self.timeout
        with self._lock:
            if self._cap is None:
                raise NotConnected(f"camera {self.name}: closed")
            while True:
                ok, bgr = self._cap.read()
                if ok and bgr is not None:
                    rgb = np.ascontiguousarray(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))
                    self._last = Frame(rgb, None, time.monotonic())
                    return self._last
                if self.recording and self._last is not None:  # the recording ended
                    return Frame(self._last.rgb, None, time.monotonic())
                if time.monotonic() > deadline:
                    raise DeviceTimeout(
                        f"camera {self.name}: no frame from "
                        f"{self.spec.device!r} within {self.timeout} s "
                        "(an empty recording, or the camera stopped)"
                    )
                time.sleep(0.01)

    def close(self) -> None:
        with self._lock:
            if self._cap is not None:
                self._cap.release()
                self._cap = None

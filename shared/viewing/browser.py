"""Screenshots of a page in headless Chromium, for a web viewer on a machine without a screen.

Usage::

    screenshot("http://127.0.0.1:9090/?url=...", "view.png", wait_s=20)

Chromium is driven over the DevTools protocol on a pipe (``--remote-debugging-pipe``: no port,
no websocket library), with the flags a closed network needs. The page gets ``wait_s`` of real
time before the first capture (the Rerun web viewer compiles its WebAssembly and fetches the
data); with ``ready``, captures repeat every 2 s until ``ready(png)`` holds (then one more,
``settle_s`` later, is kept) or ``timeout_s`` passes (a loaded machine compiles slowly).
"""

from __future__ import annotations

import base64
import json
import os
import shutil
import subprocess
import time
from pathlib import Path

CHROMIUM_NAMES = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable")
FLAGS = (
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
    "--remote-debugging-pipe",
)


def find_chromium() -> str | None:
    for name in CHROMIUM_NAMES:
        path = shutil.which(name)
        if path:
            return path
    return None


class _Pipe:
    """The DevTools protocol over Chromium's fds 3 (commands in) and 4 (replies out)."""

    def __init__(self, read_fd: int, write_fd: int) -> None:
        self._r = os.fdopen(read_fd, "rb", buffering=0)
        self._w = os.fdopen(write_fd, "wb", buffering=0)
        self._buf = b""
        self._id = 0

    def call(self, method: str, params: dict | None = None, session: str | None = None) -> dict:
        self._id += 1
        msg: dict = {"id": self._id, "method": method, "params": params or {}}
        if session:
            msg["sessionId"] = session
        self._w.write(json.dumps(msg).encode() + b"\0")
        while True:
            while b"\0" not in self._buf:
                chunk = self._r.read(1 << 16)
                if not chunk:
                    raise RuntimeError(f"chromium closed the DevTools pipe during {method}")
                self._buf += chunk
            raw, self._buf = self._buf.split(b"\0", 1)
            reply = json.loads(raw)
            if reply.get("id") == self._id:
                if "error" in reply:
                    raise RuntimeError(f"chromium {method}: {reply['error']}")
                return reply.get("result", {})

    def close(self) -> None:
        self._r.close()
        self._w.close()


def rendered(png: bytes, min_colours: int = 500) -> bool:
    """A page that drew images and plots (not a blank or a loading screen)."""
    import cv2
    import numpy as np

    img = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)
    return img is not None and len(np.unique(img.reshape(-1, 3), axis=0)) >= min_colours


def screenshot(
    url: str,
    out: str | os.PathLike[str],
    wait_s: float = 20.0,
    size: tuple[int, int] = (1600, 1000),
    chromium: str | None = None,
    ready=None,
    timeout_s: float = 120.0,
    settle_s: float = 3.0,
) -> Path:
    """Open ``url``, wait ``wait_s`` seconds (and, with ``ready``, until it holds), save a PNG
    of the page to ``out``."""
    exe = chromium or find_chromium()
    if exe is None:
        raise FileNotFoundError(
            f"no Chromium found (looked for {list(CHROMIUM_NAMES)}): install it, e.g. "
            "`apt-get install chromium`"
        )
    to_chrome_r, to_chrome_w = os.pipe()
    from_chrome_r, from_chrome_w = os.pipe()

    def wire() -> None:  # in the child: the protocol's fds 3 and 4 (via fds clear of both)
        os.dup2(to_chrome_r, 1000)
        os.dup2(from_chrome_w, 1001)
        os.dup2(1000, 3)
        os.dup2(1001, 4)

    proc = subprocess.Popen(
        [exe, *FLAGS, f"--window-size={size[0]},{size[1]}", "about:blank"],
        pass_fds=(3, 4),
        preexec_fn=wire,
        stdin=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    os.close(to_chrome_r)
    os.close(from_chrome_w)
    pipe = _Pipe(from_chrome_r, to_chrome_w)
    try:
        target = pipe.call("Target.createTarget", {"url": url})["targetId"]
        session = pipe.call("Target.attachToTarget", {"targetId": target, "flatten": True})[
            "sessionId"
        ]
        metrics = {"width": size[0], "height": size[1], "deviceScaleFactor": 1, "mobile": False}
        pipe.call("Emulation.setDeviceMetricsOverride", metrics, session)
        t0 = time.monotonic()
        time.sleep(wait_s)

        def capture() -> bytes:
            data = pipe.call("Page.captureScreenshot", {"format": "png"}, session)["data"]
            return base64.b64decode(data)

        png = capture()
        if ready is not None:
            while not ready(png) and time.monotonic() - t0 < timeout_s:
                time.sleep(2.0)
                png = capture()
            if ready(png):
                time.sleep(settle_s)
                png = capture()
        path = Path(out)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(png)
        try:
            pipe.call("Browser.close")
        except RuntimeError:
            pass
        return path
    finally:
        pipe.close()
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()

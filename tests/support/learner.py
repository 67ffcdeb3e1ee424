"""A real learner process for the tests that stream episodes into one."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path


def start_learner(args: list[str], log: Path, timeout: float = 120.0) -> subprocess.Popen:
    """``python -m services.cli learner ARGS``, its output in ``log``; returns once it
    listens (raising, with its log's end, if it does not within ``timeout`` s)."""
    proc = subprocess.Popen([sys.executable, "-m", "services.cli", "learner", *args],
                            stdout=log.open("w"), stderr=subprocess.STDOUT)  # fmt: skip
    deadline = time.time() + timeout
    while "listening" not in log.read_text():
        if proc.poll() is not None or time.time() > deadline:
            proc.kill()
            raise AssertionError(f"the learner did not start listening: {log.read_text()[-3000:]}")
        time.sleep(0.2)
    return proc

"""Where a number came from: the machine it was measured on and the code's commit.

Usage::

    machine()      # {"cpu": "Intel(R) Xeon(R) ...", "cores": 2, "memory_gib": 23.4, ...}
    commit()       # "f74cc52d...", with "+dirty" when tracked files outside docs/ have changes
    provenance()   # both, and the time (what exports, launch and benchmarks record)
"""

from __future__ import annotations

import os
import platform
import subprocess
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def machine() -> dict[str, object]:
    cpu = platform.processor() or ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    mem = 0
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemTotal"):
                mem = int(line.split()[1]) * 1024
                break
    except OSError:
        pass
    import numpy

    try:
        import numba

        numba_version = numba.__version__
    except ImportError:
        numba_version = "none"

    return {
        "cpu": cpu,
        "cores": os.cpu_count(),
        "memory_gib": round(mem / 2**30, 1),
        "python": platform.python_version(),
        "numpy": numpy.__version__,
        "numba": numba_version,
        "platform": platform.platform(),
    }


def commit(tree: Path = ROOT) -> str:
    try:
        head = subprocess.run(
            ["git", "-C", str(tree), "rev-parse", "HEAD"], capture_output=True, text=True
        ).stdout.strip()
        dirty = subprocess.run(
            # docs/ holds what commands write (tables, cells, plots): not code
            [
                "git",
                "-C",
                str(tree),
                "status",
                "--porcelain",
                "--untracked-files=no",
                "--",
                ".",
                ":(exclude)docs",
            ],
            capture_output=True,
            text=True,
        ).stdout.strip()
    except OSError:
        return "unknown"
    return (head or "unknown") + ("+dirty" if dirty else "")


def provenance() -> dict[str, object]:
    return {
        "commit": commit(),
        "machine": machine(),
        "time_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }

"""Running the same benchmark from another checkout of the code, side by side.

Usage::

    theirs = baseline_report("../old", ["bench", "sim", "--json", "--quick"])
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path


def baseline_report(tree: str | Path, argv: list[str]) -> dict:
    """The JSON report of ``dextairity ARGV`` (which must print JSON) run from another checkout
    of the code, as a process with that tree first on the path."""
    tree = Path(tree).resolve()
    env = dict(os.environ, PYTHONPATH=str(tree))
    res = subprocess.run(
        [sys.executable, "-m", "services.cli", *argv],
        cwd=tree,
        env=env,
        capture_output=True,
        text=True,
    )
    if res.returncode != 0:
        raise RuntimeError(f"the baseline's {' '.join(argv)} failed: {res.stderr[-2000:]}")
    out = res.stdout
    return json.loads(out[out.index("{") :])

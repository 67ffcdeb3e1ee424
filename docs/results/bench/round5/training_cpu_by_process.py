"""Where a training run's CPU goes, process by process.

Run from the repository root, on otherwise idle cores::

    .venv/bin/python docs/results/bench/round5/training_cpu_by_process.py \
        docs/results/bench/round5/training_cpu_by_process.json

Starts ``dextairity bench training --episodes 24`` (normal-rect, stage both, 2 actors; its own
report into ``training.json`` beside the output) and reads every process's CPU time from
/proc every 5 s: the learner's, each actor's and the launcher's, so that their shares in the
steady part of the run can be told apart.
"""

import json
import os
import subprocess
import sys
import time
from pathlib import Path

from shared.provenance import provenance

ROLES = {"services.learner": "learner", "services.actor": "actor", "services.cli launch": "launch"}
TICK = os.sysconf("SC_CLK_TCK")


def processes() -> dict[int, tuple[str, float]]:
    """Every running process of the run: pid -> (role, CPU-s so far)."""
    found = {}
    for p in Path("/proc").iterdir():
        if not p.name.isdigit():
            continue
        try:
            cmd = (p / "cmdline").read_bytes().replace(b"\0", b" ").decode()
            stat = (p / "stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        for key, role in ROLES.items():
            if key in cmd:
                found[int(p.name)] = (role, (int(stat[11]) + int(stat[12])) / TICK)
    return found


if __name__ == "__main__":
    out = Path(sys.argv[1])
    bench = out.with_name("training.json")
    command = [sys.executable, "-m", "services.cli.main", "bench", "training", "--episodes", "24"]
    proc = subprocess.Popen([*command, "--out", str(bench)], stdout=subprocess.DEVNULL)
    t0, samples = time.monotonic(), []
    while proc.poll() is None:
        samples.append({"t_s": time.monotonic() - t0, "cpu_s": processes()})
        time.sleep(5.0)
    rows = [
        {"t_s": s["t_s"], "cpu_s": {str(pid): v for pid, v in s["cpu_s"].items()}} for s in samples
    ]
    # Steady part: from a third of the run to its last sample, each role's CPU-s per wall s.
    a, b = samples[len(samples) // 3], samples[-1]
    steady = {}
    for pid, (role, cpu) in b["cpu_s"].items():
        if pid in a["cpu_s"]:
            rate = (cpu - a["cpu_s"][pid][1]) / (b["t_s"] - a["t_s"])
            steady[role] = steady.get(role, 0.0) + rate
    report = {"steady_cores_by_role": steady, "steady_from_s": a["t_s"], "steady_to_s": b["t_s"]}
    print(report)
    with open(out, "w") as f:
        json.dump({**provenance(), "command": sys.argv, "report": report, "samples": rows}, f)

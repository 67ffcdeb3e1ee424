"""Paired differences of final coverage between the DextAIRity exports evaluated at the
paper's cloth model on the same validation seeds (the eval_xlarge-rect_* folders beside).

Run from the repository root::

    .venv/bin/python docs/results/paper_model/paired.py docs/results/paper_model/paired.json
"""

import json
import math
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
RUNS = ("paper", "from_64", "shipped")


def finals(name: str) -> dict[int, float]:
    record = json.loads((HERE / f"eval_xlarge-rect_{name}" / "results.json").read_text())
    (result,) = record["results"]
    return {e["seed"]: e["coverage"][-1] for e in result["per_episode"]}


if __name__ == "__main__":
    by = {n: finals(n) for n in RUNS}
    rows = []
    for other in RUNS[1:]:
        seeds = sorted(set(by["paper"]) & set(by[other]))
        d = [by["paper"][s] - by[other][s] for s in seeds]
        mean = sum(d) / len(d)
        se = math.sqrt(sum((x - mean) ** 2 for x in d) / (len(d) - 1) / len(d))
        rows.append({"a": "paper", "b": other, "episodes": len(d), "mean": mean,
                     "ci95": [mean - 1.96 * se, mean + 1.96 * se]})  # fmt: skip
        print(rows[-1])
    Path(sys.argv[1]).write_text(json.dumps({"command": sys.argv, "report": rows}, indent=1))

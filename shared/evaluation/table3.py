"""Table III's cells for ``dextairity results``: the bag-opening methods on the simulated bags,
one JSON file per cell with every episode, and the table and Fig. 8 rendered from those files.

Usage::

    run_bag_cell(cfg, BAG_ROW_OF["dextairity"], "bag-blue")   # OUT/cells/bag-blue__dextairity.json
    render_table3_cells(Path("docs/results/table3"))          # table3.md, table3.png, results.json

A cell is one method (and the network it blows with) on one bag. Its file holds every episode
(``per_episode``: seed, grip, the side area after every blow, the chosen blows, the threshold,
success, the blow that opened it, the normalised area, CPU seconds), the config (task, method,
policy, thrust, the air model, blows at most, split and seeds, the network's folder), the
code's ``commit`` and the network's SHA-256 (``nets_sha256``), as Table I's cells do
(``shared.evaluation.results``). The table (``table3.md``: success rate and normalised area
with 95% intervals, and success vs blow step as the paper's Fig. 8), the plot (``table3.png``)
and ``results.json`` (per bag and method ``success_rate`` and ``normalized_area``) are computed
from the cell files alone.
"""

from __future__ import annotations

import json
import math
import shutil
import time
from dataclasses import asdict
from pathlib import Path
from typing import TYPE_CHECKING

from shared.envs.bag import MAX_BLOWS
from shared.envs.config import BAG_TASKS

if TYPE_CHECKING:
    from shared.evaluation.results import ResultsConfig, Row

BAG_CELL_SCHEMA = "dextairity.results.bag-cell/1"
BAG_COLUMNS = ("bag-train", "bag-small", "bag-yellow", "bag-blue")
"""Table III's columns: the training bag and the paper's three test bags."""
assert set(BAG_COLUMNS) == set(BAG_TASKS)


def _rows() -> tuple[Row, ...]:
    from shared.evaluation.results import Row

    return (
        Row("Shake", "shake"),
        Row("DextAIRity-fixed", "dextairity-fixed"),
        Row("DextAIRity", "dextairity", checkpoint="weights/bag-train"),
    )


BAG_ROWS = _rows()
"""Table III's rows in the paper's order: the learned row blows with the shipped bag network
(trained on bag-train only: weights/README.md)."""
BAG_ROW_OF = {r.key: r for r in BAG_ROWS}


def bag_nets(row: Row) -> dict[str, dict[str, str]]:
    """The SHA-256 of the row's network (of its tensors, as Table I's cells hash theirs)."""
    if not row.checkpoint:
        return {}
    from shared.evaluation.results import ROOT
    from shared.learning.learner import _tensors_sha256, read_tensors

    return {"checkpoint": {"bag": _tensors_sha256(read_tensors(ROOT / row.checkpoint, "nets"))}}


def bag_cell_config(cfg: ResultsConfig, row: Row, task: str) -> dict[str, object]:
    from shared.sim.bag import BAG_THRUST, BagAirConfig

    seeds = cfg.seeds()
    return {
        "task": task, "method": row.method, "row": row.name, "key": row.key,
        "policy": row.policy, "thrust": BAG_THRUST, "air": asdict(BagAirConfig()),
        "max_blows": 1 if cfg.quick else MAX_BLOWS, "split": cfg.split,
        "seeds": [seeds.start, seeds.stop], "episodes": len(seeds),
        "checkpoint": row.checkpoint,
    }  # fmt: skip


def run_bag_cell(
    cfg: ResultsConfig, row: Row, task: str, progress: bool = True
) -> dict[str, object]:
    """Run one bag cell's episodes and write its file; returns what it wrote."""
    from shared.evaluation.bag_eval import BagEvalConfig, run_bag_eval
    from shared.evaluation.results import ROOT, cell_path, write_cell
    from shared.provenance import commit, machine

    work = cfg.folder_of(task) / "work" / f"{task}__{row.key}"
    seeds = cfg.seeds()
    conf = bag_cell_config(cfg, row, task)
    ecfg = BagEvalConfig(
        bags=(task,), methods=(row.method,), episodes=len(seeds), seed=seeds.start,
        workers=cfg.workers, max_blows=conf["max_blows"], out=str(work),
        checkpoint=str(ROOT / row.checkpoint) if row.checkpoint else None,
        allow_test=cfg.split == "test",
    )  # fmt: skip
    t0 = time.time()
    (result,) = run_bag_eval(ecfg, progress=progress)
    cell = {
        "schema": BAG_CELL_SCHEMA,
        "config": conf,
        "commit": commit(),
        "nets_sha256": bag_nets(row),
        "machine": machine(),
        "time_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "wall_s": time.time() - t0,
        "per_episode": result["per_episode"],
    }
    write_cell(cell_path(cfg.folder_of(task), task, row.key), cell)
    shutil.rmtree(work, ignore_errors=True)
    return cell


_EPISODE_KEYS = ("seed", "threshold", "areas", "actions", "success", "opened_at",
                 "normalized_area", "cpu_s")  # fmt: skip


def check_bag_cell(cell: dict, where: str = "cell") -> None:
    """Raise ValueError naming the field when ``cell`` is not a bag cell file."""
    if cell.get("schema") != BAG_CELL_SCHEMA:
        raise ValueError(f"{where}: schema = {cell.get('schema')!r}: expected {BAG_CELL_SCHEMA!r}")
    for key in ("config", "commit", "nets_sha256", "per_episode"):
        if key not in cell:
            raise ValueError(f"{where}: no {key!r}")
    for key in ("task", "method", "row", "policy", "max_blows", "split", "seeds"):
        if key not in cell["config"]:
            raise ValueError(f"{where}: config has no {key!r}")
    if not cell["per_episode"]:
        raise ValueError(f"{where}: per_episode is empty")
    for i, e in enumerate(cell["per_episode"]):
        for key in _EPISODE_KEYS:
            if key not in e:
                raise ValueError(f"{where}: per_episode[{i}] has no {key!r}")
        if not e["areas"] or not all(
            isinstance(a, int | float) and math.isfinite(a) and a >= 0 for a in e["areas"]
        ):
            raise ValueError(f"{where}: per_episode[{i}].areas = {e['areas']!r}: expected one "
                             "finite area (m^2) per blow")  # fmt: skip


def _episode(e: dict) -> dict:
    """An episode's success, first open blow and normalised area computed again from its
    areas and threshold: the table is what the measurements say."""
    thr, areas = float(e["threshold"]), [float(a) for a in e["areas"]]
    opened = next((k + 1 for k, a in enumerate(areas) if a >= thr), None)
    return e | {"success": opened is not None, "opened_at": opened,
                "normalized_area": min(areas[-1] / thr, 1.0)}  # fmt: skip


def render_table3_cells(out: Path, cells: list[dict]) -> list[str]:
    """OUT/table3.md, OUT/table3.png and OUT/results.json from the bag cells; the files."""
    from shared.evaluation.bag_eval import plot_success, summarise_bag, table3_markdown

    if not cells:
        return []
    by = {(c["config"]["task"], c["config"]["key"]): c for c in cells}
    rows = []
    for r in BAG_ROWS:
        for t in BAG_COLUMNS:
            if (t, r.key) in by:
                c = by[(t, r.key)]
                rows.append(summarise_bag(t, r.method, [_episode(e) for e in c["per_episode"]]))
    splits = sorted({f"{c['config']['split']} seeds {c['config']['seeds'][0]}-"
                     f"{c['config']['seeds'][1] - 1}" for c in cells})  # fmt: skip
    commits = sorted({c["commit"] for c in cells})
    head = ["# Table III (generated by `dextairity results`; do not edit)", "",
            f"Seeds: {'; '.join(splits)}. Code: {', '.join(commits)}. Simulated bags; the "
            "learned row is trained on bag-train only.", "",
            "## Success rate / normalised area", ""]  # fmt: skip
    cost = ["", "## Cells", "", "| bag | method | blows at most | episodes | CPU-s per episode | "
            "network (SHA-256, first 12) |", "|---|---|---|---|---|---|"]  # fmt: skip
    for s in rows:
        c = by[(s["bag"], s["method"])]
        nets = ", ".join(f"{n} {h[:12]}" for v in c["nets_sha256"].values()
                         for n, h in v.items()) or "none"  # fmt: skip
        cost.append(f"| {s['bag']} | {s['method']} | {c['config']['max_blows']} | "
                    f"{s['episodes']} | {s['cpu_s_per_episode']:.2f} | {nets} |")  # fmt: skip
    md = out / "table3.md"
    md.write_text("\n".join(head) + "\n" + table3_markdown(rows) + "\n".join(cost) + "\n")
    png = out / "table3.png"
    plot_success(rows, png)
    summary = {
        "results": [{k: v for k, v in s.items() if k != "per_episode"} for s in rows],
        "cells": {f"{t}__{k}": {"commit": c["commit"], "nets_sha256": c["nets_sha256"],
                                "config": c["config"]} for (t, k), c in by.items()},
    }  # fmt: skip
    js = out / "results.json"
    js.write_text(json.dumps(summary, indent=1))
    return [str(md), str(png), str(js)]

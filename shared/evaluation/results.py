"""``dextairity results``: Table I (and Table III: ``shared.evaluation.table3``) from nothing but
the code and the shipped weights, on the test split, one JSON file per cell, and the tables and
plots rendered from those files.

Usage::

    run_results(ResultsConfig())                               # the full Table I (test seeds)
    run_results(ResultsConfig(quick=True, out="results_quick"))  # a smoke run (validation seeds)
    render(Path("docs/results/table1"))                        # tables and plots from the cells

A *cell* is one row (a method and the networks it acts with) on one column (a cloth). Its file,
``OUT/cells/TASK__METHOD.json``, holds every episode (``per_episode``: seed, coverage after
every step, after every blow step, the held coverage before each blow, whether the policy
stopped or the episode ended early, CPU and robot seconds), the full config (task, method,
policy, contact model, grip, resolution, thrust, bending, spacing, stop, steps, split and seeds, the
networks' folders), the code's ``commit`` and the SHA-256 of every network used
(``nets_sha256``). A cell whose file already holds the same config and networks is not run
again (the command resumes cell by cell; ``fresh`` reruns), and a cloth cell cut short keeps
the episodes its run logged (``OUT/work/TASK__METHOD/episodes.jsonl``, used only where that
folder's ``cell.json`` stamp holds the same config and networks; the cell then records
``resumed``: how many, and the commit that ran them). The tables (``OUT/table1.md``) and
the coverage-vs-step plot (``OUT/table1.png``, one panel per cloth, as the paper's Fig. 7) are
computed from the cell files alone, so what they show is what the episodes say.

A bag column (``table3.BAG_COLUMNS``) has Table III's rows (shake, the fixed blow, the learned
bag network); its cells go to ``docs/results/table3`` (or OUT) with ``table3.md``, ``table3.png``
and ``results.json``.

Rows without a shipped network (the learned-blow DextAIRity row until its export is in
weights/) are listed as missing, with the folder they need, not run.
"""

from __future__ import annotations

import contextlib
import json
import math
import shutil
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
from tqdm import tqdm

from shared.envs.config import MAX_STEPS, EnvConfig
from shared.options import opt
from shared.seeds import TEST, VALIDATION
from shared.sim.catalog import RECT_KINDS, RECT_MODELS
from shared.validation import check_choice, check_range

ROOT = Path(__file__).resolve().parents[2]
"""The code tree: shipped weights are looked up in ROOT/weights."""
CELL_SCHEMA = "dextairity.results.cell/1"


@dataclass(frozen=True)
class Row:
    name: str
    """The paper's row name."""
    method: str
    checkpoint: str | None = None
    """The export the method acts with (relative to the code tree)."""
    grasp_checkpoint: str | None = None
    """The export whose grasp network the method grasps with (its own blow or fling kept)."""
    stop: bool = False
    """The learned policy may end an episode (every learned row of the paper can)."""
    key: str = ""
    """The row's name on the command line and in its cells' files (none: its method)."""

    def __post_init__(self) -> None:
        if not self.key:
            object.__setattr__(self, "key", self.method)

    @property
    def policy(self) -> str:
        if self.checkpoint:
            return "learned"
        return "learned grasp" if self.grasp_checkpoint else "heuristic"


ROWS = (
    Row("Pick&Place", "pick-place", checkpoint="weights/pick-place-normal-rect", stop=True),
    Row("FlingBot", "flingbot", checkpoint="weights/flingbot-normal-rect", stop=True),
    Row("FlingBot+", "flingbot-plus", grasp_checkpoint="weights/grasp-flingbot-plus-normal-rect",
        stop=True),
    Row("DextAIRity-fixed", "dextairity-fixed", grasp_checkpoint="weights/grasp-normal-rect",
        stop=True),
    Row("DextAIRity", "dextairity", checkpoint="weights/dextairity-xlarge-rect", stop=True),
    Row("DextAIRity-fixed, DextAIRity's grasp", "dextairity-fixed",
        grasp_checkpoint="weights/dextairity-xlarge-rect", stop=True,
        key="dextairity-fixed-same-grasp"),
)  # fmt: skip
"""Table I's rows, in the paper's order, and an ablation: DextAIRity's own grasp network with
the fixed blow (what the learned blow adds, the grasp held the same). Pick&Place and FlingBot
act with their own networks, trained from scratch on normal-rect (weights/README.md)."""
PAIRS = (("dextairity", "dextairity-fixed-same-grasp"), ("dextairity", "dextairity-fixed"))
"""Rows compared episode by episode (the same seeds) in the table's paired section."""
COLUMNS = ("large-rect", "xlarge-rect", "shirt", "dress")
"""Table I's columns."""
ROW_OF = {r.key: r for r in ROWS}
PAPER_TABLE_I = {
    "pick-place": {"large-rect": (45.9, 14.4), "xlarge-rect": (36.9, 11.1),
                   "shirt": (35.7, 11.5), "dress": (32.5, 9.1)},
    "flingbot": {"large-rect": (92.6, 61.1), "xlarge-rect": (58.8, 32.9),
                 "shirt": (59.6, 35.4), "dress": (49.1, 25.6)},
    "flingbot-plus": {"large-rect": (100.0, 68.6), "xlarge-rect": (58.6, 32.7),
                      "shirt": (65.4, 41.2), "dress": (51.2, 27.7)},
    "dextairity-fixed": {"large-rect": (86.1, 54.6), "xlarge-rect": (79.9, 54.0),
                         "shirt": (67.8, 43.5), "dress": (65.9, 42.4)},
    "dextairity": {"large-rect": (96.6, 65.1), "xlarge-rect": (97.1, 71.3),
                   "shirt": (74.6, 50.3), "dress": (72.4, 48.9)},
}  # fmt: skip
"""The paper's Table I (simulation): final / delta coverage, %, per row key and cloth (its
FlingBot+ is the edge-coincident grasp with the fling; it has no same-grasp ablation row)."""


def model_row(row: Row, model: str) -> Row:
    """``row`` as it acts at the rectangles' cloth ``model`` (catalog.RECT_MODELS): as is, or
    with the networks trained at that model, every folder + ``-MODEL``
    (weights/dextairity-xlarge-rect-paper: the same networks continued at ``paper``)."""
    if model == "as-is":
        return row
    suffix = f"-{model}"
    return replace(
        row,
        checkpoint=row.checkpoint and row.checkpoint + suffix,
        grasp_checkpoint=row.grasp_checkpoint and row.grasp_checkpoint + suffix,
    )


def _bag():
    from shared.evaluation import table3

    return table3


def rows_of(task: str, model: str = "as-is") -> dict[str, Row]:
    """The rows a column has: Table I's for a cloth (at the rectangles' cloth ``model``),
    Table III's for a bag."""
    if task in _bag().BAG_COLUMNS:
        return _bag().BAG_ROW_OF
    return {k: model_row(r, model) for k, r in ROW_OF.items()}


def _all_keys() -> tuple[str, ...]:
    return tuple(dict.fromkeys([*ROW_OF, *_bag().BAG_ROW_OF]))


@dataclass(frozen=True)
class ResultsConfig:
    out: str | None = opt(None, metavar="DIR")
    """Where the cells, tables and plots go (none: docs/results/table1, or results_quick with
    --quick)."""
    episodes: int = opt(50)
    """Episodes per cell."""
    split: str = opt("test", choices=("test", "validation"))
    """The seeds: the test split (only this command evaluates there) or validation."""
    workers: int = opt(2)
    """Worker processes."""
    tasks: tuple[str, ...] = opt((*COLUMNS, *_bag().BAG_COLUMNS), flag="--task",
                                 choices=(*COLUMNS, *_bag().BAG_COLUMNS))  # fmt: skip
    """The columns to run: Table I's cloths and Table III's bags."""
    methods: tuple[str, ...] = opt(_all_keys(), flag="--method", choices=_all_keys())
    """The rows to run (each on the columns that have it: shake only on bags, the cloth
    baselines only on cloths)."""
    quick: bool = opt(False)
    """A smoke run on validation seeds: 2 episodes per cell, of 1 step at resolution 16 (a
    cloth) or of 1 blow (a bag)."""
    fresh: bool = opt(False)
    """Run every chosen cell again, even where its file holds the same config."""
    render_only: bool = opt(False, flag="--render")
    """Only render the tables and plots from the cell files already in OUT."""
    model: str = opt("as-is", choices=tuple(RECT_MODELS))
    """The rectangles' cloth model: as-is (40 particles a side, 50 uN m) or paper (1 cm
    spacing, 5 uN m: crumpled as the paper's, 4-9x the CPU), whose cells go to
    docs/results/table1_paper and act with the networks trained at it (each row's folders
    with -paper). Rectangle columns only (the default narrows to them); --quick takes only
    its fabric (resolution 16)."""

    def __post_init__(self) -> None:
        check_range("episodes", self.episodes, lo=2, hi=100_000)
        check_range("workers", self.workers, lo=1, hi=256)
        check_choice("model", self.model, RECT_MODELS)
        if self.model != "as-is":
            other = [t for t in self.tasks if t not in RECT_KINDS]
            if other and self.tasks == ResultsConfig.tasks:  # the default: its rectangles
                object.__setattr__(self, "tasks", tuple(t for t in self.tasks
                                                        if t in RECT_KINDS))  # fmt: skip
            elif other:
                raise ValueError(
                    f"tasks {other} with model = {self.model!r}: the cloth model is the "
                    f"rectangles' (expected tasks among {[t for t in COLUMNS if t in RECT_KINDS]})"
                )
        if not self.tasks:
            raise ValueError("tasks is empty: expected at least one of " + str(list(COLUMNS)))
        if not self.methods:
            raise ValueError("methods is empty: expected at least one of " + str(_all_keys()))
        if not self.cells():
            raise ValueError(
                f"methods {list(self.methods)} on tasks {list(self.tasks)}: no cell (shake is a "
                "bag method; pick-place, flingbot and flingbot-plus are cloth methods)"
            )
        if self.quick and self.split == "test":
            object.__setattr__(self, "split", "validation")  # a smoke run never sees test seeds

    def cells(self) -> list[tuple[Row, str]]:
        """The chosen (row, column) pairs that exist."""
        by_task = {t: rows_of(t, self.model) for t in self.tasks}
        return [(by_task[t][m], t) for t in self.tasks for m in self.methods if m in by_task[t]]

    def folder_of(self, task: str) -> Path:
        """Where a column's cells and table go: OUT, or docs/results/table1 (cloths) or
        docs/results/table3 (bags), or results_quick with --quick."""
        if self.out is not None:
            return Path(self.out)
        if self.quick:
            return Path("results_quick")
        if task in _bag().BAG_COLUMNS:
            return ROOT / "docs" / "results" / "table3"
        suffix = "" if self.model == "as-is" else f"_{self.model}"
        return ROOT / "docs" / "results" / f"table1{suffix}"

    @property
    def folders(self) -> list[Path]:
        return list(dict.fromkeys(self.folder_of(t) for t in self.tasks))

    @property
    def n(self) -> int:
        return 2 if self.quick else self.episodes

    @property
    def max_steps(self) -> int:
        return 1 if self.quick else MAX_STEPS

    def env(self, task: str) -> EnvConfig:
        model = dict(RECT_MODELS[self.model]) if task in RECT_KINDS else {}
        if self.quick:
            model.pop("spacing", None)
            return EnvConfig(task=task, resolution=16, **model)
        return EnvConfig(task=task, **model)

    def seeds(self) -> range:
        start = (TEST if self.split == "test" else VALIDATION).start
        return range(start, start + self.n)


def cell_path(out: Path, task: str, method: str) -> Path:
    return out / "cells" / f"{task}__{method}.json"


def _nets(row: Row) -> dict[str, dict[str, str]]:
    from shared.learning.learner import net_hashes

    pairs = (("checkpoint", row.checkpoint), ("grasp_checkpoint", row.grasp_checkpoint))
    return {name: net_hashes(ROOT / path) for name, path in pairs if path}


ADDED_DEFAULTS = {"bending": None, "spacing": None, "model": "as-is"}
"""Cell config fields added after cells were written, with the value those cells ran at."""


def cell_config(cfg: ResultsConfig, row: Row, task: str) -> dict[str, object]:
    env = cfg.env(task)
    seeds = cfg.seeds()
    return {
        "task": task, "method": row.method, "row": row.name, "key": row.key,
        "policy": row.policy,
        "contact": env.contact, "grip": env.grip, "resolution": env.resolution,
        "thrust": env.thrust, "bending": env.bending, "spacing": env.spacing,
        "model": cfg.model, "stop": row.stop,
        "max_steps": cfg.max_steps,
        "split": cfg.split, "seeds": [seeds.start, seeds.stop], "episodes": len(seeds),
        "checkpoint": row.checkpoint, "grasp_checkpoint": row.grasp_checkpoint,
    }  # fmt: skip


def missing_networks(row: Row) -> list[str]:
    """The shipped folders ``row`` needs that are not in ROOT/weights."""
    need = [p for p in (row.checkpoint, row.grasp_checkpoint) if p]
    return [p for p in need if not (ROOT / p / "state.json").is_file()]


def _episode_record(ep: dict[str, object]) -> dict[str, object]:
    keep = ("seed", "coverage", "blows", "held", "stopped", "ended", "cpu_s", "robot_s")
    rec = {k: ep[k] for k in keep if k in ep}
    rec["ended_early"] = bool(ep.get("ended")) and not ep.get("stopped")
    return rec


def run_cell(cfg: ResultsConfig, row: Row, task: str, progress: bool = True) -> dict[str, object]:
    """Run one cell's episodes and write its file; returns what it wrote."""
    from shared.evaluation.evaluate import EvalConfig, run_eval
    from shared.provenance import commit, machine

    out = cfg.folder_of(task)
    work = out / "work" / f"{task}__{row.key}"
    seeds = cfg.seeds()
    keep, since = _resumable(work, cfg, row, task)
    if keep:
        print(f"{task}/{row.key}: {len(keep)} of {len(seeds)} episodes kept from an "
              f"interrupted run of the same config and networks ({work})", flush=True)  # fmt: skip
    ecfg = EvalConfig(
        methods=(row.method,), env=cfg.env(task), episodes=len(seeds), seed=seeds.start,
        workers=cfg.workers, out=str(work), max_steps=cfg.max_steps, stop=row.stop,
        checkpoint=str(ROOT / row.checkpoint) if row.checkpoint else None,
        grasp_checkpoint=str(ROOT / row.grasp_checkpoint) if row.grasp_checkpoint else None,
        allow_test=cfg.split == "test",
    )  # fmt: skip
    t0 = time.time()
    (result,) = run_eval(ecfg, progress=progress, keep=keep)
    cell = {
        "schema": CELL_SCHEMA,
        "config": cell_config(cfg, row, task),
        "commit": commit(),
        "nets_sha256": _nets(row),
        "machine": machine(),
        "time_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "wall_s": time.time() - t0,
        "per_episode": [_episode_record(e) for e in result["per_episode"]],
    }
    if keep:  # wall_s is this run's; the kept episodes' CPU-s are their own
        cell["resumed"] = {"episodes": len(keep), "commit": since}
    write_cell(cell_path(out, task, row.key), cell)
    shutil.rmtree(work, ignore_errors=True)
    return cell


def _resumable(
    work: Path, cfg: ResultsConfig, row: Row, task: str
) -> tuple[list[dict[str, object]], str]:
    """The episodes an interrupted run of this cell logged in ``work`` (its episodes.jsonl),
    with the commit that started it, when its stamp (work/cell.json: the config and the
    networks' hashes) is this cell's; otherwise none, and ``work`` is started afresh."""
    from shared.provenance import commit

    stamp = work / "cell.json"
    ident = {"config": cell_config(cfg, row, task), "nets_sha256": _nets(row)}
    keep: list[dict[str, object]] = []
    since = commit()
    try:
        have = json.loads(stamp.read_text())
    except (OSError, json.JSONDecodeError):
        have = None
    if have is not None and {k: have.get(k) for k in ident} == ident:
        since = have.get("commit", since)
        with contextlib.suppress(OSError):
            for line in (work / "episodes.jsonl").read_text().splitlines():
                try:
                    keep.append(json.loads(line))  # run_eval keeps the cell's own
                except json.JSONDecodeError:
                    break  # the line being written when the run was cut short
    else:
        shutil.rmtree(work, ignore_errors=True)
        work.mkdir(parents=True, exist_ok=True)
        stamp.write_text(json.dumps({**ident, "commit": since}, indent=1))
    return keep, since


def write_cell(path: Path, cell: dict[str, object]) -> None:
    """Write a cell file whole or not at all (a cut-short run never leaves half a cell)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(cell, indent=1))
    tmp.replace(path)


def _is_bag(task: str) -> bool:
    return task in _bag().BAG_COLUMNS


def _up_to_date(cfg: ResultsConfig, row: Row, task: str) -> bool:
    path = cell_path(cfg.folder_of(task), task, row.key)
    if cfg.fresh or not path.is_file():
        return False
    try:
        cell = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return False
    have = cell.get("config", {})
    if _is_bag(task):
        want, nets = _bag().bag_cell_config(cfg, row, task), _bag().bag_nets(row)
    else:  # a cell written before a config field existed ran at that field's default
        want, nets, have = cell_config(cfg, row, task), _nets(row), {**ADDED_DEFAULTS, **have}
    return have == want and cell.get("nets_sha256") == nets


def run_results(cfg: ResultsConfig, progress: bool = True) -> dict[str, object]:
    """Run the chosen cells that are not up to date, then render. Returns what ran, what was
    kept, what is missing, and the rendered files."""
    ran, kept, missing = [], [], {}
    if not cfg.render_only:
        todo = []
        for row, task in cfg.cells():
            name = f"{task}/{row.key}"
            if missing_networks(row):
                missing[name] = missing_networks(row)
            elif _up_to_date(cfg, row, task):
                kept.append(name)
            else:
                todo.append((row, task))
        bar = tqdm(todo, desc="results", unit="cell", disable=not progress)
        for row, task in bar:
            bar.set_postfix_str(f"{task} {row.name}")
            if _is_bag(task):
                _bag().run_bag_cell(cfg, row, task, progress=progress)
            else:
                run_cell(cfg, row, task, progress=progress)
            ran.append(f"{task}/{row.key}")
        bar.close()
    files = []
    for out in cfg.folders:
        out.mkdir(parents=True, exist_ok=True)
        if (out / "work").is_dir() and not any((out / "work").iterdir()):
            (out / "work").rmdir()  # the cells' scratch folders, all done
        files += render(out)
    return {"ran": ran, "kept": kept, "missing": missing, "files": files}


# ------------------------------------------------------------------------------ rendering
def read_cells(out: Path, bags: bool = False) -> list[dict[str, object]]:
    """Every cell file in OUT/cells of Table I (``bags``: of Table III), each checked against
    its schema (a bad file names itself)."""
    cells = []
    for p in sorted((out / "cells").glob("*.json")):
        cell = json.loads(p.read_text())
        if cell.get("schema") == _bag().BAG_CELL_SCHEMA:
            _bag().check_bag_cell(cell, str(p))
            if bags:
                cells.append(cell)
            continue
        check_cell(cell, str(p))
        if not bags:
            cells.append(cell)
    return cells


def check_cell(cell: dict, where: str = "cell") -> None:
    """Raise ValueError naming the field when ``cell`` is not a cell file of CELL_SCHEMA."""
    if cell.get("schema") != CELL_SCHEMA:
        raise ValueError(f"{where}: schema = {cell.get('schema')!r}: expected {CELL_SCHEMA!r}")
    for key in ("config", "commit", "nets_sha256", "per_episode"):
        if key not in cell:
            raise ValueError(f"{where}: no {key!r}")
    for key in ("task", "method", "row", "policy", "contact", "grip", "resolution", "stop",
                "split", "seeds", "max_steps"):  # fmt: skip
        if key not in cell["config"]:
            raise ValueError(f"{where}: config has no {key!r}")
    if not cell["per_episode"]:
        raise ValueError(f"{where}: per_episode is empty")
    for i, e in enumerate(cell["per_episode"]):
        for key in ("seed", "coverage", "blows", "stopped", "ended_early", "cpu_s"):
            if key not in e:
                raise ValueError(f"{where}: per_episode[{i}] has no {key!r}")
        if not e["coverage"] or not all(
            isinstance(c, int | float) and math.isfinite(c) for c in e["coverage"]
        ):
            raise ValueError(f"{where}: per_episode[{i}].coverage = {e['coverage']!r}: "
                             "expected finite coverages, the start first")  # fmt: skip


def cell_summary(cell: dict) -> dict[str, object]:
    from shared.evaluation.evaluate import summarise

    c = cell["config"]
    eps = [  # final and delta from the coverages, so the table is what the episodes say
        e | {"final": e["coverage"][-1], "delta": e["coverage"][-1] - e["coverage"][0],
             "held": e.get("held", []), "robot_s": e.get("robot_s", 0.0),
             "ended": e.get("ended", "")}
        for e in cell["per_episode"]
    ]  # fmt: skip
    s = summarise(c["method"], c["task"], eps, c["policy"])
    start = [e["coverage"][0] for e in eps]
    s["start_coverage"] = {"mean": float(np.mean(start)), "n": len(start)}
    return s


def _ci(s: dict) -> str:
    m, (lo, hi) = s["mean"], s["ci95"]
    if not math.isfinite(lo):
        return f"{100 * m:.1f}"
    return f"{100 * m:.1f} [{100 * lo:.1f}, {100 * hi:.1f}]"


def render(out: Path) -> list[str]:
    """The tables and plots of the cells in OUT/cells: table1.md and table1.png (cloths),
    table3.md, table3.png and results.json (bags); returns the files written."""
    files = _bag().render_table3_cells(out, read_cells(out, bags=True))
    cells = read_cells(out)
    if not cells:
        return files
    by = {(c["config"]["task"], c["config"].get("key", c["config"]["method"])):
          (c, cell_summary(c)) for c in cells}  # fmt: skip
    tasks = [t for t in COLUMNS if any(k[0] == t for k in by)]
    rows = [r for r in ROWS if any(k[1] == r.key for k in by)]
    lines = ["# Table I (generated by `dextairity results`; do not edit)", ""]
    splits = sorted({f"{c['config']['split']} seeds {c['config']['seeds'][0]}-"
                     f"{c['config']['seeds'][1] - 1}" for c in cells})  # fmt: skip
    commits = sorted({c["commit"] for c in cells})
    models = sorted({c["config"].get("model", "as-is") for c in cells})
    lines += [f"Seeds: {'; '.join(splits)}. Code: {', '.join(commits)}. The rectangles' cloth "
              f"model: {', '.join(models)} (catalog.RECT_MODELS).", ""]  # fmt: skip
    for title, key in (("Final coverage", "final_coverage"), ("Delta coverage", "delta_coverage")):
        lines += [f"## {title} (%, mean [95% interval], episodes per cell in brackets)", ""]
        lines.append("| method | policy | " + " | ".join(tasks) + " |")
        lines.append("|---|---|" + "---|" * len(tasks))
        for r in rows:
            cellv = []
            for t in tasks:
                hit = by.get((t, r.key))
                cellv.append("—" if hit is None else f"{_ci(hit[1][key])} ({hit[1]['episodes']})")
            lines.append(f"| {r.name} | {r.policy} | " + " | ".join(cellv) + " |")
        lines.append("")
    lines += ["## Start coverage (%, mean: the crumpled piles)", ""]
    lines.append("| method | " + " | ".join(tasks) + " |")
    lines.append("|---|" + "---|" * len(tasks))
    for r in rows:
        vals = [
            "—" if (t, r.key) not in by
            else f"{100 * by[(t, r.key)][1]['start_coverage']['mean']:.1f}"
            for t in tasks
        ]  # fmt: skip
        lines.append(f"| {r.name} | " + " | ".join(vals) + " |")
    lines.append("")
    lines += _paper_section(rows, tasks)
    gain_rows = [(r, t) for r in rows for t in tasks
                 if (t, r.key) in by and by[(t, r.key)][1]["gain_per_blow_step"]]  # fmt: skip
    if gain_rows:
        lines += ["## Coverage gain per blow step (points, mean [95% interval], every grasp)", ""]
        k = len(by[(gain_rows[0][1], gain_rows[0][0].key)][1]["gain_per_blow_step"])
        lines.append("| method | cloth | " + " | ".join(f"blow {i + 1}" for i in range(k)) + " |")
        lines.append("|---|---|" + "---|" * k)
        for r, t in gain_rows:
            g = by[(t, r.key)][1]["gain_per_blow_step"]
            lines.append(f"| {r.name} | {t} | " + " | ".join(_ci(x) for x in g) + " |")
        lines.append("")
    paired = paired_differences(by, tasks)
    if paired:
        lines += ["## Paired differences (final coverage, points, the same seeds: mean [95% "
                  "interval])", ""]  # fmt: skip
        lines.append("| cloth | row | minus row | episodes | difference |")
        lines.append("|---|---|---|---|---|")
        for p in paired:
            lines.append(f"| {p['task']} | {p['a']} | {p['b']} | {p['n']} | "
                         f"{100 * p['mean']:+.1f} [{100 * p['ci95'][0]:+.1f}, "
                         f"{100 * p['ci95'][1]:+.1f}] |")  # fmt: skip
        lines.append("")
    lines += ["## Cells", "", "| cloth | method | contact | grip | resolution | stop | "
              "episodes | CPU-s per episode | networks (SHA-256, first 12) |",
              "|---|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for t in tasks:
        for r in rows:
            if (t, r.key) not in by:
                continue
            c, s = by[(t, r.key)]
            cc = c["config"]
            nets = ", ".join(f"{k}: " + "/".join(f"{n} {h[:12]}" for n, h in v.items())
                             for k, v in c["nets_sha256"].items()) or "none"  # fmt: skip
            lines.append(f"| {t} | {r.name} | {cc['contact']} | {cc['grip']} | "
                         f"{cc['resolution']} | {cc['stop']} | {s['episodes']} | "
                         f"{s['cpu_s_per_episode']:.1f} | {nets} |")  # fmt: skip
    md = out / "table1.md"
    md.write_text("\n".join(lines) + "\n")
    png = out / "table1.png"
    _plot(by, tasks, rows, png)
    return [str(md), str(png), *files]


def _paper_section(rows: list[Row], tasks: list[str]) -> list[str]:
    """The paper's Table I for the rows and cloths present, its start (final minus delta)
    beside, to read the tables above against."""
    have = [r for r in rows if r.key in PAPER_TABLE_I]
    if not have:
        return []
    lines = ["## The paper's Table I (%, final / delta, its start = final - delta in brackets)", ""]
    lines += ["| method | " + " | ".join(tasks) + " |", "|---|" + "---|" * len(tasks)]
    for r in have:
        vals = []
        for t in tasks:
            final, delta = PAPER_TABLE_I[r.key][t]
            vals.append(f"{final:.1f} / {delta:.1f} ({final - delta:.1f})")
        lines.append(f"| {r.name} | " + " | ".join(vals) + " |")
    return [*lines, ""]


def paired_differences(by: dict, tasks: list[str]) -> list[dict[str, object]]:
    """For each of PAIRS present on a cloth with the same seeds: the mean per-episode
    difference of final coverage and its 95% interval (1.96 standard errors)."""
    from shared.evaluation.evaluate import mean_ci95

    out = []
    for t in tasks:
        for a, b in PAIRS:
            if (t, a) not in by or (t, b) not in by:
                continue
            ea, eb = by[(t, a)][0]["per_episode"], by[(t, b)][0]["per_episode"]
            fa = {e["seed"]: e["coverage"][-1] for e in ea}
            fb = {e["seed"]: e["coverage"][-1] for e in eb}
            seeds = sorted(set(fa) & set(fb))
            if len(seeds) < 2:
                continue
            st = mean_ci95([fa[x] - fb[x] for x in seeds])
            out.append({"task": t, "a": ROW_OF[a].name, "b": ROW_OF[b].name, "n": len(seeds),
                        "mean": st["mean"], "ci95": st["ci95"]})  # fmt: skip
    return out


def _plot(by: dict, tasks: list[str], rows: list[Row], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(tasks), figsize=(3.6 * len(tasks), 3.4), dpi=110,
                             squeeze=False, sharey=True)  # fmt: skip
    handles = {}  # a row's colour is its own in every panel; the legend names every row
    for ax, t in zip(axes[0], tasks, strict=True):
        for i, r in enumerate(rows):
            if (t, r.key) in by:
                c, s = by[(t, r.key)]
                y = 100 * np.asarray(s["coverage_per_step"])[: c["config"]["max_steps"] + 1]
                (handles[r.name],) = ax.plot(range(len(y)), y, marker="o", color=f"C{i}",
                                             label=r.name)  # fmt: skip
        ax.set_title(t, fontsize=10)
        ax.set_xlabel("interaction step")
        ax.grid(alpha=0.3)
        ax.set_ylim(0, 105)
    axes[0][0].set_ylabel("coverage (%)")
    axes[0][-1].legend([handles[r.name] for r in rows if r.name in handles],
                       [r.name for r in rows if r.name in handles], fontsize=8)  # fmt: skip
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)

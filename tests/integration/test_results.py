"""`dextairity results` as a user runs it: real episodes into cell files, tables computed from
them. Only --quick, on validation seeds: no test ever touches the test split."""

from __future__ import annotations

import contextlib
import json
import subprocess
import sys
from pathlib import Path

import pytest

from shared.evaluation.results import (
    ROW_OF,
    ResultsConfig,
    Row,
    _up_to_date,
    cell_path,
    check_cell,
    missing_networks,
    read_cells,
)
from shared.seeds import VALIDATION
from shared.sim.catalog import PAPER_BENDING, RECT_MODELS

pytestmark = [pytest.mark.integration, pytest.mark.slow]


def results(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "services.cli", "results", "--quiet", *args],
        capture_output=True, text=True, timeout=900,
    )  # fmt: skip


def test_results_quick_writes_cells_resumes_and_renders_what_the_episodes_say(
    tmp_path: Path,
) -> None:
    out = tmp_path / "t1"
    flags = ["--quick", "--task", "large-rect", "--method", "flingbot", "--method",
             "dextairity-fixed", "--workers", "1", "--out", str(out)]  # fmt: skip
    res = results(*flags)
    assert res.returncode == 0, res.stderr
    # A row whose network is not shipped is reported, not run.
    assert missing_networks(Row("X", "dextairity", checkpoint="weights/none")) == ["weights/none"]
    assert missing_networks(ROW_OF["dextairity-fixed"]) == []
    cells = read_cells(out)  # each validates against the schema
    assert {c["config"]["method"] for c in cells} == {"flingbot", "dextairity-fixed"}
    for c in cells:
        cfg = c["config"]
        assert cfg["split"] == "validation" and cfg["seeds"] == [VALIDATION.start,
                                                                VALIDATION.start + 2]  # fmt: skip
        assert [e["seed"] for e in c["per_episode"]] == list(range(*cfg["seeds"]))
        assert all(len(e["coverage"]) <= 2 and e["cpu_s"] > 0 for e in c["per_episode"])
        assert c["commit"] and c["machine"]["cores"] >= 1
    fixed = next(c for c in cells if c["config"]["method"] == "dextairity-fixed")
    assert fixed["config"]["policy"] == "learned grasp" and fixed["config"]["stop"] is True
    assert len(fixed["nets_sha256"]["grasp_checkpoint"]["grasp"]) == 64
    table = (out / "table1.md").read_text()
    assert "| FlingBot | learned |" in table and "| DextAIRity-fixed | learned grasp |" in table
    paper = table.split("## The paper's Table I")[1].split("##")[0]  # beside, its start too
    assert "| FlingBot | 92.6 / 61.1 (31.5) |" in paper
    assert "| DextAIRity-fixed | 86.1 / 54.6 (31.5) |" in paper
    fling = next(c for c in cells if c["config"]["method"] == "flingbot")
    assert fling["config"]["checkpoint"] == "weights/flingbot-normal-rect"
    assert len(fling["nets_sha256"]["checkpoint"]["fling"]) == 64
    assert (out / "table1.png").stat().st_size > 10_000

    # The same command again keeps every cell (same config, same networks) and runs nothing.
    again = results(*flags)
    assert again.returncode == 0, again.stderr
    assert "kept (same config and networks): large-rect/flingbot, large-rect/dextairity-fixed" in (
        again.stdout
    )
    # A cell written before its config had "bending" ran at the default fabric: kept; a cell
    # of another fabric is not (it runs again).
    path = out / "cells" / "large-rect__dextairity-fixed.json"
    cell = json.loads(path.read_text())
    assert cell["config"]["bending"] is None
    del cell["config"]["bending"]
    path.write_text(json.dumps(cell))
    assert "large-rect/flingbot, large-rect/dextairity-fixed" in results(*flags).stdout
    cell["config"]["bending"] = 1e-6
    path.write_text(json.dumps(cell))
    assert "kept (same config and networks): large-rect/flingbot\n" in results(*flags).stdout
    assert json.loads(path.read_text())["config"]["bending"] is None  # run again as configured

    # The table is computed from the episodes: edit one, re-render, the table moves.
    path = out / "cells" / "large-rect__flingbot.json"
    cell = json.loads(path.read_text())
    before = _final_cell(table, "FlingBot")
    for e in cell["per_episode"]:
        e["coverage"][-1] = 0.123
    path.write_text(json.dumps(cell))
    assert results("--render", "--out", str(out)).returncode == 0
    after = _final_cell((out / "table1.md").read_text(), "FlingBot")
    assert after != before and after.startswith("12.3")

    # A broken cell file is refused, naming the file and the field.
    del cell["per_episode"][0]["seed"]
    path.write_text(json.dumps(cell))
    bad = results("--render", "--out", str(out))
    assert bad.returncode != 0 and "per_episode[0] has no 'seed'" in bad.stderr
    with pytest.raises(ValueError, match="schema"):
        check_cell({"schema": "other"})


def _cut_short_after_one_episode(flags: list[str], log: Path) -> None:
    """Start ``dextairity results`` and kill it (SIGKILL, no clean-up) once one episode is
    in its cell's episodes.jsonl."""
    import os
    import signal
    import time

    proc = subprocess.Popen([sys.executable, "-m", "services.cli", "results", "--quiet", *flags],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            start_new_session=True)  # fmt: skip
    try:
        deadline = time.monotonic() + 600
        while not (log.is_file() and log.read_text().count("\n") >= 1):
            assert proc.poll() is None, proc.stderr.read().decode()
            assert time.monotonic() < deadline, "no episode logged within 600 s"
            time.sleep(0.02)
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()


def test_a_cell_cut_short_resumes_from_its_logged_episodes(tmp_path: Path) -> None:
    """A results run killed mid-cell loses nothing: the next run keeps the episodes its log
    holds (same config and networks, the stamp says) and runs only the rest; a log whose
    stamp is another config's is not used."""
    out = tmp_path / "t5"
    flags = ["--quick", "--task", "large-rect", "--method", "flingbot-plus", "--workers", "1",
             "--out", str(out)]  # fmt: skip
    work = out / "work" / "large-rect__flingbot-plus"
    _cut_short_after_one_episode(flags, work / "episodes.jsonl")
    assert not cell_path(out, "large-rect", "flingbot-plus").exists()
    (logged,) = [json.loads(x) for x in (work / "episodes.jsonl").read_text().splitlines()]
    stamp = json.loads((work / "cell.json").read_text())
    assert stamp["config"]["key"] == "flingbot-plus" and stamp["commit"]
    res = results(*flags)
    assert res.returncode == 0, res.stderr
    assert "large-rect/flingbot-plus: 1 of 2 episodes kept from an interrupted run" in res.stdout
    cell = json.loads(cell_path(out, "large-rect", "flingbot-plus").read_text())
    assert cell["resumed"] == {"episodes": 1, "commit": stamp["commit"]}
    got = {e["seed"]: e for e in cell["per_episode"]}
    assert sorted(got) == [VALIDATION.start, VALIDATION.start + 1]
    assert got[logged["seed"]]["coverage"] == logged["coverage"]  # kept, not run again
    assert got[logged["seed"]]["cpu_s"] == logged["cpu_s"]
    assert not work.exists()  # a finished cell leaves no scratch

    # Cut short again, then the stamp made another config's: the log is not trusted.
    cell_path(out, "large-rect", "flingbot-plus").unlink()
    _cut_short_after_one_episode(flags, work / "episodes.jsonl")
    stamp = json.loads((work / "cell.json").read_text())
    stamp["config"]["resolution"] = 24
    (work / "cell.json").write_text(json.dumps(stamp))
    res = results(*flags)
    assert res.returncode == 0, res.stderr
    assert "kept from an interrupted run" not in res.stdout
    assert "resumed" not in json.loads(cell_path(out, "large-rect", "flingbot-plus").read_text())


def _final_cell(table: str, row: str) -> str:
    """The first data cell of ``row`` in the final-coverage table."""
    final = table.split("## Final coverage")[1].split("##")[0]
    line = next(x for x in final.splitlines() if x.startswith(f"| {row} |"))
    return line.split("|")[3].strip()


def test_the_learned_blow_is_compared_with_the_fixed_blow_behind_the_same_grasp(
    tmp_path: Path,
) -> None:
    """The ablation row (DextAIRity's own grasp with the fixed blow) and the paired section:
    the difference is computed episode by episode over the seeds both rows ran."""
    out = tmp_path / "t2"
    res = results("--quick", "--task", "xlarge-rect", "--method", "dextairity", "--method",
                  "dextairity-fixed-same-grasp", "--workers", "1", "--out", str(out))  # fmt: skip
    assert res.returncode == 0, res.stderr
    cells = {c["config"]["key"]: c for c in read_cells(out)}
    a, b = cells["dextairity"], cells["dextairity-fixed-same-grasp"]
    assert b["config"]["method"] == "dextairity-fixed"
    assert b["nets_sha256"]["grasp_checkpoint"]["grasp"] == a["nets_sha256"]["checkpoint"]["grasp"]
    fa = {e["seed"]: e["coverage"][-1] for e in a["per_episode"]}
    fb = {e["seed"]: e["coverage"][-1] for e in b["per_episode"]}
    diff = sum(fa[s] - fb[s] for s in fa) / len(fa)
    table = (out / "table1.md").read_text()
    head = "| xlarge-rect | DextAIRity | DextAIRity-fixed, DextAIRity's"
    line = next(x for x in table.splitlines() if x.startswith(head))
    assert line.split("|")[5].strip().startswith(f"{100 * diff:+.1f}")


def test_results_runs_table_iii_cells_on_the_bags_and_renders_them_from_the_episodes(
    tmp_path: Path,
) -> None:
    """The bag columns: Table III's rows only (a cloth baseline has no bag cell), the learned
    row with the shipped bag network's hash, Table III and results.json computed from the
    cells' areas (an edited area moves the table)."""
    from shared.evaluation.table3 import BAG_CELL_SCHEMA

    out = tmp_path / "t3"
    flags = ["--quick", "--task", "bag-train", "--method", "shake", "--method", "dextairity",
             "--method", "flingbot", "--workers", "2", "--out", str(out)]  # fmt: skip
    res = results(*flags)
    assert res.returncode == 0, res.stderr[-3000:]
    cells = {c["config"]["method"]: c for c in read_cells(out, bags=True)}
    assert set(cells) == {"shake", "dextairity"} and read_cells(out) == []
    learned = cells["dextairity"]
    assert learned["schema"] == BAG_CELL_SCHEMA and learned["config"]["max_blows"] == 1
    assert learned["config"]["checkpoint"] == "weights/bag-train"
    assert len(learned["nets_sha256"]["checkpoint"]["bag"]) == 64
    for c in cells.values():
        assert [e["seed"] for e in c["per_episode"]] == [VALIDATION.start, VALIDATION.start + 1]
        assert all(len(e["areas"]) == 1 and e["cpu_s"] > 0 for e in c["per_episode"])
    summary = {r["method"]: r for r in json.loads((out / "results.json").read_text())["results"]}
    assert summary["shake"]["success_rate"]["mean"] == 0.0
    assert 0.0 < summary["dextairity"]["normalized_area"]["mean"] <= 1.0
    table = (out / "table3.md").read_text()
    assert "| shake | 0.00 [0.00, " in table and "Fig. 8" in table
    assert (out / "table3.png").stat().st_size > 1000
    again = results(*flags)
    assert "kept (same config and networks): bag-train/shake, bag-train/dextairity" in again.stdout

    # Every learned episode opened in the edited file: the table says 1.00.
    path = out / "cells" / "bag-train__dextairity.json"
    cell = json.loads(path.read_text())
    for e in cell["per_episode"]:
        e["areas"] = [2.0 * e["threshold"]]
    path.write_text(json.dumps(cell))
    assert results("--render", "--out", str(out)).returncode == 0
    summary = {r["method"]: r for r in json.loads((out / "results.json").read_text())["results"]}
    assert summary["dextairity"]["success_rate"]["mean"] == 1.0
    assert "| dextairity | 1.00 [" in (out / "table3.md").read_text()
    bad = results("--quick", "--task", "bag-train", "--method", "flingbot", "--out", str(out))
    assert bad.returncode == 2 and "no cell" in bad.stderr


def test_the_paper_model_table_acts_with_networks_trained_at_it_on_the_rectangles(
    tmp_path: Path,
) -> None:
    """--model paper: the rectangles at the original's 1 cm spacing and 5 uN m, into their own
    table, each row with its networks' -paper folders; a cell
    records the model, and Table I's cells written before the field existed stay up to date."""
    cfg = ResultsConfig(model="paper")
    assert cfg.tasks == ("large-rect", "xlarge-rect")  # the default narrowed to the rectangles
    assert [str(f).rsplit("/", 1)[-1] for f in cfg.folders] == ["table1_paper"]
    env = cfg.env("xlarge-rect")
    assert (env.spacing, env.bending) == (RECT_MODELS["paper"]["spacing"], PAPER_BENDING)
    rows = {r.key: r for r, t in cfg.cells() if t == "xlarge-rect"}
    assert rows["dextairity"].checkpoint == "weights/dextairity-xlarge-rect-paper"
    assert rows["flingbot-plus"].grasp_checkpoint == "weights/grasp-flingbot-plus-normal-rect-paper"
    with pytest.raises(ValueError, match=r"tasks \['shirt'\] with model = 'paper'"):
        ResultsConfig(model="paper", tasks=("shirt", "xlarge-rect"))
    with pytest.raises(ValueError, match="model = 'flex'"):
        ResultsConfig(model="flex")
    # A cell of the shipped table (as is) keeps its place: written before `model` existed.
    shipped = ResultsConfig(tasks=("xlarge-rect",), methods=("dextairity",))
    ((row, task),) = shipped.cells()
    cell = json.loads(cell_path(shipped.folder_of(task), task, row.key).read_text())
    assert "model" not in cell["config"] and _up_to_date(shipped, row, task)

    out = tmp_path / "paper"
    res = results("--quick", "--model", "paper", "--task", "xlarge-rect", "--method", "dextairity",
                  "--method", "pick-place", "--workers", "1", "--out", str(out))  # fmt: skip
    assert res.returncode == 0, res.stderr
    assert "missing:" not in res.stdout  # every row's -paper networks are shipped
    cells = {c["config"]["key"]: c["config"] for c in read_cells(out)}
    assert cells.keys() == {"dextairity", "pick-place"}
    assert all(c["model"] == "paper" and c["bending"] == PAPER_BENDING for c in cells.values())
    assert cells["dextairity"]["checkpoint"] == "weights/dextairity-xlarge-rect-paper"
    assert cells["pick-place"]["checkpoint"] == "weights/pick-place-normal-rect-paper"
    assert "cloth model: paper" in (out / "table1.md").read_text()

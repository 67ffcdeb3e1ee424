"""The shipped networks (weights/): weights/README.md lists every folder with the episodes its
state.json counts, and every network `dextairity results --model paper` acts with was trained
at that model, from a shipped export it names, and can be continued."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from shared.evaluation.results import COLUMNS, rows_of
from shared.learning.learner import Learner
from shared.sim.catalog import RECT_KINDS, RECT_MODELS

ROOT = Path(__file__).resolve().parents[2]
WEIGHTS = ROOT / "weights"
FOLDERS = sorted(p.parent.name for p in WEIGHTS.glob("*/state.json"))
PAPER_FOLDERS = sorted(
    {
        path
        for task in COLUMNS
        if task in RECT_KINDS
        for row in rows_of(task, "paper").values()
        for path in (row.checkpoint, row.grasp_checkpoint)
        if path
    }
)


def _readme_rows() -> dict[str, str]:
    text = (WEIGHTS / "README.md").read_text()
    return {m.group(1): m.group(0) for m in re.finditer(r"^\| `([^`/]+)/` \|.*$", text, re.M)}


@pytest.mark.parametrize("folder", FOLDERS)
def test_the_weights_readme_lists_every_export_with_its_episodes(folder: str) -> None:
    """A row for the folder that quotes its state.json: the episodes of its own run ("N
    episodes" or "N more") and, for a continuation, the episodes of its whole ancestry."""
    rows = _readme_rows()
    assert folder in rows, f"weights/README.md has no row for {folder}/"
    state = json.loads((WEIGHTS / folder / "state.json").read_text())
    row = rows[folder]
    n = state["episodes"]
    assert f"{n:,} episodes" in row or f"{n:,} more" in row, (folder, n)
    total = state.get("episodes_total")
    if total and total != n:
        assert f"{total:,}" in row, (folder, total)


def test_the_paper_table_needs_the_five_continued_exports() -> None:
    """Every row of Table I at the paper's model has its own -paper folder (none missing)."""
    assert PAPER_FOLDERS == sorted(
        f"weights/{n}-paper"
        for n in (
            "dextairity-xlarge-rect",
            "flingbot-normal-rect",
            "grasp-flingbot-plus-normal-rect",
            "grasp-normal-rect",
            "pick-place-normal-rect",
        )
    )
    assert [p for p in PAPER_FOLDERS if not (ROOT / p / "state.json").is_file()] == []


@pytest.mark.parametrize("path", PAPER_FOLDERS)
def test_a_paper_model_network_says_it_was_trained_at_that_model(path: str) -> None:
    """Its run's environment is the paper's cloth model; it continued a shipped export (its
    folder and the SHA-256 of the networks it started from), of the same method; it carries
    Adam's state and its schedules, so it continues; its files match their SHA-256."""
    folder = ROOT / path
    _, state = Learner.read_state(folder)  # checks the SHA-256
    env = state["made_with"]["run"]["config"]["env"]
    assert {k: env[k] for k in ("spacing", "bending")} == RECT_MODELS["paper"]
    init = state["init"]
    assert init["from"].startswith("weights/") and init["from"] != path
    assert (ROOT / init["from"] / "state.json").is_file() and init["nets_sha256"]
    parent = json.loads((ROOT / init["from"] / "state.json").read_text())
    assert state["config"]["method"] == parent["config"]["method"]
    assert state["episodes_total"] == parent["episodes_total"] + state["episodes"]
    assert (folder / "optim.safetensors").is_file() and state["schedule"]

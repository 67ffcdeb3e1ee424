"""Training with actor and learner in one process: real episodes, real checkpoints, resume,
and the CLI from training to evaluation."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import safetensors.torch
import torch

from shared.learn.learner import Learner, LearnerConfig
from shared.learn.train import TrainConfig, train_in_process

pytestmark = [pytest.mark.integration, pytest.mark.slow]


def _cfg(run: Path, episodes: int, stage: str = "both") -> TrainConfig:
    return TrainConfig(
        method="dextairity",
        stage=stage,
        task="normal-rect",
        episodes=episodes,
        run=str(run),
        seed=11,
        resolution=16,
        max_steps=1,
        checkpoint_every=2,
        learner=LearnerConfig(min_replay=2, grasp_batch=2, blow_batch=4, width=8, blocks=0),
    )


def test_a_resumed_run_equals_an_uninterrupted_one(tmp_path: Path) -> None:
    straight = train_in_process(_cfg(tmp_path / "a", 4), progress=False)
    train_in_process(_cfg(tmp_path / "b", 2), progress=False)  # stops, as if cut off
    resumed = train_in_process(_cfg(tmp_path / "b", 4), progress=False)
    assert straight["episodes"] == resumed["episodes"] == 4
    assert straight["updates"] == resumed["updates"]
    assert straight["updates"]["blow"] > 0 and straight["updates"]["grasp"] > 0
    a = safetensors.torch.load_file(str(tmp_path / "a/checkpoint/nets.safetensors"))
    b = safetensors.torch.load_file(str(tmp_path / "b/checkpoint/nets.safetensors"))
    assert a.keys() == b.keys()
    for k in a:
        assert torch.equal(a[k], b[k]), k
    lines = [json.loads(x) for x in (tmp_path / "b/metrics.jsonl").read_text().splitlines()]
    assert [ln["episode"] for ln in lines] == [0, 1, 2, 3]
    straight_lines = (tmp_path / "a/metrics.jsonl").read_text().splitlines()
    for x, y in zip(straight_lines, lines, strict=True):
        x = json.loads(x)
        assert x["coverage"] == y["coverage"] and x["loss"] == y["loss"]
    # The weights did train: they differ from a fresh learner's.
    fresh = Learner(_cfg(tmp_path / "c", 1).learner_config()).nets["blow"].state_dict()
    assert not torch.equal(a["blow.head.5.weight"], fresh["head.5.weight"])
    assert (tmp_path / "b/curves.png").stat().st_size > 10_000


def test_a_run_folder_of_another_stage_is_refused(tmp_path: Path) -> None:
    train_in_process(_cfg(tmp_path / "r", 1, stage="blow"), progress=False)
    with pytest.raises(ValueError, match=r"stage = 'blow': expected 'both'"):
        train_in_process(_cfg(tmp_path / "r", 2, stage="both"), progress=False)


def run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "services.cli", *args], capture_output=True, text=True, timeout=600
    )


def test_train_then_eval_the_checkpoint_from_the_command_line(tmp_path: Path) -> None:
    res = run("train", "--method", "dextairity", "--episodes", "1", "--run", str(tmp_path))
    assert res.returncode == 2 and "--in-process" in res.stderr
    run_dir = tmp_path / "run"
    res = run(
        "train",
        "--method",
        "dextairity",
        "--stage",
        "blow",
        "--in-process",
        "--episodes",
        "2",
        "--task",
        "normal-rect",
        "--resolution",
        "16",
        "--max-steps",
        "1",
        "--min-replay",
        "2",
        "--width",
        "8",
        "--blocks",
        "0",
        "--run",
        str(run_dir),
        "--quiet",
    )
    assert res.returncode == 0, res.stderr
    summary = json.loads(res.stdout[: res.stdout.rindex("}") + 1])
    assert summary["episodes"] == 2 and summary["updates"]["blow"] > 0
    out = tmp_path / "eval"
    res = run(
        "eval",
        "--method",
        "dextairity",
        "--method",
        "dextairity-fixed",
        "--checkpoint",
        str(run_dir),
        "--task",
        "normal-rect",
        "--episodes",
        "1",
        "--workers",
        "1",
        "--resolution",
        "16",
        "--out",
        str(out),
        "--quiet",
    )
    assert res.returncode == 0, res.stderr
    rows = {r["method"]: r for r in json.loads((out / "results.json").read_text())["results"]}
    assert set(rows) == {"dextairity", "dextairity-fixed"}
    ep = rows["dextairity"]["per_episode"][0]
    assert len(ep["blows"][0]) == 4 and 0.0 < ep["final"] <= 1.2
    # A checkpoint for another method is refused with what it holds.
    res = run("eval", "--method", "flingbot", "--checkpoint", str(run_dir), "--out", str(out))
    assert res.returncode == 2 and "trained 'dextairity'" in res.stderr


@pytest.mark.parametrize(
    ("method", "net"), [("flingbot", "fling"), ("pick-place", "pick"), ("flingbot-plus", "grasp")]
)
def test_every_baseline_trains_its_network(tmp_path: Path, method: str, net: str) -> None:
    cfg = TrainConfig(
        method=method,
        task="normal-rect",
        episodes=1,
        run=str(tmp_path),
        resolution=16,
        max_steps=2,
        learner=LearnerConfig(min_replay=1, grasp_batch=2, width=8, blocks=0),
    )
    summary = train_in_process(cfg, progress=False)
    learner = Learner.load(tmp_path)
    line = json.loads((tmp_path / "metrics.jsonl").read_text())
    steps = len(line["coverage"]) - 1
    assert steps >= 1 and len(learner.replays[net]) == steps == line["samples"]
    assert summary["updates"] == {net: 2}
    assert 0.0 <= learner.replays[net].state()["target"].min() <= 1.2

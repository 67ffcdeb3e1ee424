"""``dextairity view`` and ``--rerun`` on real runs: recordings read back with Rerun's own
reader, the raw MCAP files in Rerun's MCAP reader, and the web viewer rendered in headless
Chromium (screenshot kept under test-artifacts/)."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from shared.recording.episodes import read_episode
from shared.viewing.browser import find_chromium
from shared.viewing.rrd import read_rrd

pytestmark = [pytest.mark.integration, pytest.mark.slow]
ROOT = Path(__file__).resolve().parents[2]
ARTIFACTS = Path(os.environ.get("DEXTAIRITY_TEST_ARTIFACTS", ROOT / "test-artifacts"))


def cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "services.cli", *args]


def run(*args: str, timeout: int = 600) -> subprocess.CompletedProcess:
    return subprocess.run(cli(*args), capture_output=True, text=True, timeout=timeout, cwd=ROOT)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def rows_with(rows: dict, entity: str, column: str) -> list[dict]:
    return [r for r in rows.get(entity, []) if column in r]


@pytest.fixture(scope="module")
def trained(tmp_path_factory) -> Path:
    """A real in-process training run: 2 episodes of 2 steps."""
    run_dir = tmp_path_factory.mktemp("view") / "tr"
    res = run(
        "train", "--in-process", "--episodes", "2", "--max-steps", "2", "--min-replay", "1",
        "--run", str(run_dir), "--quiet",
    )  # fmt: skip
    assert res.returncode == 0, res.stderr[-3000:]
    return run_dir


def test_view_builds_the_recording_from_the_runs_mcap_files(trained: Path, tmp_path: Path) -> None:
    out = tmp_path / "tr.rrd"
    res = run("view", str(trained), "--save", str(out), "--quiet")
    assert res.returncode == 0, res.stderr[-3000:]
    summary = json.loads(res.stdout[: res.stdout.rindex("}") + 1])
    episodes = [read_episode(p) for p in sorted((trained / "episodes" / "inprocess").glob("*"))]
    n_views = sum(len(ep["views"]) for ep in episodes)
    assert summary["episodes"] == 2 and summary["views"] == n_views >= 2
    rows = read_rrd(out)
    assert len(rows_with(rows, "/inprocess/top", "EncodedImage:blob")) == n_views
    # Coverage after every step: the very numbers of the episode ends, in order.
    got = [r["Scalars:scalars"][0] for r in rows_with(rows, "/inprocess/coverage/step", "step")]
    want = [c for ep in episodes for c in ep["end"].coverage]
    np.testing.assert_allclose(sorted(got), sorted(want), rtol=1e-6)
    steps = sorted(r["step"] for r in rows_with(rows, "/inprocess/coverage/step", "step"))
    assert steps == [
        8 * e + j for e, ep in enumerate(episodes) for j in range(len(ep["end"].coverage))
    ]
    blows = rows_with(rows, "/inprocess/coverage/blow", "blow")
    assert len(blows) == sum(len(ep["end"].blow_coverage) for ep in episodes)
    # Across the run: the final coverage per stored episode, losses and eps from metrics.jsonl.
    finals = rows_with(rows, "/training/coverage/final", "stored")
    assert sorted(r["stored"] for r in finals) == [0, 1]
    lines = [json.loads(ln) for ln in (trained / "metrics.jsonl").read_text().splitlines()]
    np.testing.assert_allclose(
        sorted(r["Scalars:scalars"][0] for r in finals), sorted(ln["final"] for ln in lines)
    )
    assert len(rows_with(rows, "/learner/eps/grasp", "Scalars:scalars")) == 2
    assert len(rows_with(rows, "/learner/version/weights", "Scalars:scalars")) == 2
    replay = [r["Scalars:scalars"][0] for r in rows_with(rows, "/learner/replay/blow", "stored")]
    assert replay == [float(ln["replay_sizes"]["blow"]) for ln in lines]
    assert "/learner/version/actors" not in rows  # the in-process trainer has no actors
    info = rows_with(rows, "/inprocess/info", "TextDocument:text")
    assert any("method **dextairity**, task **normal-rect**, seed 1" in r["TextDocument:text"][0]
               for r in info)  # fmt: skip
    # The blueprint travels in the file.
    from shared.viewing.rrd import recordings

    assert recordings(out) == [f"{trained.name}-view"]


def test_view_selects_episodes_and_refuses_unknown_ones(trained: Path, tmp_path: Path) -> None:
    out = tmp_path / "one.rrd"
    res = run("view", str(trained), "--episode", "inprocess/1", "--save", str(out), "--quiet")
    assert res.returncode == 0, res.stderr[-3000:]
    eps = {r["episode"] for r in rows_with(read_rrd(out), "/inprocess/top", "episode")}
    assert eps == {1}
    res = run("view", str(trained), "--episode", "actor-3/7", "--save", str(out), "--quiet")
    assert res.returncode == 2 and "--episode 'actor-3/7': no such episode" in res.stderr
    assert "inprocess/0" in res.stderr  # what there is
    res = run("view", str(tmp_path / "nothing"), "--save", str(out))
    assert res.returncode == 2 and "no run at" in res.stderr
    res = run("view", str(trained), "--screenshot", "x.png")
    assert res.returncode == 2 and "--screenshot needs --web" in res.stderr


def test_eval_streams_learned_choices_to_rerun(trained: Path, tmp_path: Path) -> None:
    out = tmp_path / "eval.rrd"
    res = run(
        "eval", "--method", "dextairity", "--checkpoint", str(trained), "--task", "normal-rect",
        "--episodes", "1", "--max-steps", "1", "--workers", "1", "--out", str(tmp_path / "ev"),
        "--rerun", "save", str(out), "--quiet",
    )  # fmt: skip
    assert res.returncode == 0, res.stderr[-3000:]
    rows = read_rrd(out)
    # Greedy: the grasp's value map as a heatmap with its grasp line, the blows' 64 candidates.
    heat = rows_with(rows, "/dextairity/value", "Image:buffer")
    assert len(heat) == 1
    fmt = heat[0]["Image:format"][0]
    assert (fmt["width"], fmt["height"]) == (256, 256)
    line = rows_with(rows, "/dextairity/value/action", "LineStrips2D:strips")
    assert len(line) == 1 and len(line[0]["LineStrips2D:strips"][0]) == 2
    cand = rows_with(rows, "/dextairity/candidates/all", "Points2D:positions")
    assert len(cand) == 4 and all(len(r["Points2D:positions"]) == 64 for r in cand)
    predicted = rows_with(rows, "/dextairity/chosen/blow/predicted", "Scalars:scalars")
    assert len(predicted) == 4
    arrows = rows_with(rows, "/dextairity/top/blower", "Arrows2D:vectors")
    assert len(arrows) == 4


def test_raw_episode_files_open_in_rerun(trained: Path) -> None:
    import rerun as rr

    path = sorted((trained / "episodes" / "inprocess").glob("*.mcap"))[0]
    entities: dict[str, set[str]] = {}
    for chunk in rr.chunk.McapReader(path).stream():
        entities.setdefault(chunk.entity_path, set()).update(chunk.to_record_batch().schema.names)
    # Foxglove image schemas: Rerun shows them as images without dextairity.
    assert "EncodedImage:blob" in entities["/view/top"]
    assert any(e.startswith("/camera/top/") and "Image:buffer" in c for e, c in entities.items())


def _processes_with(arg: str) -> list[int]:
    found = []
    for p in Path("/proc").iterdir():
        try:
            if p.name.isdigit() and arg in (p / "cmdline").read_bytes().decode(errors="replace"):
                found.append(int(p.name))
        except OSError:
            pass
    return found


def _chromium_or_skip() -> str:
    exe = find_chromium()
    if exe is None:
        pytest.skip(
            "Chromium is not installed (Debian: apt-get install chromium; .ci/run tries it): "
            "the web viewer cannot be rendered here"
        )
    return exe


def test_web_viewer_renders_in_headless_chromium(trained: Path) -> None:
    _chromium_or_skip()
    shot = ARTIFACTS / "view_web.png"
    shot.unlink(missing_ok=True)
    web, grpc = free_port(), free_port()
    res = run(
        "view", str(trained), "--web", "--web-port", str(web), "--grpc-port", str(grpc),
        "--screenshot", str(shot), "--wait", "10", "--quiet",
    )  # fmt: skip
    assert res.returncode == 0, res.stderr[-3000:]
    assert f"http://127.0.0.1:{web}/?url=rerun%2Bhttp" in res.stdout
    assert not _processes_with(f"--web-viewer-port\0{web}"), "the web viewer outlived view"
    img = cv2.imread(str(shot))
    assert img is not None and img.shape[:2] == (1000, 1600)
    # Not the loading screen (one dark colour and a line of text): the layout drew plots,
    # images and text.
    colours = len(np.unique(img.reshape(-1, 3), axis=0))
    dark = float((img.max(axis=2) < 40).mean())
    assert colours > 500, f"{colours} colours: the viewer did not render (see {shot})"
    assert dark < 0.9, f"{dark:.0%} of the screenshot is background (see {shot})"


def test_rerun_spawn_without_a_screen_says_what_to_use(trained: Path, tmp_path: Path) -> None:
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    res = subprocess.run(
        cli("eval", "--method", "dextairity-fixed", "--episodes", "1", "--out", str(tmp_path),
            "--rerun", "spawn"),
        capture_output=True, text=True, timeout=120, cwd=ROOT, env=env,
    )  # fmt: skip
    assert res.returncode == 2
    assert "--rerun spawn: no display" in res.stderr and "--rerun save FILE.rrd" in res.stderr
    res = subprocess.run(
        cli("view", str(trained)), capture_output=True, text=True, timeout=120, cwd=ROOT, env=env
    )
    assert res.returncode == 2 and "no display here" in res.stderr and "use --web" in res.stderr
    res = run("actor", "--rerun", "save", "live.mcap")
    assert res.returncode == 2 and "expected a name ending in .rrd" in res.stderr

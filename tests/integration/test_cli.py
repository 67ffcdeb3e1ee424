"""The CLI as a user runs it: real processes, real files."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

pytestmark = [pytest.mark.integration, pytest.mark.slow]


def run(*args: str, timeout: float = 600) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "services.cli", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def test_demo_writes_frames_gif_and_coverage(tmp_path: Path) -> None:
    out = tmp_path / "demo"
    res = run(
        "demo",
        "--task",
        "normal-rect",
        "--seed",
        "2",
        "--resolution",
        "20",
        "--out",
        str(out),
        "--quiet",
    )
    assert res.returncode == 0, res.stderr
    summary = json.loads(res.stdout)
    cov = summary["coverage"]
    assert list(cov)[0] == "crumpled" and list(cov)[-1] == "placed"
    assert list(cov) == ["crumpled", "grasped", "blow 1", "blow 2", "blow 3", "blow 4", "placed"]
    assert all(0.05 < v < 1.1 for v in cov.values())
    frames = sorted((out / "frames").glob("*.png"))
    assert len(frames) == summary["frames"] > 50
    img = np.asarray(Image.open(frames[-1]))
    assert img.ndim == 3 and img.shape[2] == 3
    table = np.array([96, 96, 104])
    assert (np.abs(img[:, :256].astype(int) - table).sum(axis=2) > 30).mean() > 0.02  # cloth seen
    gif = Image.open(out / "demo.gif")
    assert gif.n_frames > 10
    saved = json.loads((out / "coverage.json").read_text())
    assert saved["coverage"]["placed"] == pytest.approx(cov["placed"], abs=1e-3)


def test_demo_rejects_unknown_asset(tmp_path: Path) -> None:
    res = run("demo", "--task", "towel", "--out", str(tmp_path))
    assert res.returncode == 2 and "towel" in res.stderr


def test_demo_reports_bad_value_with_field(tmp_path: Path) -> None:
    res = run("demo", "--resolution", "4", "--out", str(tmp_path), "--quiet")
    assert res.returncode == 2
    assert "resolution = 4" in res.stderr


def test_bench_sim_json() -> None:
    res = run("bench", "sim", "--json", "--quick", "--resolution", "24")
    assert res.returncode == 0, res.stderr
    report = json.loads(res.stdout)
    entry = report["configs"]["24x24"]
    assert entry["particles"] == 24 * 24
    assert entry["cpu_s_per_sim_s"] > 0 and entry["ms_per_step"] > 0
    drop = report["drop_settle"]["24x24"]
    assert drop["pybullet_cpu_s_per_sim_s"] > 0
    assert report["speedup_vs_pybullet"] == pytest.approx(drop["speedup_vs_pybullet"])
    assert report["speedup_vs_pybullet"] > 1.0  # ours is faster than PyBullet at equal size
    fast = report["configs"]["24x24-particle"]  # the other contact model, side by side
    assert fast["contact"] == "particle" and entry["contact"] == "triangle"
    assert fast["collision_distance_m"] > entry["collision_distance_m"]
    assert fast["speedup_vs_triangle"] == pytest.approx(
        entry["cpu_s_per_sim_s"] / fast["cpu_s_per_sim_s"]
    )
    assert "met_cpu_s_per_sim_s_40x40_particle" in report["goals"]


def test_eval_writes_table_json_and_plot(tmp_path: Path) -> None:
    out = tmp_path / "ev"
    res = run(
        "eval",
        "--method",
        "dextairity-fixed",
        "--method",
        "pick-place",
        "--task",
        "normal-rect",
        "--episodes",
        "2",
        "--workers",
        "2",
        "--resolution",
        "16",
        "--out",
        str(out),
        "--quiet",
    )
    assert res.returncode == 0, res.stderr
    assert "dextairity-fixed" in res.stdout and "pick-place" in res.stdout
    data = json.loads((out / "results.json").read_text())
    rows = {r["method"]: r for r in data["results"]}
    assert set(rows) == {"dextairity-fixed", "pick-place"}
    for r in rows.values():
        eps = r["per_episode"]
        assert [e["seed"] for e in eps] == [1_000_000, 1_000_001]  # the same test cloths
        finals = [e["coverage"][-1] for e in eps]
        assert r["final_coverage"]["mean"] == pytest.approx(np.mean(finals))
        lo, hi = r["final_coverage"]["ci95"]
        assert lo <= r["final_coverage"]["mean"] <= hi
        deltas = [e["coverage"][-1] - e["coverage"][0] for e in eps]
        assert r["delta_coverage"]["mean"] == pytest.approx(np.mean(deltas))
        assert len(r["coverage_per_step"]) == 6 and r["coverage_per_step"][-1] == pytest.approx(
            np.mean(finals)
        )
    # Both methods start from the same crumpled cloths.
    starts = {m: [e["coverage"][0] for e in r["per_episode"]] for m, r in rows.items()}
    assert starts["dextairity-fixed"] == starts["pick-place"]
    assert len(rows["dextairity-fixed"]["coverage_per_blow_step"]) == 4
    assert Image.open(out / "coverage.png").size[0] > 300
    assert len((out / "episodes.jsonl").read_text().splitlines()) == 4


def test_eval_refuses_a_method_without_its_network(tmp_path: Path) -> None:
    res = run("eval", "--method", "dextairity", "--episodes", "1", "--out", str(tmp_path))
    assert res.returncode == 2
    assert "needs the trained grasp and blow networks" in res.stderr
    res = run("eval", "--method", "dextairity-fixed", "--episodes", "0", "--out", str(tmp_path))
    assert res.returncode == 2 and "episodes" in res.stderr


def _one_small_episode(out: Path, *flags: str) -> dict:
    """`eval` of one 1-step dextairity-fixed episode on a 16 x 16 normal-rect with ``flags``:
    its results.json."""
    res = run(
        "eval", "--method", "dextairity-fixed", "--task", "normal-rect", "--episodes", "1",
        "--workers", "1", "--resolution", "16", "--max-steps", "1", *flags, "--out", str(out),
        "--quiet",
    )  # fmt: skip
    assert res.returncode == 0, res.stderr
    return json.loads((out / "results.json").read_text())


def test_eval_contact_model_reaches_the_simulator(tmp_path: Path) -> None:
    """--contact particle runs the episodes with the particle model: the same held-out cloth
    crumples differently (its layers lie a particle spacing apart), and results.json says so."""
    from shared.envs.config import EnvConfig

    starts = {}
    for contact in ("triangle", "particle"):
        data = _one_small_episode(tmp_path / contact, "--contact", contact)
        # Without --contact a rectangle runs with the particle model, and says so.
        assert data["config"]["env"]["contact"] == contact
        starts[contact] = data["results"][0]["per_episode"][0]["coverage"][0]
    assert starts["triangle"] != starts["particle"]
    # Without --contact a rectangle runs with the particle model (stored resolved, as above).
    assert EnvConfig(task="normal-rect").contact == "particle"
    assert EnvConfig(task="shirt").contact == "triangle"
    bad = run(
        "eval", "--method", "dextairity-fixed", "--contact", "spheres", "--out", str(tmp_path)
    )
    assert bad.returncode == 2 and "spheres" in bad.stderr


def test_bench_ab_times_both_trees_in_alternating_processes(tmp_path: Path) -> None:
    """Against itself as the baseline: both sides timed each round, the ratio of the two
    fastest rounds, the report written with its provenance."""
    tree = str(Path(__file__).resolve().parents[2])
    out = tmp_path / "ab.json"
    res = run("bench", "ab", "--baseline", tree, "--contact", "particle", "--resolution", "16",
              "--frames", "10", "--rounds", "2", "--json", "--out", str(out))  # fmt: skip
    assert res.returncode == 0, res.stderr
    r = json.loads(res.stdout)
    c = r["configs"]["16x16-particle"]
    assert len(c["ours"]["rounds_ms"]) == len(c["baseline"]["rounds_ms"]) == 2
    assert c["ours"]["ms_per_step"] == min(c["ours"]["rounds_ms"]) > 0
    assert c["speedup_vs_baseline"] == pytest.approx(
        c["baseline"]["ms_per_step"] / c["ours"]["ms_per_step"]
    )
    written = json.loads(out.read_text())
    assert written["report"] == r and written["command"][:3] == ["dextairity", "bench", "ab"]
    assert written["machine"]["cores"] >= 1 and written["commit"]
    bad = run("bench", "ab", "--baseline", str(tmp_path))
    assert bad.returncode == 2 and "baseline" in bad.stderr and "shared/sim" in bad.stderr


def test_bench_episode_json_reports_cpu_and_its_split() -> None:
    """One 5-step dextairity-fixed episode on xlarge-rect: CPU-s, its split, the goal."""
    res = run("bench", "episode", "--json", "--contact", "particle")
    assert res.returncode == 0, res.stderr
    r = json.loads(res.stdout)
    assert (r["method"], r["task"], r["contact"]) == ("dextairity-fixed", "xlarge-rect", "particle")
    assert r["interaction_steps"] == len(r["coverage"]) - 1 >= 1
    split = r["split_cpu_s"]
    assert split["physics"] > split["rendering"] > 0 and split["kinematics"] > 0
    assert sum(split.values()) + r["other_cpu_s"] == pytest.approx(r["cpu_s_per_episode"])
    assert r["met"] == (r["cpu_s_per_episode"] <= r["goal_cpu_s_per_episode"])
    assert r["goal_cpu_s_per_episode"] == {"particle": 5.0, "triangle": 12.0}[r["contact"]]
    assert r["robot_s_per_episode"] > 10  # five grasps, lifts and up to 20 blow steps


def test_bench_crumple_episodes_start_from_the_measured_piles() -> None:
    """--episodes runs the cell with each variant's model from the same seeds: each episode
    starts from the pile the bench measured, a looser fabric's episodes are the variant's (its
    bending in the config, other finals), the final's paired change from "as is" is computed,
    and a variant the cell's config cannot take is skipped, saying so."""
    res = run("bench", "crumple", "--json", "--task", "large-rect", "--seeds", "2",
              "--variants", "bending x0.1", "--variants", "no air drag", "--episodes", "2",
              "--max-steps", "1", "--workers", "1")  # fmt: skip
    assert res.returncode == 0, res.stderr[-2000:]
    v = json.loads(res.stdout)["variants"]
    base, loose = v["as is"], v["bending x0.1"]
    assert base["episodes"]["bending"] is None and loose["episodes"]["bending"] == 5e-6
    for r in (base, loose):
        e = r["episodes"]
        assert e["seeds"] == [1_700_000, 1_700_001] and e["method"] == "dextairity-fixed"
        assert e["starts"] == pytest.approx(r["coverage"], abs=1e-9)
        assert all(len(p["coverage"]) == 2 for p in e["per_episode"])  # start and one step
        assert e["finals"] == [p["coverage"][-1] for p in e["per_episode"]]
    assert loose["episodes"]["finals"] != base["episodes"]["finals"]
    want = float(np.mean(np.subtract(loose["episodes"]["finals"], base["episodes"]["finals"])))
    assert loose["episodes"]["final_vs_as_is"] == pytest.approx(want)
    assert "skipped" in v["no air drag"]["episodes"]
    bad = run("bench", "crumple", "--episodes", "3", "--seeds", "2")
    assert bad.returncode == 2 and "episodes = 3" in bad.stderr


def _a_number_flag_moves_the_start(tmp_path: Path, field: str, value: str) -> None:
    """One small episode without ``--FIELD`` and one with ``--FIELD value``: results.json
    records none and the value, and the same cloth starts differently."""
    starts = {}
    for v in (None, value):
        data = _one_small_episode(tmp_path / str(v), *([f"--{field}", v] if v else []))
        assert data["config"]["env"][field] == (float(v) if v else None)
        starts[v] = data["results"][0]["per_episode"][0]["coverage"][0]
    assert starts[None] != starts[value]


def test_eval_bending_reaches_the_simulator(tmp_path: Path) -> None:
    """--bending sets the fabric's bending rigidity: the same cloth crumples differently, the
    config says so; a bad value is refused naming the field."""
    _a_number_flag_moves_the_start(tmp_path, "bending", "5e-6")
    bad = run("eval", "--bending", "0", "--out", str(tmp_path / "bad"))
    assert bad.returncode == 2 and "bending = 0" in bad.stderr


def test_eval_spacing_reaches_the_simulator(tmp_path: Path) -> None:
    """--spacing builds the rectangle at that particle spacing whatever its size: the same
    cloth crumples differently than at --resolution 16, the config says so; a garment, a bag
    or a spacing out of range is refused naming the field."""
    _a_number_flag_moves_the_start(tmp_path, "spacing", "0.025")
    for flags, say in ((("--task", "shirt", "--spacing", "0.01"), "spacing = 0.01 with task = "
                        "'shirt'"), (("--spacing", "0.5"), "spacing = 0.5")):  # fmt: skip
        bad = run("eval", *flags, "--out", str(tmp_path / "bad"))
        assert bad.returncode == 2 and say in bad.stderr, bad.stderr


def test_bench_crumple_measures_each_suspect_on_the_same_draws() -> None:
    """Two validation starts as is and with the air's drag off: every start's coverage, a
    change that moves them (the suspect is applied), the paired difference of the same seeds,
    the paper's start beside them, and the jet on a half-folded square with each variant's
    model (as is it opens the fold as the physics tests require); a wrong variant name is
    refused, naming it."""
    res = run("bench", "crumple", "--json", "--task", "large-rect", "--seeds", "2",
              "--variants", "no air drag", "--jet")  # fmt: skip
    assert res.returncode == 0, res.stderr[-2000:]
    r = json.loads(res.stdout)
    assert list(r["variants"]) == ["as is", "no air drag"]
    base, off = r["variants"]["as is"], r["variants"]["no air drag"]
    assert len(base["coverage"]) == len(off["coverage"]) == 2
    assert all(0.05 < c <= 1.05 for c in base["coverage"] + off["coverage"])
    assert base["coverage"] != off["coverage"]
    want = float(np.mean(np.subtract(off["coverage"], base["coverage"])))
    assert off["vs_as_is"] == pytest.approx(want)
    assert r["paper_start"] == 0.315 and r["seeds"][0] >= 1_000_000 and r["seeds"][1] < 2_000_000
    for v in (base, off):
        jet = v["jet"]
        assert jet["contact"] == "particle" and jet["before"] < 0.55
        assert jet["gain_into"] == pytest.approx(jet["into"] - jet["before"])
        assert jet["opens"] == (jet["gain_into"] > 0.12)
        assert jet["away_still"] == (abs(jet["away"] - jet["before"]) < 0.03)
    assert base["jet"]["opens"] and base["jet"]["away_still"]
    # The particle model's layers are a spacing apart: 0.9 m / 39 on the jet's square.
    assert base["jet"]["thickness_m"] == pytest.approx(0.9 / 39, rel=1e-3)
    assert len(base["thickness_m"]) == 2
    # The original code's metric reads the same piles higher (it fills their inner outline).
    assert len(base["original_metric"]) == 2
    assert base["original_metric_mean"] == pytest.approx(np.mean(base["original_metric"]))
    assert base["original_metric_mean"] > base["mean"]
    assert off["jet"]["into"] != base["jet"]["into"]  # the variant's model blew it
    bad = run("bench", "crumple", "--variants", "no gravity")
    assert bad.returncode != 0 and "variants" in bad.stderr and "no gravity" in bad.stderr


def test_bench_settle_reports_how_each_settle_ended(tmp_path: Path) -> None:
    """`bench settle` records every settle of its episodes: the frames it ran (a rectangle
    comes to rest before the cap, its fastest particle below the threshold, none above it),
    the speeds when it ended and the rebuilds; the summary is computed from those rows, and
    --out keeps the report with the machine, the commit and the command, --plot draws the cloth.
    A bad count is refused, naming the field."""
    out, png = tmp_path / "settle.json", tmp_path / "plots" / "settle.png"
    res = run("bench", "settle", "--json", "--task", "normal-rect", "--seeds", "2", "--steps", "1",
              "--out", str(out), "--plot", str(png))  # fmt: skip
    assert res.returncode == 0, res.stderr[-2000:]
    r = json.loads(res.stdout)
    assert r["contact"] == "particle" and r["seeds"] == [1_800_000, 1_800_001]
    settles = r["settles"]
    assert [s["seed"] for s in settles] == [1_800_000, 1_800_001]  # one step: one settle each
    for s in settles:
        assert 0 < s["frames"] < r["max_frames"] and not s["capped"]
        assert s["fastest"] < r["settled_speed"] and s["above"] == 0
        assert s["p90"] <= s["p99"] <= s["fastest"]
        assert s["rebuilds"] >= 0
    summary = r["summary"]
    assert summary["frames_mean"] == pytest.approx(np.mean([s["frames"] for s in settles]))
    assert summary["capped_share"] == 0.0
    total = sum(e["frames"] for e in r["episodes"])
    assert total > sum(s["frames"] for s in settles)  # the crumple and the step ran too
    assert summary["settle_share_of_frames"] == pytest.approx(
        sum(s["frames"] for s in settles) / total
    )
    assert all(len(e["coverage"]) == 2 for e in r["episodes"])
    saved = json.loads(out.read_text())
    assert saved["report"] == r and saved["command"][:3] == ["dextairity", "bench", "settle"]
    assert {"machine", "commit"} <= set(saved)
    with Image.open(png) as im:  # the first episode's one settle, drawn
        assert im.format == "PNG" and im.size[0] > 300
    assert r["plot"] == str(png)
    bad = run("bench", "settle", "--seeds", "0")
    assert bad.returncode == 2 and "SettleBenchConfig.seeds" in bad.stderr

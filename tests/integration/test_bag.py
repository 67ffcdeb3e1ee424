"""The bag and the air inside it (shared/sim/bag.py): scenes that would look wrong if the
model were wrong. Poses are in the bag cell's frame (the module's docstring): the mouth's
centre at y = 0, z = 0.6 m for the reference grip, the blower on the -y side."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from shared.sim.bag import (
    BAGS,
    BagAirConfig,
    BagScene,
    BlowAction,
    bag_asset,
    open_area,
    open_threshold,
    reference_pose,
)

pytestmark = pytest.mark.slow
SHIPPED = Path(__file__).resolve().parents[2] / "weights" / "bag-train"
"""The shipped bag network."""
TRAIN = BAGS["bag-train"]
INTO = BlowAction(p_y=-0.35, p_z=0.85, r_x=math.radians(-40.0))
"""Aimed down into the mouth from 0.35 m behind and 0.25 m above it."""


def scene(**kw) -> BagScene:
    return BagScene(TRAIN, seed=0, pose=reference_pose(TRAIN), **kw)


@pytest.fixture(scope="module")
def into_the_mouth() -> dict:
    """The bag under INTO for 2 s, measured for 2 s, then 2 s with the blower off."""
    sc = scene()
    closed_volume = sc.air_model.volume
    sc.set_blower(INTO)
    first_open = None
    for f in range(200):
        sc.step(1)
        if first_open is None and f % 5 == 4 and sc.side_area() >= open_threshold(TRAIN):
            first_open = sc.time
    pressure, inflow = sc.air_model.dp, sc.air_model.inflow_count
    blown = sc.measure(2.0)
    open_volume = sc.air_model.volume
    sc.set_blower(None)
    sc.run(2.0)
    return {
        "closed_volume": closed_volume,
        "first_open": first_open,
        "pressure": pressure,
        "inflow": inflow,
        "blown": blown,
        "open_volume": open_volume,
        "after": sc.side_area(),
        "after_volume": sc.air_model.volume,
    }


def test_a_jet_into_the_mouth_opens_the_bag_within_seconds(into_the_mouth) -> None:
    r = into_the_mouth
    thr = open_threshold(TRAIN)
    assert r["first_open"] is not None and r["first_open"] <= 1.5
    assert r["blown"] >= thr, (r["blown"], thr)
    # Open, not swung: the inside holds many times the closed bag's air, under pressure fed
    # by the jet's air crossing the mouth.
    assert r["open_volume"] > 5.0 * r["closed_volume"]
    assert r["pressure"] > 1.0 and r["inflow"] > 0


def test_the_bag_sags_closed_after_the_blower_stops(into_the_mouth) -> None:
    r = into_the_mouth
    closed, _ = open_area(TRAIN)
    assert r["after"] < open_threshold(TRAIN)
    assert r["after"] < 1.6 * closed
    assert r["after_volume"] < 0.35 * r["open_volume"]


def test_without_the_pressure_term_the_same_jet_does_not_open_it() -> None:
    """The jet's particles alone push where they hit; only the inside's pressure inflates."""
    sc = scene(air=BagAirConfig(pressure=False))
    sc.set_blower(INTO)
    sc.run(2.0)
    assert sc.measure(1.0) < open_threshold(TRAIN)
    assert sc.air_model.volume < 0.5 * 14e-3


def test_a_jet_at_an_outer_panel_flattens_it() -> None:
    sc = scene()
    closed = sc.air_model.volume
    sc.set_blower(BlowAction(p_y=-0.30, p_z=0.35, r_x=0.0))
    volumes = []
    for _ in range(40):
        sc.step(10)
        volumes.append(sc.air_model.volume)
    assert max(volumes[10:]) < 1.6 * closed  # pressed shut (it swings away, it does not fill)
    assert sc.air_model.inflow_count == 0
    assert sc.measure(1.0) < open_threshold(TRAIN)


def test_success_is_a_band_of_poses_and_a_grazing_jet_does_little(tmp_path) -> None:
    """`dextairity bag sweep` from one place, pitched in steps: the pitch that aims into the
    mouth opens it best, the flatter ones pass over the mouth (the horizontal one leaves the
    bag as it was)."""
    import json
    import subprocess
    import sys

    out = tmp_path / "sweep"
    res = subprocess.run(
        [sys.executable, "-m", "services.cli", "bag", "sweep", "--p-y", "-0.35", "--p-z", "0.85",
         *[a for deg in (-60, -40, -20, 0) for a in ("--r-x", str(deg))], "--out", str(out),
         "--quiet"], capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert res.returncode == 0, res.stderr[-3000:]
    data = json.loads((out / "sweep.json").read_text())
    poses = {round(math.degrees(p["r_x"])): p for p in data["poses"]}
    areas = {deg: p["area_m2"] for deg, p in poses.items()}
    thr = open_threshold(TRAIN)
    assert data["poses"][0]["threshold_m2"] == pytest.approx(thr)
    assert areas[-40] >= thr, areas  # into the mouth
    assert areas[-20] < thr and areas[0] < thr, areas  # over it
    assert areas[-40] > max(areas[-60], areas[-20], areas[0]), areas
    assert data["best"]["r_x"] == pytest.approx(math.radians(-40)) and data["opened"] == 1
    graze = poses[0]
    assert abs(graze["volume_m3"] - graze["closed_volume_m3"]) < 0.2 * graze["closed_volume_m3"]
    assert (out / "sweep.png").stat().st_size > 1000
    assert f"1 of 4 poses open {TRAIN.name}" in res.stdout


def test_the_bags_volume_is_a_property_of_its_shape() -> None:
    """The inside's volume (the pressure's control volume) moves with the bag: unchanged by a
    rigid motion, small when closed, large when held inflated."""
    sc = scene()
    am = sc.air_model
    x = sc.sim.positions(0).copy()
    v = am._volume(x)
    c, s = math.cos(0.7), math.sin(0.7)
    rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    assert am._volume(x @ rot.T + np.array([0.3, -0.2, 0.1])) == pytest.approx(v, rel=1e-9)
    assert v < 3e-3
    am.forced_dp = 10.0
    sc.run(1.0)
    assert am.volume > 4 * v
    # W x H x (a fifth of W) as a scale: an inflated 0.37 x 0.41 m bag holds ~10-20 litres.
    assert 6e-3 < am.volume < 25e-3


def test_a_bag_is_two_panels_sewn_on_three_sides_open_at_the_mouth() -> None:
    asset, topo = bag_asset(TRAIN)
    mesh = asset.mesh
    assert asset.mass == pytest.approx(TRAIN.mass, rel=1e-9)
    # The rim: the front's top row and the back's, sharing only the two corners.
    top = mesh.pattern[:, 1].max()
    on_top = np.nonzero(np.isclose(mesh.pattern[:, 1], top))[0]
    assert sorted(topo.rim.tolist()) == sorted(on_top.tolist())
    assert len(set(topo.rim.tolist())) == len(topo.rim)
    assert set(topo.corners.tolist()) <= set(topo.rim.tolist())
    # Sewn: one particle for both panels on the sides and the bottom, two (front and back)
    # everywhere else, the mouth's row included.
    s = mesh.spacing
    cells = {}
    for a, b in mesh.pattern:
        key = (round(a / s * 2), round(b / s * 2))
        cells[key] = cells.get(key, 0) + 1
    xs = sorted({k[0] for k in cells})
    ys = sorted({k[1] for k in cells})
    for (i, j), n in cells.items():
        seam = i in (xs[0], xs[-1]) or j == ys[0]
        assert n == (1 if seam else 2), ((i, j), n)
    assert len(topo.band_front) == len(topo.band_back) > 0


def test_a_bad_blow_is_refused_naming_the_field() -> None:
    with pytest.raises(ValueError, match=r"BlowAction.r_x = 1.0"):
        BlowAction(p_y=-0.35, p_z=0.8, r_x=1.0)
    with pytest.raises(ValueError, match=r"BlowAction.p_y = nan"):
        BlowAction(p_y=float("nan"), p_z=0.8, r_x=-0.3)


def test_bag_eval_runs_shake_and_the_fixed_blow_and_writes_table_iii(tmp_path) -> None:
    """`dextairity eval --task bag-train` (the bag eval): the same grips for both methods;
    shaking never opens the bag (the paper: 0.00) and leaves it below its threshold; a
    fixed-blow episode blows at most four times and stops at the first blow that opens it;
    every episode is in the file with the config and the commit; Table III rendered from it
    (by the eval and by `bag table`)."""
    import json
    import subprocess
    import sys

    out = tmp_path / "bag"
    res = subprocess.run(
        [sys.executable, "-m", "services.cli", "eval", "--task", "bag-train",
         "--episodes", "2", "--workers", "2", "--out", str(out), "--quiet"],
        capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert res.returncode == 0, res.stderr[-3000:]
    assert "validation split" in res.stdout and "| dextairity-fixed | " in res.stdout
    assert "Success vs blow step" in res.stdout  # Table III and Fig. 8 as tables
    data = json.loads((out / "results.json").read_text())
    assert data["commit"] and data["config"]["bags"] == ["bag-train"]
    rows = {r["method"]: r for r in data["results"]}
    assert set(rows) == {"shake", "dextairity-fixed"}
    for r in rows.values():
        assert [e["seed"] for e in r["per_episode"]] == [1_000_000, 1_000_001]
        assert 0.0 <= r["normalized_area"]["mean"] <= 1.0
    grips = [[e["grip"] for e in r["per_episode"]] for r in rows.values()]
    assert grips[0] == grips[1]
    shake = rows["shake"]
    assert shake["success_rate"]["mean"] == 0.0 and shake["normalized_area"]["mean"] < 0.8
    for e in rows["dextairity-fixed"]["per_episode"]:
        assert 1 <= len(e["areas"]) <= 4
        assert all(a < e["threshold"] for a in e["areas"][:-1])  # it stopped once open
        assert e["success"] == (e["areas"][-1] >= e["threshold"])
        assert e["opened_at"] == (len(e["areas"]) if e["success"] else None)
    assert len((out / "episodes.jsonl").read_text().splitlines()) == 4
    assert (out / "success.png").stat().st_size > 1000
    # Table III in markdown, and again from the file alone by `bag table`.
    table = (out / "table3.md").read_text()
    assert "| method | bag-train |" in table and "| shake | 0.00 [0.00, " in table
    (out / "table3.md").unlink()
    res = subprocess.run([sys.executable, "-m", "services.cli", "bag", "table",
                          str(out / "results.json")], capture_output=True, text=True,
                         timeout=120)  # fmt: skip
    assert res.returncode == 0, res.stderr
    assert (out / "table3.md").read_text() == table
    twice = subprocess.run([sys.executable, "-m", "services.cli", "bag", "table",
                            str(out / "results.json"), str(out / "results.json")],
                           capture_output=True, text=True, timeout=120)  # fmt: skip
    assert twice.returncode == 2 and "again: each cell once" in twice.stderr


def test_bag_eval_refuses_training_seeds_and_unknown_bags(tmp_path) -> None:
    import subprocess
    import sys

    def run(*args: str) -> subprocess.CompletedProcess:
        return subprocess.run([sys.executable, "-m", "services.cli", "bag", "eval", *args,
                               "--out", str(tmp_path)], capture_output=True, text=True,
                              timeout=120)  # fmt: skip

    res = run("--seed", "5")
    assert res.returncode == 2 and "training" in res.stderr, res.stderr
    res = run("--bag", "bag-green")  # the flag's former spelling still works
    assert res.returncode == 2 and "bag-green" in res.stderr, res.stderr
    mixed = subprocess.run(
        [sys.executable, "-m", "services.cli", "eval", "--task", "bag-blue", "--task", "shirt"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert mixed.returncode == 2 and "bags and cloths" in mixed.stderr, mixed.stderr


def test_bag_train_resumes_exports_continues_and_its_network_blows_in_bag_eval(tmp_path) -> None:
    """`dextairity bag train`: training-split grips, every blow a sample, a checkpoint that
    says what it holds; a second start without --resume is refused, with it the run goes on;
    `bag export` ships it, `bag train --init` continues from the export and `bag eval
    --method dextairity --checkpoint EXPORT` blows with that network (its hash in the
    results)."""
    import hashlib
    import json
    import subprocess
    import sys

    from shared.envs.bag import bag_action_spec
    from shared.seeds import training_seed

    def cli(*args: str) -> subprocess.CompletedProcess:
        return subprocess.run([sys.executable, "-m", "services.cli", "bag", *args],
                              capture_output=True, text=True, timeout=600)  # fmt: skip

    run = str(tmp_path / "bagrun")
    train = ["train", "--run", run, "--min-replay", "2", "--updates-per-episode", "2",
             "--checkpoint-every", "1", "--max-blows", "1", "--quiet"]  # fmt: skip
    res = cli(*train, "--episodes", "2")
    assert res.returncode == 0, res.stderr[-3000:]
    again = cli(*train, "--episodes", "3")
    assert again.returncode == 2 and "--resume continues it" in again.stderr
    # An episode logged after the last checkpoint (the run killed before it saved) runs again
    # on resume and is kept once.
    metrics_file = tmp_path / "bagrun" / "bag_metrics.jsonl"
    with metrics_file.open("a") as f:
        f.write(json.dumps({"episode": 2, "seed": -1}) + "\n")
    res = cli(*train, "--episodes", "3", "--resume")
    assert res.returncode == 0 and "resuming" in res.stdout, res.stderr[-3000:]
    folder = tmp_path / "bagrun" / "bag"
    state = json.loads((folder / "state.json").read_text())
    lines = [json.loads(x) for x in (tmp_path / "bagrun" / "bag_metrics.jsonl").open()]
    assert [m["seed"] for m in lines] == [training_seed(0, e) for e in range(3)]
    assert state["episodes"] == 3 and state["task"] == "bag-train"
    assert state["added"] == sum(m["blows"] for m in lines) == 3  # every blow a sample
    assert lines[0]["eps"] == 1.0 and state["updates"] >= 2
    assert (tmp_path / "bagrun" / "bag_curve.png").stat().st_size > 1000
    digest = hashlib.sha256((folder / "nets.safetensors").read_bytes()).hexdigest()
    assert state["sha256"]["nets.safetensors"] == digest
    # Shipped as an export (float16 network, bfloat16 optimiser, no replay), it evaluates and
    # a new run continues from it.
    export = tmp_path / "export"
    res = cli("export", run, "--out", str(export))
    assert res.returncode == 0 and f"--init {export}" in res.stdout, res.stderr[-3000:]
    exported = json.loads((export / "state.json").read_text())
    assert exported["episodes"] == 3 and exported["export"]["replay"] == "not shipped"
    for f, sha in exported["sha256"].items():
        assert hashlib.sha256((export / f).read_bytes()).hexdigest() == sha
    res = cli("train", "--run", str(tmp_path / "cont"), "--init", str(export), "--episodes", "4",
              "--min-replay", "1", "--max-blows", "1", "--quiet")  # fmt: skip
    assert res.returncode == 0 and "episode 3, a fresh replay" in res.stdout, res.stderr[-3000:]
    cont = json.loads((tmp_path / "cont" / "bag" / "state.json").read_text())
    assert cont["episodes"] == 4 and cont["added"] == 1 and cont["last_loss"] < 5.0
    out = tmp_path / "ev"
    res = cli("eval", "--method", "dextairity", "--checkpoint", str(export), "--episodes", "1",
              "--workers", "1", "--max-blows", "2", "--out", str(out), "--quiet")  # fmt: skip
    assert res.returncode == 0, res.stderr[-3000:]
    data = json.loads((out / "results.json").read_text())
    assert data["network"]["sha256"] == exported["sha256"]["nets.safetensors"]
    assert data["network"]["episodes"] == 3
    (ep,) = data["results"][0]["per_episode"]
    for a in ep["actions"]:  # blows the network chose, inside the action space
        spec = bag_action_spec()
        assert np.allclose(spec.bag_blow(spec.bag_normalised(a)).as_tuple(), a)
        assert np.all(np.abs(spec.bag_normalised(a)) <= 1.0 + 1e-6)
    assert cli("eval", "--method", "dextairity", "--out", str(out)).returncode == 2


def test_bench_bag_reports_each_methods_cost() -> None:
    import json
    import subprocess
    import sys

    res = subprocess.run(
        [sys.executable, "-m", "services.cli", "bench", "bag", "--episodes", "1",
         "--max-blows", "1", "--checkpoint", str(SHIPPED), "--json"],
        capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert res.returncode == 0, res.stderr[-3000:]
    r = json.loads(res.stdout)
    assert set(r["methods"]) == {"shake", "dextairity-fixed", "dextairity"}
    for name, m in r["methods"].items():
        assert m["cpu_s_per_episode"] > 0 and 0 < m["ms_per_frame"] < 1000, (name, m)
    assert r["methods"]["dextairity-fixed"]["blows_per_episode"] == 1.0
    assert r["methods"]["shake"]["blows_per_episode"] == 0.0
    assert r["particles"] > 500 and 0 < r["cpu_s_per_update"] < 10


def test_a_bag_run_trains_the_bag_network_through_the_services_records_and_views_it(
    tmp_path,
) -> None:
    """`dextairity launch --task bag-train`: a sim actor runs the bag cell behind the
    environment contract and streams every blow over Zenoh; the learner stores each episode
    (MCAP: the heights the network saw as a 32FC1 image, the action, the open label; the view
    with the side camera's areas and the threshold) and trains the bag network with binary
    cross-entropy; `view` shows the bag tab; `eval --task bag-train --checkpoint RUN` blows
    with the run's network."""
    import json
    import subprocess
    import sys

    from shared.recording.episodes import read_episode
    from shared.viewing.rrd import read_rrd

    def cli(*args: str, timeout: int = 600) -> subprocess.CompletedProcess:
        return subprocess.run([sys.executable, "-m", "services.cli", *args],
                              capture_output=True, text=True, timeout=timeout)  # fmt: skip

    from shared.learning.learner import net_hashes

    run = tmp_path / "bagrun"
    # Pre-trained in simulation (the shipped bag network), fine-tuned here, one episode in 11
    # held out as validation (the paper's 400 of 4,400): actor-0's episode 0 is one.
    res = cli("launch", "--task", "bag-train", "--actors", "1", "--episodes", "2", "--run",
              str(run), "--min-replay", "1", "--max-steps", "1", "--init", str(SHIPPED),
              "--explore-from", "1600", "--validation-every", "11", "--quiet")  # fmt: skip
    assert res.returncode == 0, res.stderr[-3000:]
    state = json.loads((run / "checkpoint" / "state.json").read_text())
    assert state["config"]["stage"] == "bag" and state["episodes"] == 2
    init = state["extra"]["init"]
    assert init["nets_sha256"] == net_hashes(SHIPPED) and init["episodes"] == 675
    # Episode 0 held out (stored, never trained on), episode 1 trained on.
    assert state["replay_added"] == {"bag": 1} and state["held_added"] == {"bag": 1}
    assert state["updates"]["bag"] >= 1
    assert 0.0 < state["last_loss"]["bag"] < 5.0  # a BCE of a logit, not an MSE of coverage
    assert 0.0 < state["val_loss"]["bag"] < 5.0
    log = (run / "logs" / "learner.log").read_text()
    assert "actor-0 episode 0 (1 transitions" in log and "held out for validation" in log
    assert '"val_sizes": {"bag": 1}' in log
    files = sorted((run / "episodes" / "actor-0").glob("*.mcap"))
    assert len(files) == 2
    for f in files:
        ep = read_episode(f)
        ((_h, sample, _m),) = ep["transitions"]
        (view,) = ep["views"]
        end = ep["end"]
        assert end.task == "bag-train" and end.method == "dextairity" and end.complete
        h = sample.fields["image"]
        assert sample.net == "bag" and h.shape == (64, 64) and h.dtype == np.float32
        assert 0.3 < h.max() < 1.2 and (h == 0).mean() > 0.3  # the hanging bag, the table
        assert view.kind == "bag-blow" and len(view.areas) == 40 and view.side.data
        assert view.threshold == pytest.approx(open_threshold(TRAIN), rel=1e-6)
        # The label, the view and the episode end say the same: mean area over threshold.
        ratio = float(np.mean(view.areas)) / view.threshold
        assert view.coverage_after == pytest.approx(ratio, rel=1e-5)
        assert end.coverage[-1] == pytest.approx(ratio, rel=1e-5)
        assert float(sample.fields["target"]) == (1.0 if ratio >= 1.0 else 0.0)
        np.testing.assert_allclose(sample.fields["a"], view.blow_action, rtol=1e-6)
    # Training curves of a bag run: the share opened and the held-out loss.
    res = cli("curves", str(run))
    opened = [float(read_episode(f)["end"].coverage[-1] >= 1.0) for f in files]
    assert res.returncode == 0, res.stderr[-3000:]
    assert f"opened {opened[0]:.2f} of the first 1, {opened[1]:.2f} of the last 1" in res.stdout
    assert (run / "curves.png").stat().st_size > 10_000
    data = json.loads((run / "curves.json").read_text())
    assert [e["open"] for e in data["per_episode"]] == [bool(o) for o in opened]
    rrd = tmp_path / "bag.rrd"
    res = cli("view", str(run), "--save", str(rrd), "--quiet")
    assert res.returncode == 0, res.stderr[-3000:]
    rows = read_rrd(rrd)
    areas = [r for r in rows.get("/actor-0/bag/area", []) if "Scalars:scalars" in r]
    assert len(areas) == 2 * 40 and "/actor-0/side" in rows
    out = tmp_path / "ev"
    res = cli("eval", "--task", "bag-train", "--method", "dextairity", "--checkpoint", str(run),
              "--episodes", "1", "--max-blows", "1", "--workers", "1", "--out", str(out),
              "--quiet")  # fmt: skip
    assert res.returncode == 0, res.stderr[-3000:]
    net = json.loads((out / "results.json").read_text())["network"]
    assert net["episodes"] == 2 and net["sha256"] == state["sha256"]["nets.safetensors"]

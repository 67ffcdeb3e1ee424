"""Step views, their MCAP topics, the learner's metrics file, Rerun logging read back with
Rerun's own reader, and live streaming that never holds the caller up."""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from shared.envs.contract import Blow, Grasp, Observation
from shared.envs.episode import Decision, Step
from shared.envs.unfold import BLOW_PX, BLOW_RZ
from shared.recording.episodes import EpisodeWriter, MetricsLog, read_episode, read_metrics
from shared.schema import dextairity_pb2 as pb
from shared.schema.messages import (
    Headers,
    decode_episode_end,
    decode_metrics,
    decode_view,
    encode_episode_end,
    encode_metrics,
)
from shared.viewing.live import LiveRerun, RerunTarget, parse_target
from shared.viewing.rerun_log import APP, RunLogger, blow_tick, heatmap, step_tick
from shared.viewing.rrd import read_rrd, recordings
from shared.viewing.views import encode_step, view_arrays

R = 64


def _obs(seed: int = 0, coverage: float = 0.4) -> Observation:
    rng = np.random.default_rng(seed)
    rgb = np.zeros((R, R, 3), np.uint8)
    rgb[16:48, 10:54] = (200, 40, 90)  # a flat "cloth": JPEG keeps it within a few levels
    mask = rgb[..., 0] > 0
    depth = np.full((R, R), 1.0) - 0.01 * rng.random((R, R))
    return Observation(rgb, depth, mask, coverage)


def _grasp_step(values: np.ndarray | None) -> Step:
    info = None
    if values is not None:
        info = {"policy": "learned", "values": values, "predicted": float(values[30, 20])}
    d = Decision(Grasp((20.0, 30.0), math.radians(30)), {"k": 1, "u": 20, "v": 30}, info)
    pts = np.array([[20.0, 30.0], [45.0, 44.0]])
    return Step("grasp", 2, -1, _obs(), d, 0.71, points=pts)


def _blow_step(b: int, learned: bool = True) -> Step:
    rng = np.random.default_rng(b)
    cand = rng.uniform(-1, 1, (64, 2)).astype(np.float32)
    scores = rng.random(64).astype(np.float32)
    best = int(np.argmax(scores))
    a = cand[best]
    info = {"policy": "learned", "candidates": cand, "scores": scores, "predicted": 0.6}
    if not learned:
        a, info = cand[0], {"policy": "explore"}
    d = Decision(Blow(float(a[0]) * BLOW_PX, float(a[1]) * BLOW_RZ), {"a": a}, info)
    blower = np.array([[32.0, 60.0], [30.0, 40.0]])
    return Step(
        "blow", 2, b, _obs(b, 0.5 + 0.05 * b), d, 0.55 + 0.05 * b, blower=blower,
        blow_action=(float(a[0]), float(a[1])),
    )  # fmt: skip


def _values() -> np.ndarray:
    yy, xx = np.mgrid[0:R, 0:R]
    return (0.2 + 0.6 * xx / (R - 1) + 0.0 * yy).astype(np.float32)


# ------------------------------------------------------------------------------ messages
def test_step_view_round_trip_keeps_image_values_and_geometry() -> None:
    h = Headers("r", "actor-0")
    st = _grasp_step(_values())
    v = decode_view(encode_step(h.next(), st, episode=7, index=3, weights_version=12))
    assert (v.episode, v.index, v.step, v.blow, v.kind) == (7, 3, 2, -1, "grasp")
    assert (v.policy, v.weights_version) == ("learned", 12)
    assert list(v.pixel) == [20.0, 30.0] and v.angle == pytest.approx(math.radians(30))
    assert list(v.points) == [20.0, 30.0, 45.0, 44.0]
    assert v.predicted == pytest.approx(_values()[30, 20], abs=1e-6)
    assert (v.coverage_before, v.coverage_after) == (pytest.approx(0.4), pytest.approx(0.71))
    rgb, values = view_arrays(v)
    err = np.abs(rgb.astype(int) - st.obs.rgb)  # JPEG, quality 90: edges blur a little
    assert err.mean() < 3 and err[20:44, 14:50].max() <= 8
    np.testing.assert_allclose(rgb[32, 32], (200, 40, 90), atol=8)  # RGB order, not BGR
    # The value map is 8-bit between its extremes: within half a level of the truth.
    assert values.shape == (R, R)
    assert np.abs(values - _values()).max() <= 0.5 / 255 * 0.6 + 1e-6


def test_blow_view_carries_candidates_and_scores() -> None:
    st = _blow_step(1)
    v = decode_view(encode_step(Headers("r", "a").next(), st, 0, 1))
    cand = np.asarray(v.candidates).reshape(-1, 2)
    assert cand.shape == (64, 2) and len(v.scores) == 64
    np.testing.assert_allclose(cand, st.decision.info["candidates"], atol=1e-7)
    assert np.argmax(v.scores) == np.argmax(st.decision.info["scores"])
    np.testing.assert_allclose(v.blow_action, cand[np.argmax(v.scores)], atol=1e-6)
    assert not v.value_map.data and not v.pixel
    explore = decode_view(encode_step(Headers("r", "a").next(), _blow_step(1, False), 0, 1))
    assert explore.policy == "explore" and not explore.scores and math.isnan(explore.predicted)


@pytest.mark.parametrize(
    ("edit", "needle"),
    [
        (lambda m: setattr(m, "kind", "dance"), "kind = 'dance'"),
        (lambda m: setattr(m, "policy", "magic"), "policy = 'magic'"),
        (lambda m: setattr(m.image, "format", "bmp"), "image.format = 'bmp'"),
        (lambda m: m.scores.append(0.5), "2 per score"),
        (lambda m: m.points.append(1.0), "points has 5 values"),
        (lambda m: setattr(m, "angle", float("nan")), "non-finite"),
        (lambda m: setattr(m, "coverage_after", 7.0), "coverage_after = 7.0"),
    ],
)
def test_decode_view_names_the_bad_field(edit, needle) -> None:
    m = pb.StepView.FromString(encode_step(Headers("r", "a").next(), _grasp_step(None), 0, 0))
    edit(m)
    with pytest.raises(ValueError, match=needle.replace("(", r"\(").replace(")", r"\)")):
        decode_view(m.SerializeToString())


# ------------------------------------------------------------------------------ MCAP
def test_episode_file_holds_views_on_foxglove_image_topics(tmp_path: Path) -> None:
    h = Headers("r", "actor-0")
    w = EpisodeWriter(tmp_path, "actor-0", 5)
    steps = [_grasp_step(_values()), *(_blow_step(b) for b in range(4))]
    for i, st in enumerate(steps):
        w.view(encode_step(h.next(), st, 5, i, 3))
    end = decode_episode_end(
        encode_episode_end(h.next(), episode=5, coverage=[0.3, 0.7], views=5, complete=True)
    )
    path = w.finish(end, stored=11)
    with path.open("rb") as f:
        summary = make_reader(f).get_summary()
    topics = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
    assert topics["/view/top"] == "foxglove.CompressedImage"
    assert topics["/view/value"] == "foxglove.CompressedImage"
    assert topics["/view/step"] == "dextairity.StepView"
    counts = {
        summary.channels[i].topic: n for i, n in summary.statistics.channel_message_counts.items()
    }
    assert counts["/view/top"] == 5 and counts["/view/value"] == 1  # only the learned grasp
    ep = read_episode(path)
    assert [v.index for v in ep["views"]] == [0, 1, 2, 3, 4]
    assert [v.kind for v in ep["views"]] == ["grasp"] + ["blow"] * 4
    assert ep["views"][0].value_map.format == "png" and ep["views"][1].image.format == "jpeg"
    assert ep["metadata"]["episode"]["stored"] == "11"
    assert ep["metadata"]["episode"]["views"] == "5"


def test_metrics_log_survives_a_cut(tmp_path: Path) -> None:
    log = MetricsLog(tmp_path)
    h = Headers("r", "learner")
    for k in range(6):
        log.write(encode_metrics(h.next(), episodes=k, losses={"grasp": 1.0 / (k + 1)}))
    # No finish (a crash), and the last bytes lost: every whole message before is read.
    log._file.close()
    data = log.path.read_bytes()
    log.path.write_bytes(data[:-20])
    got = read_metrics(tmp_path)
    assert [m.episodes for m in got] == [0, 1, 2, 3, 4][: len(got)] and len(got) >= 5
    assert got[2].losses["grasp"] == pytest.approx(1 / 3)


# ------------------------------------------------------------------------------ Rerun
def _episode_end(h: Headers) -> pb.EpisodeEnd:
    return decode_episode_end(
        encode_episode_end(
            h.next(),
            episode=4,
            method="dextairity",
            task="normal-rect",
            seed=104,
            coverage=[0.3, 0.5, 0.7],
            blow_coverage=[0.4, 0.45, 0.5, 0.52, 0.6, 0.65, 0.7, 0.72],
            views=5,
            complete=True,
        )
    )


def test_recording_holds_the_views_and_values(tmp_path: Path) -> None:
    import rerun as rr

    path = tmp_path / "r.rrd"
    rec = rr.RecordingStream(APP, recording_id="unit")
    rec.save(str(path))
    log = RunLogger(rec)
    h = Headers("r", "actor-0")
    views = [_grasp_step(_values()), *(_blow_step(b) for b in range(4))]
    for i, st in enumerate(views):
        v = decode_view(encode_step(h.next(), st, 4, i, 9))
        v.episode = 4
        log.view("actor-0", v, stored=2)
    log.episode("actor-0", _episode_end(h), stored=2, version=9)
    m = pb.LearnerMetrics.FromString(
        encode_metrics(
            h.next(),
            episodes=3,
            losses={"grasp": 0.25},
            eps={"grasp": 0.9},
            replay_sizes={"grasp": 12},
            actor_ids=["actor-0", "actor-1"],
        )
    )
    log.metrics(decode_metrics(m.SerializeToString()))
    rec.flush()
    rec.disconnect()
    assert recordings(path) == ["unit"]
    rows = read_rrd(path)

    def timed(entity: str) -> list[dict]:
        return [r for r in rows[entity] if "wall_time" in r or "stored" in r]

    # Coverage after each step on the step timeline: start at 8e + 0, after step i at + i + 1.
    cov = timed("/actor-0/coverage/step")
    assert [r["step"] for r in cov] == [step_tick(4, j) for j in range(3)] == [32, 33, 34]
    np.testing.assert_allclose([r["Scalars:scalars"][0] for r in cov], [0.3, 0.5, 0.7])
    blows = timed("/actor-0/coverage/blow")
    assert [r["blow"] for r in blows][:4] == [blow_tick(4, 0, b) for b in range(4)]
    np.testing.assert_allclose([r["Scalars:scalars"][0] for r in blows][-1], 0.72)
    # The camera is the JPEG as recorded; the heatmap is the grasp's map coloured.
    tops = timed("/actor-0/top")
    assert len(tops) == 5 and tops[0]["EncodedImage:media_type"] == ["image/jpeg"]
    assert [r["blow"] for r in tops] == [blow_tick(4, 2, -1)] + [
        blow_tick(4, 2, b) for b in range(4)
    ]
    value = [r for r in timed("/actor-0/value") if "Image:buffer" in r]
    assert len(value) == 1
    line = timed("/actor-0/value/action")[0]["LineStrips2D:strips"][0]
    np.testing.assert_allclose(line, [[20, 30], [45, 44]])
    # The blow candidates: 64, the chosen one labelled with predicted and obtained coverage.
    cand = [r for r in timed("/actor-0/candidates/all") if "Points2D:positions" in r]
    assert len(cand) == 4 and all(len(r["Points2D:positions"]) == 64 for r in cand)
    chosen = [r for r in timed("/actor-0/candidates/chosen") if "Points2D:labels" in r]
    assert chosen[0]["Points2D:labels"] == ["learned: predicted 0.600, obtained 0.550"]
    arrow = timed("/actor-0/top/blower")[1]
    np.testing.assert_allclose(arrow["Arrows2D:vectors"], [[-2, -20]])
    info = timed("/actor-0/info")[0]["TextDocument:text"][0]
    assert "seed 104" in info and "weights version 9" in info and "0.300 -> 0.700" in info
    # Across the run.
    final = timed("/training/coverage/final")
    assert final[0]["stored"] == 2 and final[0]["Scalars:scalars"] == [pytest.approx(0.7)]
    assert timed("/learner/loss/grasp")[0]["Scalars:scalars"] == [0.25]
    assert timed("/learner/alive/actor-1")[0]["Scalars:scalars"] == [1.0]


def test_heatmap_follows_the_values() -> None:
    under = np.full((R, R, 3), 128, np.uint8)
    hm = heatmap(_values(), under)
    # viridis: low values dark purple, high values yellow (red + green high).
    assert hm[:, 0, 2].mean() > hm[:, 0, 1].mean() and hm[:, -1, 1].mean() > 150


# ------------------------------------------------------------------------------ live
def test_parse_target_names_what_is_wrong() -> None:
    assert parse_target(None) is None
    assert parse_target(["spawn"]) == RerunTarget("spawn")
    assert parse_target(["connect"]).arg.startswith("rerun+http://127.0.0.1:9876")
    assert parse_target(["save", "a/b.rrd"]).for_process("actor-0").arg == "a/b.actor-0.rrd"
    for bad, needle in (
        (["show"], "expected spawn, connect"),
        (["save"], "one FILE.rrd"),
        (["save", "x.mcap"], "ending in .rrd"),
        (["connect", "localhost:9876"], "Rerun gRPC URL"),
        (["spawn", "x"], "no argument"),
    ):
        with pytest.raises(ValueError, match=needle):
            parse_target(bad)


def test_live_logging_never_blocks_and_drops_beyond_its_rate(tmp_path: Path) -> None:
    # A viewer address where nobody listens: logging must go on at full speed.
    live = LiveRerun(
        RerunTarget("connect", "rerun+http://127.0.0.1:9/proxy"),
        "live",
        ["actor-0"],
        max_queue=8,
        max_view_hz=1.0,
        burst=5,
        log=lambda s: None,
    )
    payload = encode_step(Headers("live", "actor-0").next(), _blow_step(0), 0, 0)
    t0 = time.perf_counter()
    accepted = sum(live.view("actor-0", payload) for _ in range(500))
    put_s = time.perf_counter() - t0
    assert accepted == 5  # the burst, then the 1 Hz rate
    assert live.dropped == 495
    assert put_s < 0.5  # 500 calls: the caller never waits for the viewer
    t0 = time.perf_counter()
    live.close(timeout=3.0)
    assert time.perf_counter() - t0 < 10.0


def test_live_save_writes_a_recording(tmp_path: Path) -> None:
    path = tmp_path / "live.rrd"
    live = LiveRerun(RerunTarget("save", str(path)), "run7", ["actor-0"], log=lambda s: None)
    h = Headers("run7", "actor-0")
    for i, st in enumerate([_grasp_step(_values()), _blow_step(0)]):
        assert live.view("actor-0", encode_step(h.next(), st, 4, i))
    assert live.episode("actor-0", _episode_end(h).SerializeToString())
    live.close()
    assert live.errors == 0 and live.logged == 3
    rows = read_rrd(path)
    assert recordings(path) == ["run7"]
    assert len([r for r in rows["/actor-0/top"] if "EncodedImage:blob" in r]) == 2
    assert len([r for r in rows["/actor-0/coverage/step"] if "Scalars:scalars" in r]) == 3


def test_actor_envs_get_a_rerun_file_each() -> None:
    from services.actor.service import COMMAND, child_argv
    from shared.options import from_args

    argv = ["--run", "r", "--envs", "2", "--id", "a", "--rerun", "save", "x/live.rrd"]
    cfg = from_args(COMMAND.config, COMMAND.parser().parse_args(argv))
    children = [child_argv(argv, cfg, k) for k in range(2)]
    slots = [c[c.index("--slot") + 1] for c in children]
    assert slots == ["0", "1000"]  # shared.seeds.env_slot: each child its own seed range
    assert [c[c.index("--id") + 1] for c in children] == ["a-0", "a-1"]
    tails = [c[c.index("--rerun") :] for c in children]
    assert tails == [["--rerun", "save", "x/live.a-0.rrd"], ["--rerun", "save", "x/live.a-1.rrd"]]
    assert all(c.count("--rerun") == 1 for c in children)


def test_blow_gains_come_from_the_held_and_blow_coverage() -> None:
    """Each blow step's gain: after it minus before it (the first: the held cloth after its
    grasp); the same from an EpisodeResult, an EpisodeEnd and eval's summary."""
    from shared.envs.episode import EpisodeResult
    from shared.evaluation.evaluate import summarise
    from shared.viewing.curves import blow_gains

    blows = [[0.5, 0.55, 0.5, 0.6], [0.7, 0.8, 0.8, 0.85]]
    res = EpisodeResult(
        "dextairity-fixed", "xlarge-rect", 1_000_000, [0.3, 0.6, 0.8], blows, held=[0.4, 0.6]
    )
    want = [[0.1, 0.05, -0.05, 0.1], [0.1, 0.1, 0.0, 0.05]]
    assert np.allclose(res.blow_gains(), want)
    end = decode_episode_end(encode_episode_end(Headers("r", "a").next(), complete=True,
                                                **res.end_fields()))  # fmt: skip
    assert np.allclose(blow_gains(end), want, atol=1e-6)
    row = summarise("dextairity-fixed", "xlarge-rect", [res.to_dict()])
    assert [round(g["mean"], 6) for g in row["gain_per_blow_step"]] == [0.1, 0.075, -0.025, 0.075]


def test_blow_stats_file_names_the_episode_and_step_of_every_row(tmp_path: Path) -> None:
    """`dextairity blow-stats` on a run's episode files: each per-step row names its source,
    episode, seed and step, and carries that step view's action and coverages."""
    import json
    import subprocess
    import sys

    h = Headers("r", "actor-0")
    want = []
    for source, episode, seed in (("actor-0", 3, 17), ("actor-1", 8, 100_021)):
        w = EpisodeWriter(tmp_path / "episodes", source, episode)
        steps = [_grasp_step(None), *(_blow_step(b, learned=b % 2 == 0) for b in range(3))]
        for i, st in enumerate(steps):
            w.view(encode_step(h.next(), st, episode, i, 3))
            if st.kind == "blow":
                want.append([source, f"{episode:06d}", seed, i, st.blow, *st.blow_action])
        end = encode_episode_end(h.next(), episode=episode, seed=seed, coverage=[0.3, 0.7],
                                 views=len(steps), complete=True)  # fmt: skip
        w.finish(decode_episode_end(end), stored=len(steps))
    out = tmp_path / "stats.json"
    res = subprocess.run(
        [sys.executable, "-m", "services.cli", "blow-stats", str(tmp_path), "--out", str(out)],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert res.returncode == 0, res.stderr
    st = json.loads(out.read_text())
    cols = st["per_step"]["columns"]
    assert cols[:4] == ["source", "episode", "seed", "step"]
    rows = st["per_step"]["rows"]
    assert st["blow_steps"] == len(rows) == 6
    got = [[*r[:4], int(r[cols.index("blow")]), r[cols.index("px")], r[cols.index("rz")]]
           for r in rows]  # fmt: skip
    for g, w_ in zip(got, want, strict=True):
        assert g[:5] == w_[:5]
        assert g[5:] == pytest.approx(w_[5:], abs=1e-4)
    greedy = [r[cols.index("greedy")] for r in rows]
    assert greedy == [1.0, 0.0, 1.0] * 2
    eps = st["per_episode"]
    assert [(e["source"], e["seed"], len(e["blow_steps"])) for e in eps] == [
        ("actor-0", 17, 3), ("actor-1", 100_021, 3)]  # fmt: skip

"""Learner and actors as real processes over Zenoh on loopback: episodes arrive, are stored
once, match what was sent; bad messages are refused; crashes lose nothing acknowledged."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from shared.recording.episodes import read_episode
from shared.schema.messages import (
    SCHEMA_VERSION,
    Headers,
    Sample,
    decode_episode_end,
    decode_transition,
    encode_episode_end,
    encode_transition,
)
from shared.transport.outbox import TRANSITION, VIEW, Outbox
from shared.transport.session import free_port

pytestmark = [pytest.mark.integration, pytest.mark.slow]

SMALL = ["--resolution", "16", "--max-steps", "1", "--task", "normal-rect"]
NETS = ["--width", "8", "--blocks", "0"]


def cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "services.cli", *args]


def start(args: list[str], log: Path) -> subprocess.Popen:
    return subprocess.Popen(cli(*args), stdout=log.open("a"), stderr=subprocess.STDOUT)


def wait_for(pred, timeout: float, what: str) -> None:
    t = time.time() + timeout
    while time.time() < t:
        if pred():
            return
        time.sleep(0.2)
    raise AssertionError(f"timed out waiting for {what}")


def progress(log: Path) -> dict:
    lines = [x for x in log.read_text().splitlines() if x.startswith("progress ")]
    return json.loads(lines[-1][len("progress ") :]) if lines else {}


def stored_files(root: Path) -> list[Path]:
    return sorted(root.glob("episodes/*/*.mcap"))


def test_two_actors_and_a_learner(tmp_path: Path) -> None:
    ep = f"tcp/127.0.0.1:{free_port()}"
    common = ["--run", "t1", "--runs-root", str(tmp_path)]
    learner = start(
        ["learner", *common, "--listen", ep, "--episodes", "6", "--min-replay", "2", *NETS],
        tmp_path / "learner.log",
    )
    actors = [
        start(
            [
                "actor",
                *common,
                "--connect",
                ep,
                "--id",
                f"a{k}",
                "--slot",
                str(k),
                "--keep-sent",
                *SMALL,
                *NETS,
            ],
            tmp_path / f"a{k}.log",
        )
        for k in range(2)
    ]
    assert learner.wait(400) == 0, (tmp_path / "learner.log").read_text()[-3000:]
    for a in actors:
        a.send_signal(signal.SIGTERM)
    assert [a.wait(120) for a in actors] == [0, 0]
    run = tmp_path / "t1"
    m = progress(tmp_path / "learner.log")
    assert m["episodes"] == 6 and m["rejected"] == 0
    assert m["weights_version"] >= 1 and m["updates"]["blow"] > 0
    # The actors followed the learner's weights (an actor that started before the learner
    # asks for them between episodes until it has some); the run's end stopped them (exit 0).
    versions = [
        int(line.rsplit("weights v", 1)[1])
        for k in range(2)
        for line in (tmp_path / f"a{k}.log").read_text().splitlines()
        if "weights v" in line
    ]
    assert max(versions) >= 0
    for k in range(2):
        assert "the learner says the run is complete" in (tmp_path / f"a{k}.log").read_text()
    # Every stored episode is one readable MCAP file holding exactly what its actor sent.
    files = stored_files(run)
    assert len(files) == 6
    sent = {}
    for k in range(2):
        for e, recs in Outbox(run / "actors" / f"a{k}").sent():
            sent[f"a{k}", e] = recs
    assert set(sent) == {(p.parent.name, int(p.stem)) for p in files}
    for p in files:
        got = read_episode(p)
        recs = sent[p.parent.name, int(p.stem)]
        want = [decode_transition(x) for kind, x in recs if kind == TRANSITION]
        assert len(got["transitions"]) == len(want) >= 1
        views = [x for kind, x in recs if kind == VIEW]
        assert [v.SerializeToString() for v in got["views"]] == views  # byte for byte
        for (_, s1, m1), (_, s2, m2) in zip(got["transitions"], want, strict=True):
            assert m1 == m2 and s1.net == s2.net
            np.testing.assert_array_equal(s1.fields["image"], s2.fields["image"])
            assert s1.fields["target"] == s2.fields["target"]
        end = decode_episode_end(recs[-1][1])
        assert list(got["end"].coverage) == list(end.coverage)
        assert got["metadata"]["episode"]["complete"] == "true"


def _put(ep: str, key: str, payload: bytes) -> None:
    import zenoh

    from shared.transport.session import open_session

    s = open_session(connect=[ep])
    time.sleep(0.5)
    s.put(key, payload, congestion_control=zenoh.CongestionControl.BLOCK)
    time.sleep(0.3)
    s.close()


def test_bad_messages_are_rejected_counted_and_survived(tmp_path: Path) -> None:
    ep = f"tcp/127.0.0.1:{free_port()}"
    common = ["--run", "t2", "--runs-root", str(tmp_path)]
    log = tmp_path / "learner.log"
    learner = start(["learner", *common, "--listen", ep, "--episodes", "1", *NETS], log)
    wait_for(lambda: "listening" in log.read_text(), 120, "the learner")
    key = "dextairity/t2/transitions/intruder"
    good = Sample(
        "blow",
        {
            "image": np.zeros((128, 128, 3), np.uint8),
            "a": np.zeros(2, np.float32),
            "target": np.float32(0.5),
        },
    )
    _put(ep, key, b"\x08\x96\x01 not a transition")  # malformed
    wrong = bytearray(encode_transition(Headers("t2", "intruder").next(), good, 0, 0))
    wrong[wrong.index(bytes([8, SCHEMA_VERSION])) + 1] = 9  # header.schema_version = 9
    _put(ep, key, bytes(wrong))
    _put(ep, key, b"\x00" * (5 << 20))  # oversize
    _put(ep, key, encode_transition(Headers("t2", "someone-else").next(), good, 0, 0))
    wait_for(lambda: progress(log).get("rejected") == 4, 30, "4 rejections")
    text = log.read_text()
    for why in ("malformed", "schema_version = 9", "oversize", "unknown source"):
        assert why in text, why
    # Still alive: an actor's episode is stored and the learner stops as asked.
    actor = start(
        ["actor", *common, "--connect", ep, "--id", "a0", *SMALL, *NETS], tmp_path / "a0.log"
    )
    assert learner.wait(300) == 0, text[-3000:]
    actor.send_signal(signal.SIGTERM)
    assert actor.wait(60) == 0
    assert progress(log)["episodes"] == 1


def test_killed_actor_and_learner_lose_nothing_acknowledged(tmp_path: Path) -> None:
    ep = f"tcp/127.0.0.1:{free_port()}"
    common = ["--run", "t3", "--runs-root", str(tmp_path)]
    run = tmp_path / "t3"
    llog = tmp_path / "learner.log"
    learner = start(["learner", *common, "--listen", ep, "--checkpoint-every", "2", *NETS], llog)
    wait_for(lambda: "listening" in llog.read_text(), 120, "the learner")
    alog = tmp_path / "a0.log"
    actor_args = ["actor", *common, "--connect", ep, "--id", "a0", "--keep-sent", *SMALL, *NETS]
    actor_args[actor_args.index("--max-steps") + 1] = "2"  # wider windows to kill in
    actor = start(actor_args, alog)
    box = Outbox(run / "actors" / "a0")

    # kill -9 the actor in the middle of an episode (one with transitions sent, no end yet),
    # after it has finished at least one.
    def mid_episode() -> bool:
        return "episode 0 " in alog.read_text() and any(recs for _, recs in box.abandoned())

    t = time.time() + 300
    while not mid_episode():
        assert time.time() < t, "timed out waiting for an episode in progress"
        time.sleep(0.01)
    os.kill(actor.pid, signal.SIGKILL)
    actor.wait(30)
    before = progress(llog).get("episodes", 0)
    unacked_before = {e for e, _ in box.unacked()}
    actor = start(actor_args, alog)
    wait_for(lambda: "was cut short" in alog.read_text(), 120, "the restart")
    wait_for(lambda: progress(llog).get("episodes", 0) >= before + 2, 300, "more episodes")
    # kill -9 the learner; restart it with --resume: the actor reconnects by itself.
    os.kill(learner.pid, signal.SIGKILL)
    learner.wait(30)
    learner = start(
        ["learner", *common, "--listen", ep, "--resume", "--checkpoint-every", "2", *NETS], llog
    )
    wait_for(lambda: llog.read_text().count("listening") == 2, 120, "the learner's restart")
    n0 = len(stored_files(run))
    wait_for(lambda: len(stored_files(run)) >= n0 + 2, 300, "episodes after the restart")
    actor.send_signal(signal.SIGTERM)
    assert actor.wait(120) == 0
    learner.send_signal(signal.SIGTERM)
    assert learner.wait(120) == 0
    files = stored_files(run)
    stored = {int(p.stem) for p in files}
    acked = {e for e, _ in box.sent()}
    assert acked <= stored, "every acknowledged episode is stored"
    assert unacked_before <= stored | {e for e, _ in box.unacked()}
    ends = [read_episode(p)["end"] for p in files]
    assert len(files) == len(stored)  # one file per episode: none stored twice
    # The episode cut by the kill is recorded as incomplete, never mixed into another.
    assert sum(1 for e in ends if not e.complete) == 1
    for p, end in zip(files, ends, strict=True):
        got = read_episode(p)
        steps = [m["step"] for _, _, m in got["transitions"]]
        assert steps == sorted(set(steps))
        if end.complete:
            assert len(steps) == end.transitions
    m = progress(llog)
    assert m["episodes"] == sum(1 for e in ends if e.complete)


def test_launch_runs_a_learner_and_actors_until_e_episodes(tmp_path: Path) -> None:
    from shared.learning.learner import Learner, LearnerConfig, export_weights

    # A grasp-stage export (launch's default network size) to start the run's networks from.
    src = Learner(LearnerConfig(stage="grasp", seed=5))
    src.episodes = 40  # as if it had learned from 40 episodes
    init = export_weights(src.save(tmp_path / "src" / "checkpoint"), tmp_path / "init")
    res = subprocess.run(
        cli(
            "launch",
            "--init",
            str(init),
            "--explore-from",
            "1600",
            "--actors",
            "2",
            "--episodes",
            "3",
            "--run",
            "L",
            "--runs-root",
            str(tmp_path),
            "--resolution",
            "16",
            "--max-steps",
            "1",
            "--contact",
            "particle",
            "--updates-per-episode",
            "3",
            "--quiet",
            "--rerun",
            "save",
            str(tmp_path / "live.rrd"),
        ),
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert res.returncode == 0, res.stderr[-3000:]
    assert f"writing {tmp_path}/L" in res.stderr and "exit codes [0, 0, 0]" in res.stderr
    files = stored_files(tmp_path / "L")
    assert len(files) == 3
    state = json.loads((tmp_path / "L" / "checkpoint" / "state.json").read_text())
    assert state["config"]["updates_per_episode"] == 3.0  # launch passed it to the learner
    from shared.learning.learner import net_hashes

    assert state["extra"]["init"] == {"from": str(init), "episodes": 40, "episodes_total": 40,
                                      "nets_sha256": net_hashes(init)}  # fmt: skip
    # An export of the run counts its ancestry's episodes, and says where it started.
    meta = json.loads((export_weights(tmp_path / "L", tmp_path / "x") / "state.json").read_text())
    assert meta["episodes"] == 3 and meta["episodes_total"] == 3 + 40
    assert meta["init"]["from"] == str(init)
    assert f"networks from {init}" in (tmp_path / "L" / "logs" / "learner.log").read_text()
    # --explore-from: the schedule goes on from 1,600 episodes (grasp 1 - 50/100, blow floor).
    assert state["extra"]["explore_from"] == 1600
    eps = progress(tmp_path / "L" / "logs" / "learner.log")["eps"]
    assert eps["grasp"] == pytest.approx(1 - (1600 + 3) / 32 / 100) and eps["blow"] == 0.1
    assert (tmp_path / "L" / "logs" / "actor-1.log").exists()
    for k in range(2):  # the actors simulate with the model launch was given
        assert "particle contact" in (tmp_path / "L" / "logs" / f"actor-{k}.log").read_text()
    # Every step's view travelled with the episode; the learner's metrics are on disk.
    episodes = [read_episode(p) for p in files]
    for ep in episodes:
        assert len(ep["views"]) == ep["end"].views >= 1
        assert [v.index for v in ep["views"]] == list(range(ep["end"].views))
        assert ep["views"][0].kind == "grasp" and ep["views"][0].image.format == "jpeg"
    assert sorted(int(ep["metadata"]["episode"]["stored"]) for ep in episodes) == [0, 1, 2]
    from shared.recording.episodes import read_metrics

    metrics = read_metrics(tmp_path / "L" / "learner")
    assert metrics and metrics[-1].episodes == 3
    assert {a for m in metrics for a in m.actor_ids} == {"actor-0", "actor-1"}
    # The learner streamed both actors' views, the stored episodes and its metrics live.
    from shared.viewing.rrd import read_rrd

    rows = read_rrd(tmp_path / "live.rrd")
    for actor in ("actor-0", "actor-1"):
        mine = [ep for ep, p in zip(episodes, files, strict=True) if p.parent.name == actor]
        got = [r for r in rows.get(f"/{actor}/top", []) if "EncodedImage:blob" in r]
        # (views of an episode still running when the learner stopped may come on top)
        assert len(got) >= sum(len(ep["views"]) for ep in mine)
        assert {r["episode"] for r in got} >= {ep["end"].episode for ep in mine}
    finals = [r for r in rows["/training/coverage/final"] if "stored" in r]
    assert sorted(r["stored"] for r in finals) == [0, 1, 2]
    assert any("Scalars:scalars" in r for r in rows["/learner/alive/actor-1"])
    # `curves` plots the run from its files, in stored order, and skips a file cut short.
    by_stored = sorted(episodes, key=lambda ep: int(ep["metadata"]["episode"]["stored"]))
    finals = [ep["end"].coverage[-1] for ep in by_stored]
    cut = tmp_path / "L" / "episodes" / "actor-9" / "7.mcap"
    cut.parent.mkdir()
    cut.write_bytes(files[0].read_bytes()[:3000])
    png = tmp_path / "curves.png"
    res = subprocess.run(
        cli("curves", "L", "--runs-root", str(tmp_path), "--out", str(png)),
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert res.returncode == 0, res.stderr
    assert f"3 episodes; mean final coverage {finals[0]:.3f} over the first 1, " in res.stdout
    assert f"{finals[-1]:.3f} over the last 1; wrote {png}" in res.stdout
    assert "skipped" in res.stderr and "actor-9/7.mcap" in res.stderr
    import cv2

    img = cv2.imread(str(png))
    assert img is not None and img.shape[1] > 2 * img.shape[0] and img.std() > 10
    bad = subprocess.run(
        cli("curves", "nope", "--runs-root", str(tmp_path)), capture_output=True, text=True
    )
    assert bad.returncode == 2 and "run = 'nope'" in bad.stderr
    # --compare: runs side by side, and a JSON of what the figure shows, episode by episode.
    both = tmp_path / "both.png"
    res = subprocess.run(cli("curves", "L", "--compare", str(tmp_path / "L"), "--runs-root",
                             str(tmp_path), "--out", str(both)),
                         capture_output=True, text=True, timeout=120)  # fmt: skip
    assert res.returncode == 0, res.stderr
    shown = json.loads(both.with_suffix(".json").read_text())
    assert [r["run"] for r in shown["runs"]] == ["L", "L"] and shown["commit"]
    for r in shown["runs"]:
        assert [e["final"] for e in r["per_episode"]] == pytest.approx(finals)
        assert r["method"] == "dextairity" and any("actor-9" in x for x in r["skipped"])
    assert cv2.imread(str(both)).std() > 10


def test_mcap_recover_command(tmp_path: Path) -> None:
    from shared.recording.episodes import CHUNK_BYTES, EpisodeWriter

    w = EpisodeWriter(tmp_path, "a0", 0)
    h = Headers("r", "a0")
    img = np.random.default_rng(1).integers(0, 256, (128, 128, 3), dtype=np.uint8)
    for i in range(2 * CHUNK_BYTES // img.nbytes + 2):  # two chunks closed, one open
        s = Sample("blow", {"image": img, "a": np.zeros(2, np.float32), "target": np.float32(0.1)})
        w.transition(encode_transition(h.next(), s, 0, i))
    w.abandon()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(w.path.read_bytes()[:-500])
    res = subprocess.run(
        cli("mcap", "recover", str(cut)), capture_output=True, text=True, timeout=120
    )
    assert res.returncode == 0, res.stderr
    fixed = tmp_path / "cut.recovered.mcap"
    assert f"into {fixed}" in res.stdout
    assert len(read_episode(fixed)["transitions"]) >= 1


def test_bench_transport_json() -> None:
    """A small bench transport: every episode of 6 sources in 2 processes stored once by a real
    learner and acknowledged, the raw run received whole, and the weights reach every
    subscriber through shared memory (and not with it off)."""
    res = subprocess.run(
        cli("bench", "transport", "--json", "--sources", "6", "--processes", "2", "--episodes",
            "3", "--steps", "4", "--subscribers", "3", "--weights-mb", "1", "--repeats", "2",
            "--cloths", "1"),
        capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert res.returncode == 0, res.stderr[-2000:]
    r = json.loads(res.stdout)
    ours, raw = r["ingest"]["ours"], r["ingest"]["raw"]
    assert ours["episodes_acked"] == ours["episodes_stored"] == ours["episodes_sent"] == 18
    assert ours["transitions_stored"] == ours["sent"] == 72 and ours["rejected"] == 0
    assert ours["lost"] == 0 and ours["complete"] and ours["learner_exit"] == 0
    assert raw["received"] == raw["sent"] == 72 and r["met"]["nothing_lost"]
    assert 0 < ours["episode_mb_on_disk"] < 4 * 49e3 * 1.2 / 1e6  # compressed images
    assert r["ingest"]["ratio_vs_raw"] == ours["transitions_per_s"] / raw["transitions_per_s"]
    assert r["weights"]["shm"]["through_shared_memory"]
    assert not r["weights"]["tcp"]["through_shared_memory"]
    assert len(r["weights"]["shm"]["to_all_ms_each"]) == 2
    assert 1.0 < r["weights"]["mb"] < 8.0


def test_a_second_environment_joins_a_run_as_a_bridge(tmp_path: Path) -> None:
    """A scripted cloth (recorded observations, no simulator) through the shared source loop
    with role "bridge": the learner, unchanged, follows it, stores its episode and trains on
    it; a source whose networks are another size is refused at the first weights."""
    from shared.acting.source import SourceConfig, run_source
    from shared.envs.cell import Cell
    from shared.transport.follower import ArchitectureMismatch
    from tests.support.scripted import ScriptedCloth, synthetic_frames

    ep = f"tcp/127.0.0.1:{free_port()}"
    log = tmp_path / "learner.log"
    common = ["--run", "b1", "--runs-root", str(tmp_path)]
    learner = start(
        ["learner", *common, "--listen", ep, "--episodes", "1", "--min-replay", "1", *NETS], log
    )
    wait_for(lambda: "listening" in log.read_text(), 120, "the learner")
    base = SourceConfig(run="b1", runs_root=str(tmp_path), connect=(ep,), source_id="bridge-0",
                        episodes=1, max_steps=1, width=8, blocks=0)  # fmt: skip
    with ScriptedCloth(synthetic_frames(), cell=Cell(), task="cloth-unfold") as cell:
        stats = run_source(base, cell, role="bridge", log=lambda s: None)
    assert learner.wait(300) == 0, log.read_text()[-3000:]
    assert stats["episodes"] == 1 and stats["transitions"] == 5 and stats["unacked"] == 0
    text = log.read_text()
    assert "learner: bridge bridge-0 joined" in text
    m = progress(log)
    assert m["episodes"] == 1 and m["rejected"] == 0 and m["updates"]["blow"] > 0
    (path,) = stored_files(tmp_path / "b1")
    assert path.parent.name == "bridge-0"
    got = read_episode(path)
    assert got["end"].task == "cloth-unfold" and len(got["transitions"]) == 5
    assert got["end"].seed == 0  # training slot 0, episode 0
    # Networks of another size: refused with both sizes named, at the first weights.
    log2 = tmp_path / "learner2.log"
    learner = start(["learner", "--run", "b2", "--runs-root", str(tmp_path), "--listen", ep,
                     "--episodes", "1", *NETS], log2)  # fmt: skip
    wait_for(lambda: "listening" in log2.read_text(), 120, "the second learner")
    wide = SourceConfig(run="b2", runs_root=str(tmp_path), connect=(ep,), source_id="b-9",
                        episodes=1, max_steps=1)  # fmt: skip
    try:
        with ScriptedCloth(synthetic_frames(), task="cloth-unfold") as cell:
            with pytest.raises(ArchitectureMismatch, match=r"width 8, blocks 0.*--width 8"):
                run_source(wide, cell, role="bridge", log=lambda s: None)
    finally:
        learner.send_signal(signal.SIGTERM)
        learner.wait(120)


def test_a_restarted_learner_quarantines_an_unreadable_episode_file(tmp_path: Path) -> None:
    """On --resume the learner stores again the episode files its checkpoint does not hold;
    one it cannot read (cut by a crash while written) is moved aside, said and counted, never
    deleted."""
    from services.learner.service import LearnerService, LearnerServiceConfig
    from shared.learning.learner import Learner, LearnerConfig
    from shared.recording.episodes import EpisodeWriter

    lc = LearnerConfig(width=8, blocks=0)
    run = tmp_path / "q1"
    Learner(lc).save(run / "checkpoint")
    h = Headers("q1", "a0")
    sample = Sample("blow", {"image": np.zeros((128, 128, 3), np.uint8),
                             "a": np.zeros(2, np.float32), "target": np.float32(0.4)})  # fmt: skip
    w = EpisodeWriter(run / "episodes", "a0", 2)
    w.transition(encode_transition(h.next(), sample, 2, 0))
    w.finish(decode_episode_end(encode_episode_end(
        h.next(), episode=2, transitions=1, coverage=[0.3, 0.4], complete=True)))  # fmt: skip
    cut = run / "episodes" / "a0" / "000003.mcap"
    cut.write_bytes((run / "episodes" / "a0" / "000002.mcap").read_bytes()[:300])
    said: list[str] = []
    svc = LearnerService(
        LearnerServiceConfig(run="q1", runs_root=str(tmp_path), resume=True, learner=lc),
        log=said.append,
    )
    svc._rebuild_from_disk()
    assert svc.learner.episodes == 1 and ("a0", 2) in svc.stored
    assert not cut.exists()
    kept = run / "quarantine" / "a0" / "000003.mcap"
    assert kept.read_bytes() == (run / "episodes" / "a0" / "000002.mcap").read_bytes()[:300]
    assert svc.counts["quarantined"] == 1 and svc.metrics()["quarantined"] == 1
    assert any("unreadable" in s and str(kept) in s for s in said)


def test_a_sender_resends_only_what_is_due_and_wakes_on_acks(tmp_path: Path) -> None:
    """Over a real Zenoh session, a listening peer in the learner's place: a pump with nothing
    due puts nothing (it used to read every unacknowledged file each call: a waiting actor read
    its whole outbox every half second); the episodes older than RESEND_S are put again, each
    record; the acks the peer puts back wake ``wait_for_acks`` and empty the outbox."""
    import zenoh

    from shared.schema import keys
    from shared.schema.messages import encode_ack
    from shared.transport import sender as sender_mod
    from shared.transport.outbox import END
    from shared.transport.sender import EpisodeSender
    from shared.transport.session import open_session

    ep = f"tcp/127.0.0.1:{free_port()}"
    peer = open_session(listen=[ep])
    seen: list[str] = []
    subs = [
        peer.declare_subscriber(k, lambda s: seen.append(str(s.key_expr)))
        for k in (keys.transitions("r", "a0"), keys.episodes("r", "a0"))
    ]
    session = open_session(connect=[ep])
    try:
        sender = EpisodeSender(session, "r", "a0", tmp_path / "a0", log=lambda s: None)
        time.sleep(1.0)  # routes
        h = Headers("r", "a0")
        blow = Sample("blow", {"image": np.zeros((16, 16, 3), np.uint8), "target": 0.5,
                               "a": np.zeros(2, np.float32)})  # fmt: skip
        for _ in range(3):
            e = sender.begin()
            for i in range(2):
                sender.send(e, TRANSITION, encode_transition(h.next(), blow, e, i))
            sender.send(e, END, encode_episode_end(h.next(), episode=e, transitions=2,
                                                   complete=True, coverage=[0.5]))  # fmt: skip
        wait_for(lambda: len(seen) == 9, 20, "the first sends")
        sender.pump()
        time.sleep(0.5)
        assert len(seen) == 9 and sender.stats["resent"] == 0  # nothing was due
        sender._last_send[1] -= sender_mod.RESEND_S + 1  # episode 1 waited too long
        sender.pump()
        wait_for(lambda: len(seen) == 12, 20, "the resend")
        assert sender.stats["resent"] == 1
        assert sender.wait_for_acks(1, 0.2) is False  # none came: it times out
        hp = Headers("r", "learner")
        for e in range(3):
            peer.put(keys.acks("r", "a0"), encode_ack(hp.next(), "a0", e),
                     congestion_control=zenoh.CongestionControl.BLOCK)  # fmt: skip
        assert sender.wait_for_acks(3, 20.0) is True
        assert sender.pending() == 0 and sender.stats["acked"] == 3
        sender._last_send.clear()
        sender.learner_seen.set()  # a learner (re)appeared: everything unacked, i.e. nothing
        sender.pump()
        assert sender.stats["resent"] == 1
        sender.close()
    finally:
        for s in subs:
            s.undeclare()
        session.close()
        peer.close()

"""A run's life as real processes: launch restarts what dies (the learner resumes, before its
first checkpoint too), a crash loop is not restarted, a learner that completes its run tells
its actors to stop, and an actor without a learner stops collecting at a bounded outbox and
goes on when one comes."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import time
from pathlib import Path

import pytest

from shared.learning.learner import START_FILE, Learner, LearnerConfig, has_checkpoint
from shared.recording.episodes import read_episode
from shared.transport.outbox import Outbox
from shared.transport.session import free_port
from tests.integration.test_services import (
    NETS,
    SMALL,
    cli,
    progress,
    start,
    stored_files,
    wait_for,
)

pytestmark = [pytest.mark.integration, pytest.mark.slow]


def pids_of(service: str, root: Path) -> list[int]:
    """The processes running ``services.SERVICE`` on runs under ``root``."""
    out = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            argv = (d / "cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        if f"services.{service}".encode() in argv and str(root).encode() in argv:
            out.append(int(d.name))
    return out


def kill9(service: str, root: Path) -> int:
    wait_for(lambda: len(pids_of(service, root)) == 1, 60, f"one {service} process")
    pid = pids_of(service, root)[0]
    os.kill(pid, signal.SIGKILL)
    wait_for(lambda: pid not in pids_of(service, root), 30, f"the {service} to die")
    return pid


def launch_cmd(root: Path, run: str, *extra: str) -> list[str]:
    return cli("launch", "--actors", "1", "--run", run, "--runs-root", str(root), "--quiet",
               "--resolution", "16", "--max-steps", "2", "--contact", "particle",
               "--width", "8", "--blocks", "0", *extra)  # fmt: skip


def test_launch_restarts_a_killed_learner_and_actor_and_completes_the_run(tmp_path: Path):
    """kill -9 of the learner before its first checkpoint (they come every 8 episodes) and
    then of the actor: launch restarts both (the learner with --resume: fresh networks as it
    started, the replay rebuilt from the stored episodes), the run completes, exit 0; every
    episode stored once."""
    run = tmp_path / "S"
    log = (tmp_path / "launch.err").open("w")
    p = subprocess.Popen(launch_cmd(tmp_path, "S", "--episodes", "6"), stdout=log, stderr=log)
    try:
        wait_for(lambda: len(stored_files(run)) >= 2, 300, "two stored episodes")
        assert not has_checkpoint(run / "checkpoint")
        before = len(stored_files(run))
        kill9("learner", tmp_path)
        launch_log = run / "logs" / "launch.log"
        wait_for(lambda: "the learner is back" in launch_log.read_text(), 120, "the restart")
        wait_for(lambda: len(stored_files(run)) >= before + 1, 300, "an episode after it")
        kill9("actor", tmp_path)
        assert p.wait(400) == 0, (tmp_path / "launch.err").read_text()[-3000:]
    finally:
        if p.poll() is None:
            p.kill()
    said = (run / "logs" / "launch.log").read_text()
    assert "the learner exited with code -9; restarting it with --resume" in said
    assert "actor-0 exited with code -9; restarting it in 1 s (restart 1)" in said
    assert "restarted {'learner': 1, 'actor-0': 1}" in said and "exit codes [0, " in said
    learner_log = (run / "logs" / "learner.log").read_text()
    assert "has no checkpoint yet: networks as it started (fresh)" in learner_log
    assert learner_log.count("again from disk") >= before  # the replay rebuilt from them
    files = stored_files(run)
    ends = [read_episode(f)["end"] for f in files]
    state = json.loads((run / "checkpoint" / "state.json").read_text())
    complete = sorted(["actor-0", int(f.stem)] for f, e in zip(files, ends, strict=True)
                      if e.complete)  # fmt: skip
    assert len(complete) == state["episodes"] == 6
    assert state["extra"]["stored"] == complete  # each stored episode counted once
    # The episode the actor's kill cut short, if any, came back as incomplete, not twice.
    assert len(files) == len({f.stem for f in files}) <= 7


def test_a_crash_loop_is_not_restarted(tmp_path: Path):
    """An actor that dies soon after each start: restarted max_restarts times, then launch
    says so, stops the run and exits 1."""
    run = tmp_path / "C"
    log = (tmp_path / "launch.err").open("w")
    p = subprocess.Popen(
        launch_cmd(tmp_path, "C", "--max-restarts", "1", "--healthy-s", "600"),
        stdout=log, stderr=log,
    )  # fmt: skip
    try:
        wait_for(lambda: (run / "logs" / "launch.log").exists(), 120, "the start")
        kill9("actor", tmp_path)
        wait_for(lambda: "restart 1" in (run / "logs" / "launch.log").read_text(), 60, "restart")
        wait_for(lambda: len(pids_of("actor", tmp_path)) == 1, 60, "the restarted actor")
        kill9("actor", tmp_path)
        assert p.wait(200) == 1
    finally:
        if p.poll() is None:
            p.kill()
    said = (run / "logs" / "launch.log").read_text()
    assert (
        "actor-0 crashed 2 times in a row, each within 600 s of its start (last exit code -9)"
    ) in said
    assert "no actor is left running: the run cannot go on" in said
    assert said.count("restarting it in") == 1
    assert not pids_of("learner", tmp_path)  # the learner was stopped, checkpointed
    assert has_checkpoint(run / "checkpoint")


def test_the_end_of_a_run_stops_its_actors_and_a_lone_actor_waits_at_its_bound(tmp_path):
    """An actor with no learner collects --max-unacked 2 episodes and waits, saying why; a
    learner comes (--episodes 3): the two are sent and acknowledged, the actor goes on, and
    once the third is stored the learner tells it the run is complete: both exit 0."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    common = ["--run", "E", "--runs-root", str(tmp_path)]
    alog, llog = tmp_path / "a.log", tmp_path / "l.log"
    actor = start(["actor", *common, "--connect", ep, "--id", "a0", "--max-unacked", "2",
                   *SMALL, *NETS], alog)  # fmt: skip
    learner = None
    try:
        wait_for(lambda: "waiting: its outbox holds 2 unacknowledged" in alog.read_text(), 300,
                 "the actor to wait")  # fmt: skip
        time.sleep(3.0)
        box = Outbox(tmp_path / "E" / "actors" / "a0")
        assert box.pending() == 2 and box.next_episode() == 2  # no third episode meanwhile
        learner = start(["learner", *common, "--listen", ep, "--episodes", "3", *NETS], llog)
        assert learner.wait(300) == 0, llog.read_text()[-3000:]
        assert actor.wait(60) == 0, alog.read_text()[-3000:]
    finally:
        for proc in (actor, learner):
            if proc is not None and proc.poll() is None:
                proc.kill()
    a = alog.read_text()
    assert "the learner acknowledges again" in a and "collecting again after" in a
    assert "the learner says the run is complete: 3 episodes stored (--episodes 3)" in a
    assert "told the sources to stop, all have gone" in llog.read_text()
    assert progress(llog)["episodes"] == 3
    assert sorted(int(f.stem) for f in stored_files(tmp_path / "E")) == [0, 1, 2]


def test_resume_before_the_first_checkpoint_and_after_a_cut_save(tmp_path: Path):
    """What a crash can leave: a run with a start file and no checkpoint (or a save cut before
    its rename) resumes with the networks it started from; a save cut between its two renames
    resumes from the previous checkpoint (checkpoint.old); a run that never started, or a new
    start over a started one, is refused, naming what to do."""
    from services.learner.service import LearnerService, LearnerServiceConfig, write_start
    from shared.learning.learner import export_weights, net_hashes

    cfg = LearnerConfig(stage="grasp", width=8, blocks=0)
    src = Learner(LearnerConfig(stage="grasp", width=8, blocks=0, seed=3))
    init = export_weights(src.save(tmp_path / "src" / "checkpoint"), tmp_path / "init")
    with pytest.raises(ValueError, match=r"no checkpoint and no learner/start.json: nothing"):
        LearnerServiceConfig(run="R", runs_root=str(tmp_path), resume=True, learner=cfg)
    first = LearnerServiceConfig(run="R", runs_root=str(tmp_path), init=str(init), learner=cfg)
    write_start(tmp_path / "R", first)  # what run() writes before it takes anything in
    (tmp_path / "R" / "checkpoint.new").mkdir()  # a first save cut before its rename
    (tmp_path / "R" / "checkpoint.new" / "nets.safetensors").write_bytes(b"half")
    with pytest.raises(ValueError, match=r"was started before .* pass --resume"):
        LearnerServiceConfig(run="R", runs_root=str(tmp_path), learner=cfg)
    svc = LearnerService(
        LearnerServiceConfig(run="R", runs_root=str(tmp_path), resume=True, learner=cfg),
        log=lambda s: None,
    )
    assert svc.learner.extra["init"]["nets_sha256"] == net_hashes(init)
    again = LearnerServiceConfig(run="R", runs_root=str(tmp_path), resume_if_any=True,
                                 init=str(init), learner=cfg)  # fmt: skip
    assert again.resume and again.init is None  # a service manager's restart resumes
    fresh = LearnerServiceConfig(run="F", runs_root=str(tmp_path), resume_if_any=True,
                                 learner=cfg)  # fmt: skip
    assert not fresh.resume
    # A save cut between its renames: checkpoint.old whole, checkpoint gone.
    svc.learner.episodes = 5
    svc.learner.save(tmp_path / "R" / "checkpoint")
    (tmp_path / "R" / "checkpoint").rename(tmp_path / "R" / "checkpoint.old")
    assert has_checkpoint(tmp_path / "R" / "checkpoint")
    back = LearnerService(
        LearnerServiceConfig(run="R", runs_root=str(tmp_path), resume=True, learner=cfg),
        log=lambda s: None,
    )
    assert back.learner.episodes == 5
    assert (tmp_path / "R" / START_FILE).is_file()
    other = LearnerConfig(stage="blow", width=8, blocks=0)
    (tmp_path / "R" / "checkpoint.old").rename(tmp_path / "R" / "gone")
    with pytest.raises(ValueError, match=r"start.json: stage = 'grasp': expected 'blow'"):
        LearnerService(
            LearnerServiceConfig(run="R", runs_root=str(tmp_path), resume=True, learner=other),
            log=lambda s: None,
        )

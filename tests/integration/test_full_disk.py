"""Full disks, on small filesystems made in the test (tmpfs; needs root, skips otherwise): a
learner whose disk fills acknowledges nothing it could not store, says so in its log and its
metrics, and stores the held episodes once space returns, each once; an actor whose disk
fills stops cleanly (exit 3, saying why) and the episodes its outbox holds stay readable."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import time
from pathlib import Path

import pytest

from shared.transport.outbox import Outbox
from shared.transport.session import free_port
from tests.integration.test_services import (
    NETS,
    SMALL,
    progress,
    start,
    stored_files,
    wait_for,
)

pytestmark = [pytest.mark.integration, pytest.mark.slow]


@pytest.fixture
def small_fs(tmp_path):
    """Mount a tmpfs of the given size; unmounted afterwards."""
    mounted: list[Path] = []

    def make(name: str, size: str) -> Path:
        d = tmp_path / name
        d.mkdir()
        if os.geteuid() != 0:
            pytest.skip("mounting a small filesystem needs root")
        r = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(d)],
                           capture_output=True, text=True)  # fmt: skip
        if r.returncode != 0:
            pytest.skip(f"cannot mount a tmpfs here: {r.stderr.strip()}")
        mounted.append(d)
        return d

    yield make
    for d in mounted:
        subprocess.run(["umount", "-l", str(d)], capture_output=True)


def fill(d: Path, leave: int) -> Path:
    """A file that takes all but ``leave`` bytes of the filesystem of ``d``."""
    st = os.statvfs(d)
    free = st.f_bavail * st.f_frsize
    filler = d / "filler"
    with filler.open("wb") as f:
        f.write(b"\0" * max(0, free - leave))
    return filler


def test_a_learner_on_a_full_disk_acknowledges_nothing_it_did_not_store(tmp_path, small_fs):
    disk = small_fs("learner", "48m")
    ep = f"tcp/127.0.0.1:{free_port()}"
    llog, alog = tmp_path / "learner.log", tmp_path / "actor.log"
    learner = start(["learner", "--run", "fd", "--runs-root", str(disk), "--listen", ep,
                     "--episodes", "3", "--min-replay", "1", "--checkpoint-every", "1", *NETS],
                    llog)  # fmt: skip
    actor = None
    try:
        wait_for(lambda: "listening" in llog.read_text(), 120, "the learner")
        filler = fill(disk, leave=4 << 10)  # room for some metrics, not for an episode
        actor = start(["actor", "--run", "fd", "--runs-root", str(tmp_path / "actor"),
                       "--connect", ep, *SMALL, *NETS], alog)  # fmt: skip
        wait_for(lambda: "could not store actor-0 episode 0" in llog.read_text(), 300,
                 "the learner to find its disk full")  # fmt: skip
        wait_for(lambda: progress(llog).get("unstored", 0) >= 1, 30, "the metrics")
        m = progress(llog)
        assert m["episodes"] == 0 and "No space left" in m["store_error"]
        assert stored_files(disk / "fd") == []  # no partial file left behind
        box = Outbox(tmp_path / "actor" / "fd" / "actors" / "actor-0")
        time.sleep(3.0)  # resends and retries meanwhile: still nothing acknowledged
        assert 0 in {e for e, _ in box.unacked()}
        assert "stored actor-0" not in llog.read_text()
        filler.unlink()  # space returns
        assert learner.wait(300) == 0, llog.read_text()[-3000:]
        actor.send_signal(signal.SIGTERM)
        assert actor.wait(120) == 0, alog.read_text()[-3000:]
    finally:
        for p in (learner, actor):
            if p is not None and p.poll() is None:
                p.kill()
    text = llog.read_text()
    assert "stored actor-0 episode 0 on a retry" in text
    # Every episode the actor sent while the disk was full is stored on a retry (three or more:
    # how many the actor made meanwhile), each once.
    names = sorted(p.name for p in stored_files(disk / "fd"))
    assert len(names) >= 3 and names == [f"{k:06d}.mcap" for k in range(len(names))]
    for k in range(len(names)):
        assert text.count(f"stored actor-0 episode {k} (") == 1
    assert progress(llog)["unstored"] == 0 and progress(llog)["store_error"] == ""
    assert not {0, 1, 2} & {e for e, _ in box.unacked()}  # all three acknowledged


def test_an_actor_on_a_full_disk_stops_cleanly_and_keeps_its_outbox(tmp_path, small_fs):
    disk = small_fs("actor", "8m")
    alog = tmp_path / "actor.log"
    run = disk / "fa"
    actor = start(["actor", "--run", "fa", "--runs-root", str(disk), "--connect",
                   f"tcp/127.0.0.1:{free_port()}", *SMALL, *NETS], alog)  # fmt: skip
    box = Outbox(run / "actors" / "actor-0")
    try:
        wait_for(lambda: len(box.unacked()) >= 2, 300, "two episodes in the outbox")
        done = {e: recs for e, recs in box.unacked()}
        fill(disk, leave=0)
        assert actor.wait(300) == 3, alog.read_text()[-3000:]
    finally:
        if actor.poll() is None:
            actor.kill()
    text = alog.read_text()
    assert "stopped: its outbox cannot be written" in text and "No space left" in text
    kept = {e: recs for e, recs in box.unacked()}
    for e, recs in done.items():  # every finished episode is still there, whole
        assert kept[e] == recs
    shutil.rmtree(run, ignore_errors=True)

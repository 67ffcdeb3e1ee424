"""``dextairity view RUN``: a Rerun recording built from a run's MCAP files.

Usage::

    summary = build(rec, find_run("first"), episodes=["actor-0/3"])
    view_run("first", save="first.rrd")                 # or web=True, or the native viewer

A run folder (``runs/RUN`` of ``dextairity launch``, or the folder of ``dextairity train
--in-process``) holds ``episodes/SOURCE/EPISODE.mcap`` (each primitive's view, the labelled
transitions and the episode end), ``learner/metrics-*.mcap`` (the distributed learner's
metrics) and ``metrics.jsonl`` (the in-process trainer's). Episodes are logged in the order the
learner stored them (their ``stored`` index: the ``stored`` timeline).
"""

from __future__ import annotations

import json
import os
import re
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from urllib.parse import quote

import rerun as rr
from tqdm import tqdm

from shared.recording.episodes import read_episode, read_metrics
from shared.runs import existing_run
from shared.schema import dextairity_pb2 as pb
from shared.validation import ConfigError
from shared.viewing.live import check_display
from shared.viewing.rerun_log import APP, RunLogger, blueprint

_EPISODE_ID = re.compile(r"^(?:([A-Za-z0-9_.\-]{1,64})/)?(\d+)$")


def find_run(run: str, runs_root: str = "runs") -> Path:
    """A run's folder: ``runs_root/RUN`` for an id, or the path given (shared.runs); it must
    hold a run (ConfigError naming where it looked otherwise)."""
    return existing_run(run, runs_root).dir


def episode_files(run_dir: Path) -> list[tuple[str, int, Path]]:
    return sorted(
        (p.parent.name, int(p.stem), p)
        for p in (run_dir / "episodes").glob("*/*.mcap")
        if p.stem.isdigit()
    )


def select(files: list[tuple[str, int, Path]], ids: list[str] | None):
    """The files of episode ids ``SOURCE/N`` (or ``N``: that number from every source)."""
    if not ids:
        return files
    keep = []
    for ident in ids:
        m = _EPISODE_ID.match(ident)
        if not m:
            raise ConfigError(f"--episode {ident!r}: expected SOURCE/N (e.g. actor-0/3) or N")
        src, n = m.group(1), int(m.group(2))
        hits = [f for f in files if f[1] == n and (src is None or f[0] == src)]
        if not hits:
            have = ", ".join(f"{s}/{e}" for s, e, _ in files[:12]) or "none"
            raise ConfigError(f"--episode {ident!r}: no such episode in the run (have: {have})")
        keep += [h for h in hits if h not in keep]
    return keep


UNSTORED = 1 << 62
"""The stored index ``training_order`` gives a file without one (it sorts after the rest)."""


def training_order(meta: dict, end: pb.EpisodeEnd | None) -> tuple[int, int]:
    """Sort key of an episode file: the learner's stored index (from its ``episode``
    metadata); files without one after those, by their end time."""
    stored = meta.get("episode", {}).get("stored")
    return (
        int(stored) if stored is not None else UNSTORED,
        end.header.time_ns if end is not None else 0,
    )


def run_metrics(run_dir: Path) -> tuple[list[pb.LearnerMetrics], list[pb.LearnerMetrics]]:
    """A run's training metrics: the distributed learner's (``learner/``) and the in-process
    trainer's (``metrics.jsonl``, as LearnerMetrics), each in order."""
    service = read_metrics(run_dir / "learner") if (run_dir / "learner").is_dir() else []
    jsonl = run_dir / "metrics.jsonl"
    lines = (
        [json.loads(ln) for ln in jsonl.read_text().splitlines() if ln.strip()]
        if (jsonl.exists())
        else []
    )
    # (lines written before they carried their time go on the stored timeline only)
    return service, [metrics_from_jsonl(ln, 0) for ln in lines]


def metrics_from_jsonl(line: dict, t0: int) -> pb.LearnerMetrics:
    """A metrics.jsonl line of the in-process trainer as the learner's LearnerMetrics."""
    m = pb.LearnerMetrics(episodes=int(line["episode"]) + 1, weights_version=line["version"])
    m.header.time_ns = int(line.get("time_ns", t0))
    m.losses.update({k: float(v) for k, v in line.get("loss", {}).items()})
    m.eps.update({k: float(v) for k, v in line.get("eps", {}).items()})
    m.updates.update({k: int(v) for k, v in line.get("updates", {}).items()})
    m.replay_sizes.update({k: int(v) for k, v in line.get("replay_sizes", {}).items()})
    return m


def build(
    rec: rr.RecordingStream,
    run_dir: Path,
    episodes: list[str] | None = None,
    progress: bool = True,
) -> dict:
    """Log the run's episodes (all, or ``episodes``) and training metrics into ``rec``."""
    files = select(episode_files(run_dir), episodes)
    loaded = []
    for src, e, path in tqdm(files, desc="read", unit="ep", disable=not progress):
        try:
            ep = read_episode(path)
        except Exception as err:  # a file cut by a crash: say so, go on
            print(f"view: skipped {path}: {err} (try `dextairity mcap recover {path}`)")
            continue
        loaded.append((*training_order(ep["metadata"], ep["end"]), src, e, ep))
    loaded.sort(key=lambda x: x[:4])
    log = RunLogger(rec)
    sources = sorted({x[2] for x in loaded})
    views = 0
    for rank, (stored, _t, src, _e, ep) in enumerate(
        tqdm(loaded, desc="log", unit="ep", disable=not progress)
    ):
        index = stored if stored != UNSTORED else rank
        versions = [v.weights_version for v in ep["views"]]
        for v in ep["views"]:
            log.view(src, v, index)
            views += 1
        if ep["end"] is not None:
            log.episode(src, ep["end"], index, max(versions) if versions else -1)
    service, in_process = run_metrics(run_dir)
    for m in service:
        log.metrics(m)
    for m in in_process:
        log.metrics(m, service=False)
    metrics = service + in_process
    return {
        "run": str(run_dir),
        "episodes": len(loaded),
        "views": views,
        "metrics": len(metrics),
        "sources": sources,
    }


def _bags(files: list) -> bool:
    """The run is a bag cell's (its first readable episode's task is a bag)."""
    from shared.envs.config import BAG_TASKS
    from shared.recording.episodes import read_episode_end

    for _s, _e, path in files:
        try:
            _meta, end = read_episode_end(path)
        except Exception:  # a file cut by a crash: build() says so
            continue
        if end is not None:
            return end.task in BAG_TASKS
    return False


def web_url(web_port: int, grpc_url: str) -> str:
    return f"http://127.0.0.1:{web_port}/?url={quote(grpc_url, safe='')}"


def view_run(
    run: str,
    episodes: list[str] | None = None,
    save: str | None = None,
    web: bool = False,
    web_port: int = 9090,
    grpc_port: int = 9876,
    screenshot: str | None = None,
    screenshot_wait_s: float = 10.0,
    runs_root: str = "runs",
    progress: bool = True,
    serve_s: float | None = None,
    bind: str = "127.0.0.1",
) -> dict:
    """Build the recording and save it, serve it to a web viewer on ``bind`` (optionally
    screenshot it in headless Chromium, then stop), or open the native viewer."""
    run_dir = find_run(run, runs_root)
    files = select(episode_files(run_dir), episodes)
    sources = sorted({s for s, _, _ in files})
    bp = blueprint(sources, service=(run_dir / "learner").is_dir(), bags=_bags(files))
    rec = rr.RecordingStream(APP, recording_id=f"{run_dir.name}-view")
    out: dict = {}
    with tempfile.TemporaryDirectory() as tmp:
        target = save or (str(Path(tmp) / "view.rrd") if web else None)
        if target:
            Path(target).parent.mkdir(parents=True, exist_ok=True)
            rec.save(target, default_blueprint=bp)
        else:
            check_display("view without --web or --save opens the native viewer")
            rec.spawn(default_blueprint=bp)
            rec.send_blueprint(bp)
        out |= build(rec, run_dir, episodes, progress)
        rec.flush()
        rec.disconnect()
        if web:
            out |= _serve(target, bind, web_port, grpc_port, screenshot, screenshot_wait_s, serve_s)
    return out


def _serve(rrd, bind, web_port, grpc_port, screenshot, wait_s, serve_s) -> dict:
    """The Rerun web viewer and its data server for ``rrd`` (Rerun's own CLI, which can bind
    to one address), until Ctrl-C, ``serve_s`` or a screenshot."""
    cmd = [
        sys.executable, "-m", "rerun", "--serve-web", str(rrd), "--bind", bind,
        "--web-viewer-port", str(web_port), "--port", str(grpc_port),
    ]  # fmt: skip
    # Its own process group: `python -m rerun` runs the viewer binary as a child, and both
    # must stop with us.
    proc = subprocess.Popen(
        cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, start_new_session=True
    )
    out = {"url": web_url(web_port, f"rerun+http://127.0.0.1:{grpc_port}/proxy")}
    try:
        deadline = time.monotonic() + 30
        while not _listening(web_port):
            if proc.poll() is not None or time.monotonic() > deadline:
                err = proc.stderr.read()[-2000:] if proc.poll() is not None else ""
                raise ConfigError(
                    f"the Rerun web viewer did not start on port {web_port} (is it in use? "
                    f"choose another with --web-port): {err.strip()}"
                )
            time.sleep(0.2)
        print(f"view: web viewer at {out['url']}", flush=True)
        if screenshot:
            from shared.viewing.browser import rendered
            from shared.viewing.browser import screenshot as shoot

            path = shoot(out["url"], screenshot, wait_s, ready=rendered)
            out["screenshot"] = str(path)
            out["rendered"] = rendered(path.read_bytes())
        elif serve_s is not None:
            time.sleep(serve_s)
        else:
            print("view: serving; Ctrl-C to stop", flush=True)
            try:
                proc.wait()
            except KeyboardInterrupt:
                pass
    finally:
        _stop_group(proc)
    return out


def _stop_group(proc: subprocess.Popen) -> None:
    for sig, wait in ((signal.SIGTERM, 10), (signal.SIGKILL, 10)):
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            return
        try:
            proc.wait(wait)
            os.killpg(proc.pid, 0)  # anyone left in the group?
        except subprocess.TimeoutExpired:
            continue
        except ProcessLookupError:
            return
        time.sleep(0.5)


def _listening(port: int) -> bool:
    with socket.socket() as s:
        s.settimeout(0.2)
        return s.connect_ex(("127.0.0.1", port)) == 0

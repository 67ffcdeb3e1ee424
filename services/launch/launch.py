"""``dextairity launch``: a learner and N actors on one host over loopback, one command.

Usage::

    code = launch(LaunchConfig(actors=2, task="normal-rect", method="dextairity",
                               run="r1", episodes=64))

Starts ``dextairity learner`` listening on a free loopback port and N ``dextairity actor``
processes connected to it (peer mode, explicit endpoints, no multicast scouting), shows the
learner's progress, and stops everything cleanly on Ctrl-C or once ``episodes`` episodes are
stored: the learner checkpoints and exits, the actors are told to stop, and every process exits
0. Each process's output goes to ``runs/RUN/logs/``.

``rerun``: the learner streams every actor's views, the stored episodes and its metrics (one
process, one recording); ``spawn`` starts a native viewer here first.
"""

from __future__ import annotations

import json
import signal
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

from tqdm import tqdm

from shared.policies.learned import check_stage
from shared.schema.messages import check_id
from shared.sim.catalog import CONTACT_AUTO, task_contact
from shared.validation import check_range
from shared.viewing.live import DEFAULT_VIEWER, RerunTarget, check_display

ACTOR_SEED_STRIDE = 100_000
"""Actor k draws its cloths from seeds k * 100,000 + episode."""


@dataclass(frozen=True)
class LaunchConfig:
    actors: int = 2
    task: str = "normal-rect"
    method: str = "dextairity"
    stage: str = "both"
    run: str = "run"
    episodes: int | None = None
    runs_root: str = "runs"
    resolution: int = 40
    max_steps: int = 5
    resume: bool = False
    extra_learner_args: tuple[str, ...] = ()
    rerun: RerunTarget | None = None
    contact: str = CONTACT_AUTO
    """The simulator's self-collision model (SimConfig.contact); ``"auto"``: the task's
    (``task_contact``), stored resolved."""
    init: str | None = None
    """A checkpoint (or export) whose networks the new run starts from."""
    explore_from: int = 0
    """The new run explores as if this many episodes had been learned already."""

    def __post_init__(self) -> None:
        check_range("actors", self.actors, lo=1, hi=256)
        object.__setattr__(self, "contact", task_contact(self.task, self.contact))
        check_id("run", self.run)
        check_stage(self.method, self.stage)
        if self.episodes is not None:
            check_range("episodes", self.episodes, lo=1)
        from services.learner.service import LearnerServiceConfig

        # The learner's own checks of these, before anything starts.
        LearnerServiceConfig(
            run=self.run, resume=self.resume, init=self.init, explore_from=self.explore_from
        )


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "services.cli", *args]


def launch(cfg: LaunchConfig, progress: bool = True) -> int:
    run_dir = Path(cfg.runs_root) / cfg.run
    logs = run_dir / "logs"
    logs.mkdir(parents=True, exist_ok=True)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    common = ["--run", cfg.run, "--runs-root", cfg.runs_root]
    rerun: list[str] = []
    if cfg.rerun is not None:
        target = cfg.rerun
        if target.mode == "spawn":  # one native viewer; the learner streams into it
            import rerun as rr

            check_display()
            rr.spawn(connect=False)
            target = RerunTarget("connect", DEFAULT_VIEWER)
        rerun = target.argv()
    learner_cmd = _cli(
        "learner",
        *common,
        "--listen",
        endpoint,
        "--method",
        cfg.method,
        "--stage",
        cfg.stage,
        *(["--episodes", str(cfg.episodes)] if cfg.episodes else []),
        *(["--resume"] if cfg.resume else []),
        *(["--init", cfg.init] if cfg.init else []),
        *(["--explore-from", str(cfg.explore_from)] if cfg.explore_from else []),
        *rerun,
        *cfg.extra_learner_args,
    )
    learner = subprocess.Popen(
        learner_cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, bufsize=1
    )
    bar = tqdm(total=cfg.episodes, desc=f"run {cfg.run}", unit="ep", disable=not progress)
    listening = threading.Event()
    last: dict = {}

    def pump() -> None:
        with (logs / "learner.log").open("a") as f:
            for line in learner.stdout:
                f.write(line)
                f.flush()
                if "listening on" in line:
                    listening.set()
                if line.startswith("progress "):
                    m = json.loads(line[len("progress ") :])
                    last.update(m)
                    bar.n = m["episodes"]
                    bar.set_postfix_str(
                        f"v{m['weights_version']} actors={m['actors']} "
                        f"transitions={m['transitions']} rejected={m['rejected']}"
                    )
                    bar.refresh()

    pumper = threading.Thread(target=pump, daemon=True)
    pumper.start()
    deadline = time.time() + 300
    while not listening.wait(0.2):
        if learner.poll() is not None or time.time() > deadline:
            pumper.join(5)
            bar.close()
            tail = (logs / "learner.log").read_text().strip().splitlines()[-3:]
            if learner.poll() is None:
                learner.kill()
            raise ValueError(
                f"the learner did not start (exit {learner.returncode}): "
                + " | ".join(tail)
                + f" (see {logs}/learner.log)"
            )
    print(f"run {cfg.run}: writing {run_dir} (learner on {endpoint})", file=sys.stderr)
    actors = []
    for k in range(cfg.actors):
        cmd = _cli(
            "actor",
            *common,
            "--connect",
            endpoint,
            "--task",
            cfg.task,
            "--method",
            cfg.method,
            "--stage",
            cfg.stage,
            "--id",
            f"actor-{k}",
            "--seed",
            str(k * ACTOR_SEED_STRIDE),
            "--resolution",
            str(cfg.resolution),
            "--max-steps",
            str(cfg.max_steps),
            "--contact",
            cfg.contact,
        )
        f = (logs / f"actor-{k}.log").open("a")
        actors.append((subprocess.Popen(cmd, stdout=f, stderr=subprocess.STDOUT), f))
    interrupted = False

    def on_term(*_) -> None:
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, on_term)  # stop cleanly when killed politely, as on Ctrl-C
    try:
        while learner.poll() is None:
            time.sleep(0.2)
    except KeyboardInterrupt:
        interrupted = True
        learner.send_signal(signal.SIGTERM)
        learner.wait(120)
    for p, _f in actors:
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
    codes = [learner.returncode] + [p.wait(300) for p, _f in actors]
    pumper.join(10)
    for _p, f in actors:
        f.close()
    bar.close()
    ok = all(c == 0 for c in codes)
    print(
        f"run {cfg.run}: {last.get('episodes', 0)} episodes stored in {run_dir}/episodes, "
        f"checkpoint in {run_dir}/checkpoint; exit codes {codes}"
        + (" (interrupted)" if interrupted else ""),
        file=sys.stderr,
    )
    return 0 if ok else 1


def run_children(cmds: list[list[str]]) -> int:
    """Run processes side by side, pass SIGTERM/SIGINT on to them, exit 0 if all did."""
    procs = [subprocess.Popen(c) for c in cmds]

    def forward(sig, _frame) -> None:
        for p in procs:
            if p.poll() is None:
                p.send_signal(sig)

    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, forward)
    codes = [p.wait() for p in procs]
    return 0 if all(c == 0 for c in codes) else 1

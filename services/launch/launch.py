"""``dextairity launch``: a learner and N actors on one host over loopback, one command.

Usage::

    code = launch(LaunchConfig(actors=2, task="normal-rect", method="dextairity",
                               run="r1", episodes=64))

Starts ``dextairity learner`` listening on a free loopback port and N ``dextairity actor``
processes connected to it (peer mode, explicit endpoints, no multicast scouting), shows the
learner's progress, and stops everything cleanly on Ctrl-C or once ``episodes`` episodes are
stored: the learner checkpoints and exits, the actors are told to stop, and every process exits
0. Each process's output goes to ``runs/RUN/logs/``.

Supervision: a process that dies is started again after a backoff (1, 2, 4 ... 30 s), the
learner with ``--resume`` (from its checkpoint, or from its start file and the stored
episodes before its first one); the actors reconnect by themselves. The progress line counts
the restarts, ``logs/launch.log`` says each one. A crash loop (``max_restarts`` crashes in a
row, each within ``healthy_s`` of its start) is not restarted: launch names the process, its
exit code and its log's last lines; a crashed learner or the last actor stops the run (exit 1).
An actor whose disk is full (exit 3) is not restarted. Exit 0: the run completed, whatever
was restarted on the way.

``rerun``: the learner streams every actor's views, the stored episodes and its metrics (one
process, one recording); ``spawn`` starts a native viewer here first.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, replace

from tqdm import tqdm

from shared.envs.config import MAX_STEPS, EnvConfig, bag_stage
from shared.learning.learner import LearnerConfig, check_continue, check_start
from shared.options import Command, nested, opt, quiet_flag, to_argv
from shared.runs import DEFAULT_ROOT, resolve_run
from shared.seeds import ENV_SLOT_STRIDE
from shared.transport.session import free_port
from shared.validation import ConfigError, check_range
from shared.viewing.target import DEFAULT_VIEWER, RerunTarget, check_display, parse_target


@dataclass(frozen=True)
class LaunchConfig:
    actors: int = opt(2)
    """Actor processes (actor k draws its cloths from training slot k)."""
    run: str = opt("run")
    """The run: an id (its folder is RUNS_ROOT/RUN) or a path to its folder."""
    runs_root: str = opt(DEFAULT_ROOT)
    """Where run ids live."""
    episodes: int | None = opt(None)
    """Stop once this many episodes are stored (none: until Ctrl-C)."""
    resume: bool = opt(False)
    """Continue the run's checkpoint."""
    init: str | None = opt(None, metavar="CKPT")
    """Start the new run from this checkpoint's networks (a run, or a `dextairity export`
    folder such as weights/grasp-normal-rect), with a fresh replay."""
    explore_from: int = opt(0, metavar="N")
    """The new run explores as if N episodes had been learned already (continuing an --init
    run's schedule)."""
    continue_run: bool = opt(False, flag="--continue")
    """With --init of an export written with --optimiser: go on with that run's optimiser and
    exploration schedules (a later session, another machine)."""
    blow_explore_from: int | None = opt(None, metavar="N")
    """The blow network's schedule from N episodes instead (none: explore_from's): continue a
    trained grasp and start a new blow network exploring with --blow-explore-from 0."""
    learner: LearnerConfig = nested(LearnerConfig)
    env: EnvConfig = nested(EnvConfig)
    max_steps: int = opt(MAX_STEPS)
    """Interaction steps per episode."""
    rerun: RerunTarget | None = opt(None, nargs="+", parse=parse_target, metavar="MODE")
    """The learner streams every actor's views, the stored episodes and its metrics to
    Rerun: spawn (a native viewer here), connect [ADDR] (default
    rerun+http://127.0.0.1:9876/proxy) or save FILE.rrd."""
    max_restarts: int = opt(5)
    """A crashed process (an actor, or the learner, which resumes) is started again after a
    backoff (1, 2, 4 ... 30 s); one that crashed this many times in a row, each within
    healthy_s of its start, is not (a crash loop): launch says why and stops. 0: never."""
    healthy_s: float = opt(60.0)
    """Seconds a restarted process must run before its crashes no longer count as a loop."""

    def __post_init__(self) -> None:
        stage = bag_stage(self.env, self.learner.stage)  # a bag task: the bag network
        object.__setattr__(self, "learner", replace(self.learner, stage=stage))
        check_range("actors", self.actors, lo=1, hi=ENV_SLOT_STRIDE)
        run = resolve_run(self.run, self.runs_root)
        if self.episodes is not None:
            check_range("episodes", self.episodes, lo=1)
        check_range("max_steps", self.max_steps, lo=1, hi=MAX_STEPS)
        check_range("max_restarts", self.max_restarts, lo=0)
        check_range("healthy_s", self.healthy_s, lo=0.0)
        # The learner's own checks of these, before anything starts.
        init = check_start(
            run.dir / "checkpoint", self.resume, self.init, self.explore_from, self.runs_root
        )
        check_continue(
            self.continue_run, init, self.explore_from, self.blow_explore_from, self.learner
        )


def _service(name: str, *args: str) -> list[str]:
    """A service's process: ``python -m services.NAME ...`` (launch imports none of them)."""
    return [sys.executable, "-m", f"services.{name}", *args]


DISK_FULL = 3
"""An actor's exit code when its outbox cannot be written: not restarted (it would stop again)."""


def _tail(path) -> str:
    """The last three lines of a log, joined."""
    lines = path.read_text(errors="replace").strip().splitlines()[-3:] if path.exists() else []
    return " | ".join(lines)


class _Proc:
    """One supervised service process: its command, its restarts and its crash-loop count."""

    def __init__(self, name: str, cmd: list[str], log_path, label: str = "",
                 restart_as: str = "") -> None:  # fmt: skip
        self.name, self.cmd, self.log_path = name, cmd, log_path
        self.label = label or name
        """How launch's messages name it ("the learner", "actor-0")."""
        self.restart_as = restart_as
        """How its restart differs, for the message (" with --resume")."""
        self.proc: subprocess.Popen | None = None
        self.started = 0.0
        self.restarts = 0
        self.strikes = 0
        """Crashes in a row that came within HEALTHY_S of their start."""
        self.due = 0.0
        """When a crashed process is started again (backoff); 0: none is scheduled."""
        self.given_up = False
        self.finished = False
        """It exited 0 by itself: the learner told it the run is complete."""
        self.last_code: int | None = None

    def crashed(self, code: int, now: float, healthy_s: float, max_restarts: int) -> str:
        """Count a crash: schedule the restart after a backoff, or give up on a crash loop
        (``given_up``); what launch says."""
        self.last_code = code
        self.strikes = self.strikes + 1 if now - self.started < healthy_s else 1
        if self.strikes > max_restarts:
            self.given_up = True
            return (f"{self.label} crashed {self.strikes} times in a row, each within "
                    f"{healthy_s:g} s of its start (last exit code {code}): "
                    f"{_tail(self.log_path)}; not restarted (see {self.log_path})")  # fmt: skip
        wait = min(BACKOFF_S * 2 ** (self.strikes - 1), MAX_BACKOFF_S)
        self.due = now + wait
        return (f"{self.label} exited with code {code}; restarting it{self.restart_as} in "
                f"{wait:g} s (restart {self.restarts + 1})")  # fmt: skip

    def restart_now(self, now: float) -> bool:
        """True (and the restart counted) once a scheduled restart is due."""
        if self.due == 0.0 or now < self.due:
            return False
        self.due = 0.0
        self.restarts += 1
        return True


BACKOFF_S = 1.0
MAX_BACKOFF_S = 30.0


def launch(cfg: LaunchConfig, progress: bool = True, argv: list[str] | None = None) -> int:
    run = resolve_run(cfg.run, cfg.runs_root)
    run_dir = run.dir
    logs = run_dir / "logs"
    logs.mkdir(parents=True, exist_ok=True)
    from shared.options import config_dict
    from shared.provenance import provenance

    record = {"command": ["dextairity", "launch", *argv]} if argv else {}
    record |= {"config": config_dict(cfg), **provenance()}
    (run_dir / "launch.json").write_text(json.dumps(record, indent=2))
    launch_log = (logs / "launch.log").open("a")

    def say(msg: str) -> None:
        line = f"run {run.id}: {msg}"
        print(line, file=sys.stderr, flush=True)
        launch_log.write(f"{time.strftime('%Y-%m-%dT%H:%M:%S')} {line}\n")
        launch_log.flush()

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
    learner_args = to_argv(
        cfg,
        only=("episodes", "init", "continue_run", "explore_from", "blow_explore_from", "learner"),
    )
    learner = _Proc(
        "learner",
        _service("learner", *common, "--listen", endpoint, *learner_args, *rerun),
        logs / "learner.log",
        label="the learner",
        restart_as=" with --resume",
    )
    resume_cmd = _service("learner", *common, "--listen", endpoint, "--resume",
                          *to_argv(cfg, only=("episodes", "learner")), *rerun)  # fmt: skip
    if cfg.resume:
        learner.cmd = resume_cmd
    bar = tqdm(total=cfg.episodes, desc=f"run {run.id}", unit="ep", disable=not progress)
    listening = threading.Event()
    last: dict = {}
    procs: list[_Proc] = []

    def postfix() -> None:
        restarts = sum(p.restarts for p in procs)
        bar.set_postfix_str(
            f"v{last.get('weights_version', 0)} actors={last.get('actors', 0)} "
            f"transitions={last.get('transitions', 0)} rejected={last.get('rejected', 0)}"
            + (f" restarts={restarts}" if restarts else "")
        )
        bar.refresh()

    def pump(proc: subprocess.Popen) -> None:
        with (logs / "learner.log").open("a") as f:
            for line in proc.stdout:
                f.write(line)
                f.flush()
                if "listening on" in line:
                    listening.set()
                if line.startswith("progress "):
                    m = json.loads(line[len("progress ") :])
                    last.update(m)
                    bar.n = m["episodes"]
                    postfix()

    pumpers: list[threading.Thread] = []

    def start_learner() -> None:
        listening.clear()
        learner.proc = subprocess.Popen(
            learner.cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, bufsize=1
        )
        learner.started = time.time()
        t = threading.Thread(target=pump, args=(learner.proc,), daemon=True)
        t.start()
        pumpers.append(t)

    def wait_listening() -> bool:
        deadline = time.time() + 300
        while not listening.wait(0.2):
            if learner.proc.poll() is not None or time.time() > deadline:
                return False
        return True

    start_learner()
    if not wait_listening():
        pumpers[-1].join(5)
        bar.close()
        if learner.proc.poll() is None:
            learner.proc.kill()
        launch_log.close()
        raise ConfigError(
            f"the learner did not start (exit {learner.proc.returncode}): "
            + _tail(logs / "learner.log")
            + f" (see {logs}/learner.log)"
        )
    learner.cmd = resume_cmd  # from now on the run exists: a restart resumes it
    say(f"writing {run_dir} (learner on {endpoint})")
    lc = cfg.learner
    actors = []
    for k in range(cfg.actors):
        cmd = _service(
            "actor",
            *common,
            "--connect",
            endpoint,
            "--method",
            lc.method,
            "--stage",
            lc.stage,
            "--width",
            str(lc.width),
            "--blocks",
            str(lc.blocks),
            "--id",
            f"actor-{k}",
            "--slot",
            str(k),
            "--max-steps",
            str(cfg.max_steps),
            *to_argv(cfg, only=("env",), full=True),
        )
        actors.append(_Proc(f"actor-{k}", cmd, logs / f"actor-{k}.log"))
    procs[:] = [learner, *actors]
    files = {}

    def start_actor(a: _Proc) -> None:
        f = files.get(a.name) or a.log_path.open("a")
        files[a.name] = f
        a.proc = subprocess.Popen(a.cmd, stdout=f, stderr=subprocess.STDOUT)
        a.started = time.time()

    for a in actors:
        start_actor(a)

    def on_term(*_) -> None:
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, on_term)  # stop cleanly when killed politely, as on Ctrl-C
    interrupted = False
    failure = ""
    try:
        while True:
            now = time.time()
            code = learner.proc.poll()
            if code == 0:
                break  # the run is complete (or the learner was stopped politely)
            if code is not None:
                if learner.due == 0.0:  # a crash just now: back off, then resume it
                    said = learner.crashed(code, now, cfg.healthy_s, cfg.max_restarts)
                    if learner.given_up:
                        failure = said
                        break
                    say(said)
                elif learner.restart_now(now):
                    start_learner()
                    postfix()
                    if wait_listening():
                        say(f"the learner is back (restart {learner.restarts})")
            for a in actors:
                if a.given_up or a.finished or a.proc is None:
                    continue
                code = a.proc.poll()
                if code is None:
                    continue
                if a.due == 0.0:
                    if code == 0:  # the learner told it the run is complete
                        a.last_code, a.finished = code, True
                    elif code == DISK_FULL:
                        a.last_code, a.given_up = code, True
                        say(f"{a.name} stopped: its disk is full (see {a.log_path}); its outbox "
                            "stays and is sent when it starts again with space")  # fmt: skip
                    else:
                        say(a.crashed(code, now, cfg.healthy_s, cfg.max_restarts))
                elif a.restart_now(now):
                    start_actor(a)
                    postfix()
            if all(a.given_up or a.finished for a in actors) and any(a.given_up for a in actors):
                failure = failure or "no actor is left running: the run cannot go on"
                break
            time.sleep(0.2)
    except KeyboardInterrupt:
        interrupted = True
    if learner.proc.poll() is None:
        learner.proc.send_signal(signal.SIGTERM)
        try:
            learner.proc.wait(120)
        except subprocess.TimeoutExpired:
            learner.proc.kill()
            learner.proc.wait()
    stopped = set()
    for a in actors:
        if a.proc is not None and a.proc.poll() is None:
            a.proc.send_signal(signal.SIGTERM)
            stopped.add(a.name)
    for a in actors:
        if a.proc is not None:
            code = a.proc.wait(300)
            a.last_code = a.last_code if a.given_up else code
    codes = [learner.proc.returncode] + [a.last_code for a in actors]
    for t in pumpers:
        t.join(10)
    for f in files.values():
        f.close()
    bar.close()
    restarts = {p.name: p.restarts for p in procs if p.restarts}
    # An actor stopped here before it could take the signal (still starting) lost nothing.
    clean = [learner.proc.returncode == 0] + [
        a.last_code == 0 or (a.name in stopped and a.last_code == -signal.SIGTERM) for a in actors
    ]
    ok = not failure and all(clean)
    if failure:
        say(failure)
    say(
        f"{last.get('episodes', 0)} episodes stored in {run_dir}/episodes, checkpoint in "
        f"{run_dir}/checkpoint; exit codes {codes}"
        + (f"; restarted {restarts}" if restarts else "")
        + (" (interrupted)" if interrupted else "")
    )
    launch_log.close()
    return 0 if ok else 1


def main(cfg: LaunchConfig, args) -> int:
    return launch(cfg, progress=not args.quiet, argv=list(args.argv))


COMMAND = Command(
    "launch",
    "a learner and N actors on this host, one command",
    LaunchConfig,
    main,
    description="Start a learner and N actors on this host over loopback; stop on Ctrl-C or "
    "once E episodes are stored.",
    extra=quiet_flag,
)

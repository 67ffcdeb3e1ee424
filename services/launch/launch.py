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

    def __post_init__(self) -> None:
        stage = bag_stage(self.env, self.learner.stage)  # a bag task: the bag network
        object.__setattr__(self, "learner", replace(self.learner, stage=stage))
        check_range("actors", self.actors, lo=1, hi=ENV_SLOT_STRIDE)
        run = resolve_run(self.run, self.runs_root)
        if self.episodes is not None:
            check_range("episodes", self.episodes, lo=1)
        check_range("max_steps", self.max_steps, lo=1, hi=MAX_STEPS)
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
    learner_cmd = _service(
        "learner",
        *common,
        "--listen",
        endpoint,
        *to_argv(
            cfg,
            only=(
                "episodes",
                "resume",
                "init",
                "continue_run",
                "explore_from",
                "blow_explore_from",
                "learner",
            ),
        ),
        *rerun,
    )
    learner = subprocess.Popen(
        learner_cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, bufsize=1
    )
    bar = tqdm(total=cfg.episodes, desc=f"run {run.id}", unit="ep", disable=not progress)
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
            raise ConfigError(
                f"the learner did not start (exit {learner.returncode}): "
                + " | ".join(tail)
                + f" (see {logs}/learner.log)"
            )
    print(f"run {run.id}: writing {run_dir} (learner on {endpoint})", file=sys.stderr)
    actors = []
    lc = cfg.learner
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
        f"run {run.id}: {last.get('episodes', 0)} episodes stored in {run_dir}/episodes, "
        f"checkpoint in {run_dir}/checkpoint; exit codes {codes}"
        + (" (interrupted)" if interrupted else ""),
        file=sys.stderr,
    )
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

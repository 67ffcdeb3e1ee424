"""``dextairity actor`` / ``python -m services.actor``: a sim actor.

Usage::

    python -m services.actor --run r1 --connect tcp/127.0.0.1:7447 --id actor-0 --slot 0 \\
        --task normal-rect --method dextairity

Builds the simulated cell (``UnfoldEnv``, or ``BagEnv`` for ``--task bag-...``, which runs
stage ``bag``) and runs the shared source loop on it
(``shared.acting.source.run_source``: weights follower, episode sender, environment loop)
with role "actor". ``--envs K`` runs K such processes side by side, ``ID-0 .. ID-(K-1)``, each
in its own training slot, and passes SIGTERM/SIGINT on to them.
"""

from __future__ import annotations

import json
import subprocess
import sys
from collections.abc import Sequence
from dataclasses import replace

from services.actor.config import ActorConfig
from shared.acting.source import run_source
from shared.options import Command
from shared.seeds import env_slot


def run_actor(cfg: ActorConfig, log=print) -> dict:
    """One actor process: the simulated cell and the source loop; its counts."""
    from shared.envs.config import make_env

    e = cfg.env
    log(
        f"{cfg.source.source_id}: simulating the bag cell with {e.task}"
        if e.is_bag
        else f"{cfg.source.source_id}: simulating {e.task} at resolution {e.resolution}, "
        f"{e.contact} contact, {e.grip} grip"
    )
    with make_env(e) as env:
        return run_source(cfg.source, env, role="actor", log=log)


def child_argv(argv: Sequence[str], cfg: ActorConfig, k: int) -> list[str]:
    """The command line of ``--envs`` child k: this one's, with its own id, slot and Rerun
    target, and one environment."""
    child = list(argv)
    target = cfg.source.rerun
    if target is not None:  # each child its own --rerun (a file each when saving)
        i = child.index("--rerun")
        n = 1 + (1 if target.arg else 0)
        del child[i : i + n + 1]
    for flag, value in (
        ("--envs", "1"),
        ("--id", f"{cfg.source.source_id}-{k}"),
        ("--slot", str(env_slot(cfg.source.slot, k))),
    ):
        if flag in child:
            child[child.index(flag) + 1] = value
        else:
            child += [flag, value]
    if target is not None:
        child += target.for_process(f"{cfg.source.source_id}-{k}").argv()
    return [sys.executable, "-m", "services.actor", *child]


def run_children(cmds: list[list[str]]) -> int:
    """Run processes side by side, pass SIGTERM/SIGINT on to them, exit 0 if all did."""
    import signal

    procs = [subprocess.Popen(c) for c in cmds]

    def forward(sig, _frame) -> None:
        for p in procs:
            if p.poll() is None:
                p.send_signal(sig)

    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, forward)
    codes = [p.wait() for p in procs]
    return 0 if all(c == 0 for c in codes) else 1


def main(cfg: ActorConfig, args) -> int:
    argv = args.argv
    if cfg.envs > 1:
        target = cfg.source.rerun
        if target is not None and target.mode == "spawn":  # one viewer for all the children
            import rerun as rr

            from shared.viewing.target import DEFAULT_VIEWER, RerunTarget, check_display

            check_display()
            rr.spawn(connect=False)
            cfg = replace(
                cfg, source=replace(cfg.source, rerun=RerunTarget("connect", DEFAULT_VIEWER))
            )
            argv = _with_rerun(argv, cfg.source.rerun)
        return run_children([child_argv(argv, cfg, k) for k in range(cfg.envs)])
    stats = run_actor(cfg, log=lambda s: print(s, flush=True))
    print(json.dumps(stats), flush=True)
    return 3 if stats.get("disk_full") else 0  # a full disk: stopped cleanly, not done


def _with_rerun(argv: Sequence[str], target) -> list[str]:
    out = list(argv)
    i = out.index("--rerun")
    j = i + 1
    while j < len(out) and not out[j].startswith("--"):
        j += 1
    return out[:i] + target.argv() + out[j:]


COMMAND = Command(
    "actor",
    "a sim actor: runs episodes with the newest weights, streams transitions",
    ActorConfig,
    main,
    description="Run episodes on the simulated cell with the newest weights and stream "
    "labelled transitions to the learner over Zenoh; episodes stay on disk until acknowledged.",
)

"""The ``dextairity`` command line: one entry point, one subcommand per job.

Usage::

    dextairity demo --asset xlarge-rect --seed 3 --out demo_out
    dextairity bench sim --json
    dextairity eval --method dextairity-fixed --method flingbot-plus --task xlarge-rect
    dextairity bench episode
    dextairity train --method dextairity --stage blow --in-process --episodes 64 --run runs/b
    dextairity eval --method dextairity --method dextairity-fixed --checkpoint runs/b
    dextairity bench learner
    dextairity launch --actors 2 --run first --episodes 8 --rerun save runs/first/live.rrd
    dextairity view first --web                       # or --save first.rrd, or a native viewer
    dextairity export runs/grasp2 --out weights/grasp-normal-rect

Each subcommand parses its arguments here and hands a validated config to a library function;
errors in the input come back as one line naming the field and the value, with exit code 2.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence


def _demo(args: argparse.Namespace) -> int:
    from shared.viewing.demo import DemoConfig, run_demo

    cfg = DemoConfig(
        asset=args.asset,
        seed=args.seed,
        out=args.out,
        resolution=args.resolution,
        thrust_n=args.thrust,
        gif=not args.no_gif,
        contact=args.contact,
    )
    result = run_demo(cfg, progress=not args.quiet)
    print(json.dumps(result.summary(), indent=2))
    return 0


def _eval(args: argparse.Namespace) -> int:
    from shared.envs.episode import TEST_SEED0
    from shared.evaluation.evaluate import EvalConfig, format_table, run_eval

    cfg = EvalConfig(
        methods=tuple(args.method),
        task=args.task,
        episodes=args.episodes,
        seed=TEST_SEED0 if args.seed is None else args.seed,
        workers=args.workers,
        out=args.out,
        resolution=args.resolution,
        checkpoint=args.checkpoint,
        max_steps=args.max_steps,
        rerun=_rerun(args),
        contact=args.contact,
        grasp_checkpoint=args.grasp_checkpoint,
        stop=args.stop,
        grip=args.grip,
    )
    rows = run_eval(cfg, progress=not args.quiet)
    print(format_table(rows))
    print(f"wrote {cfg.out}/results.json, {cfg.out}/coverage.png, {cfg.out}/episodes.jsonl")
    return 0


def _train(args: argparse.Namespace) -> int:
    from services.learner.inprocess import TrainConfig, train_in_process

    if not args.in_process:
        raise ValueError(
            "--in-process is not set: training across processes and hosts over Zenoh is not "
            "built yet; run `dextairity train --in-process ...` (actor and learner in one "
            "process)"
        )
    cfg = TrainConfig(
        method=args.method,
        stage=args.stage,
        task=args.task,
        episodes=args.episodes,
        run=args.run,
        seed=args.seed,
        resolution=args.resolution,
        max_steps=args.max_steps,
        checkpoint_every=args.checkpoint_every,
        init=args.init,
        init_blow=args.init_blow,
        learner=_learner_config(args),
        contact=args.contact,
    )
    summary = train_in_process(cfg, progress=not args.quiet)
    print(json.dumps(summary, indent=2))
    print(f"wrote {cfg.run}/checkpoint, {cfg.run}/metrics.jsonl, {cfg.run}/curves.png")
    return 0


def _export(args: argparse.Namespace) -> int:
    from shared.learning.learner import Learner, export_weights

    out = export_weights(args.run, args.out)
    _, state = Learner.read_state(out)
    cfg = state["config"]
    size = (out / "nets.safetensors").stat().st_size
    print(
        f"wrote {out}/nets.safetensors ({size / 1e6:.1f} MB) and state.json: {cfg['method']} "
        f"at stage {cfg['stage']!r}, {state['episodes']} episodes, updates {state['updates']}"
    )
    return 0


def _learner_config(args: argparse.Namespace):
    from shared.learning.learner import LearnerConfig

    return LearnerConfig(
        method=args.method,
        stage=args.stage,
        capacity=args.capacity,
        min_replay=args.min_replay,
        updates_per_episode=args.updates_per_episode,
        width=args.width,
        blocks=args.blocks,
    )


def _learner(args: argparse.Namespace) -> int:
    from services.learner.service import LearnerServiceConfig, run_learner

    cfg = LearnerServiceConfig(
        run=args.run,
        listen=tuple(args.listen or LearnerServiceConfig.listen),
        connect=tuple(args.connect or []),
        resume=args.resume,
        episodes=args.episodes,
        checkpoint_every=args.checkpoint_every,
        runs_root=args.runs_root,
        mode=args.mode,
        learner=_learner_config(args),
        rerun=_rerun(args),
        init=args.init,
        explore_from=args.explore_from,
    )
    run_learner(cfg, log=lambda s: print(s, flush=True))
    return 0


def _actor(args: argparse.Namespace) -> int:
    from services.actor.service import ActorConfig, run_actor

    if args.envs > 1:
        from services.launch.launch import run_children

        return run_children(_actor_children(args))

    cfg = ActorConfig(
        run=args.run,
        connect=tuple(args.connect or ActorConfig.connect),
        task=args.task,
        method=args.method,
        stage=args.stage,
        actor_id=args.id,
        seed=args.seed,
        episodes=args.episodes,
        resolution=args.resolution,
        max_steps=args.max_steps,
        runs_root=args.runs_root,
        mode=args.mode,
        width=args.width,
        blocks=args.blocks,
        keep_sent=args.keep_sent,
        rerun=_rerun(args),
        contact=args.contact,
    )
    stats = run_actor(cfg, log=lambda s: print(s, flush=True))
    print(json.dumps(stats), flush=True)
    return 0


def _actor_children(args: argparse.Namespace) -> list[list[str]]:
    """--envs K: K actor processes ID-0 .. ID-(K-1), seeds SEED + k * 10,000."""
    from shared.validation import check_range

    check_range("envs", args.envs, lo=1, hi=256)
    argv = list(args.argv)
    out = []
    target = _rerun(args)
    if target is not None and target.mode == "spawn":  # one viewer for all the children
        import rerun as rr

        from shared.viewing.live import DEFAULT_VIEWER, RerunTarget, check_display

        check_display()
        rr.spawn(connect=False)
        target = RerunTarget("connect", DEFAULT_VIEWER)
    if target is not None:  # each child its own --rerun (a file each when saving)
        i = argv.index("--rerun")
        del argv[i : i + len(args.rerun) + 1]
    for k in range(args.envs):
        child = list(argv)
        for flag, value in (
            ("--envs", "1"),
            ("--id", f"{args.id}-{k}"),
            ("--seed", str(args.seed + 10_000 * k)),
        ):
            if flag in child:
                child[child.index(flag) + 1] = value
            else:
                child += [flag, value]
        if target is not None:
            child += target.for_process(f"{args.id}-{k}").argv()
        out.append([sys.executable, "-m", "services.cli", *child])
    return out


def _launch(args: argparse.Namespace) -> int:
    from services.launch.launch import LaunchConfig, launch

    cfg = LaunchConfig(
        actors=args.actors,
        task=args.task,
        method=args.method,
        stage=args.stage,
        run=args.run,
        episodes=args.episodes,
        runs_root=args.runs_root,
        resolution=args.resolution,
        max_steps=args.max_steps,
        resume=args.resume,
        rerun=_rerun(args),
        contact=args.contact,
        init=args.init,
        explore_from=args.explore_from,
        extra_learner_args=(
            ()
            if args.updates_per_episode is None
            else ("--updates-per-episode", str(args.updates_per_episode))
        ),
    )
    return launch(cfg, progress=not args.quiet)


def _rerun(args: argparse.Namespace):
    from shared.viewing.live import parse_target

    return parse_target(args.rerun)


def _curves(args: argparse.Namespace) -> int:
    from shared.viewing.curves import write_curves
    from shared.viewing.view import find_run

    r = write_curves(find_run(args.run, args.runs_root), args.out)
    for why in r["skipped"]:
        print(f"curves: skipped {why}", file=sys.stderr)
    w = r["window"]
    print(
        f"{r['run']}: {r['episodes']} episodes; mean final coverage {r['first_final_mean']:.3f} "
        f"over the first {w}, {r['last_final_mean']:.3f} over the last {w}; wrote {r['out']}"
    )
    return 0


def _view(args: argparse.Namespace) -> int:
    from shared.viewing.view import view_run

    if args.screenshot and not args.web:
        raise ValueError("--screenshot needs --web (it photographs the web viewer)")
    out = view_run(
        args.run,
        episodes=args.episode,
        save=args.save,
        web=args.web,
        web_port=args.web_port,
        grpc_port=args.grpc_port,
        screenshot=args.screenshot,
        screenshot_wait_s=args.wait,
        runs_root=args.runs_root,
        progress=not args.quiet,
        bind=args.bind,
    )
    print(json.dumps(out, indent=2))
    if args.save:
        print(f"wrote {args.save}: open it with `rerun {args.save}`")
    return 0


def _router(args: argparse.Namespace) -> int:
    from shared.transport.session import run_router

    run_router(args.listen or ["tcp/0.0.0.0:7447"], args.config, log=lambda s: print(s, flush=True))
    return 0


def _mcap(args: argparse.Namespace) -> int:
    from shared.recording.episodes import recover

    out = args.out or str(args.file).removesuffix(".mcap") + ".recovered.mcap"
    kept = recover(args.file, out)
    print(f"recovered {kept} messages from {args.file} into {out}")
    return 0


def _bench_episode(contact: str = "particle") -> dict[str, object]:
    import cProfile
    import pstats
    import time

    from shared.envs.episode import TEST_SEED0, run_episode

    # Compile and warm up.
    run_episode("dextairity-fixed", "xlarge-rect", TEST_SEED0, max_steps=1, contact=contact)
    prof = cProfile.Profile()
    c0 = time.process_time()
    prof.enable()
    ep = run_episode("dextairity-fixed", "xlarge-rect", TEST_SEED0 + 1, contact=contact)
    prof.disable()
    cpu = time.process_time() - c0
    stats = pstats.Stats(prof)
    split = {"physics": 0.0, "rendering": 0.0, "kinematics": 0.0}
    for (file, _line, func), (_cc, _nc, _tt, ct, _callers) in stats.stats.items():
        if func == "step" and file.endswith("cloth.py"):
            split["physics"] += ct
        elif func in ("top", "front") and file.endswith("render.py"):
            split["rendering"] += ct
        elif func == "reach" and file.endswith("ur5.py"):
            split["kinematics"] += ct
    return {
        "method": "dextairity-fixed",
        "task": "xlarge-rect",
        "contact": contact,
        "interaction_steps": len(ep.coverage) - 1,
        "cpu_s_per_episode": cpu,
        "split_cpu_s": split,
        "other_cpu_s": cpu - sum(split.values()),
        "robot_s_per_episode": ep.robot_s,
        "coverage": ep.coverage,
        "goal_cpu_s_per_episode": 15.0,
        "met": cpu <= 15.0,
    }


def _bench(args: argparse.Namespace) -> int:
    if args.target == "transport":
        from shared.benchmarks.transport import format_report, run_transport_bench

        r = run_transport_bench(actors=args.actors, messages=100 if args.quick else 400)
        print(json.dumps(r, indent=2) if args.json else format_report(r))
        return 0
    if args.target == "view":
        from shared.benchmarks.view import format_report, run_view_bench

        r = run_view_bench(max_steps=1 if args.quick else 2)
        print(json.dumps(r, indent=2) if args.json else format_report(r))
        return 0
    if args.target == "learner":
        from shared.benchmarks.learner import format_report, run_learner_bench

        r = run_learner_bench(repeats=2 if args.quick else 5)
        print(json.dumps(r, indent=2) if args.json else format_report(r))
        return 0
    if args.target == "episode":
        import numba

        numba.set_num_threads(1)
        # Both contact models side by side in one run; the first (the default for
        # xlarge-rect) is the headline and its fields stay at the top level.
        runs = [_bench_episode(c) for c in args.contact or ["particle", "triangle"]]
        r = dict(runs[0])
        for other in runs[1:]:
            r[other["contact"]] = other
            # How many times the headline model's CPU this one takes.
            other["cpu_ratio_vs_" + runs[0]["contact"]] = (
                other["cpu_s_per_episode"] / runs[0]["cpu_s_per_episode"]
            )
        if args.json:
            print(json.dumps(r, indent=2))
        else:
            for e in runs:
                s = e["split_cpu_s"]
                print(
                    f"one {e['interaction_steps']}-step dextairity-fixed episode on xlarge-rect, "
                    f"{e['contact']} contact, one core: {e['cpu_s_per_episode']:.1f} CPU-s "
                    f"(physics {s['physics']:.1f}, rendering {s['rendering']:.1f}, kinematics "
                    f"{s['kinematics']:.1f}, other {e['other_cpu_s']:.1f}); robot time "
                    f"{e['robot_s_per_episode']:.1f} s; final coverage {e['coverage'][-1]:.2f}; "
                    f"goal <= 15 CPU-s: {'met' if e['met'] else 'NOT met'}"
                    + "".join(
                        f"; {v:.2f}x the {k.rsplit('_', 1)[1]} model's CPU"
                        for k, v in e.items()
                        if k.startswith("cpu_ratio_vs_")
                    )
                )
        return 0
    if args.target == "sim":
        from shared.benchmarks.sim import BenchConfig, format_report, run_sim_bench

        res = tuple(args.resolution) if args.resolution else BenchConfig.resolutions
        report = run_sim_bench(
            BenchConfig(
                resolutions=res,
                quick=args.quick,
                pybullet=not args.no_pybullet,
                contacts=tuple(args.contact or BenchConfig.contacts),
            ),
            progress=not args.json,
        )
        print(json.dumps(report, indent=2) if args.json else format_report(report))
        return 0
    raise ValueError(
        f"bench target = {args.target!r}: expected one of ['sim', 'episode', 'learner', "
        "'transport', 'view']"
    )


def _net_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--capacity", type=int, default=30_000, help="replay entries per network")
    p.add_argument("--min-replay", type=int, default=32, help="entries before training")
    p.add_argument(
        "--updates-per-episode",
        type=float,
        default=2.0,
        help="updates per network per collected episode (default 2: the paper's 64 per 32)",
    )
    p.add_argument("--width", type=int, default=32, help="grasp FCN channels (default 32)")
    p.add_argument("--blocks", type=int, default=2, help="dilated residual blocks (default 2)")


def _rerun_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--rerun",
        nargs="+",
        default=None,
        metavar="MODE",
        help="stream to Rerun while running: spawn (a native viewer), connect [ADDR] (default "
        "rerun+http://127.0.0.1:9876/proxy) or save FILE.rrd",
    )


def _contact_arg(p: argparse.ArgumentParser) -> None:
    from shared.sim.catalog import CONTACT_AUTO
    from shared.sim.config import CONTACT_MODELS

    p.add_argument(
        "--contact",
        default=CONTACT_AUTO,
        choices=[CONTACT_AUTO, *CONTACT_MODELS],
        help="the simulator's self-collision model: particle (FleX's, layers one particle "
        "spacing apart, about 2.3x less CPU), triangle (layers 8 mm apart) or auto (the default: "
        "particle for rectangles, triangle for garments)",
    )


def _service_args(p: argparse.ArgumentParser) -> None:
    from shared.policies.learned import LEARNED_METHODS, STAGES

    p.add_argument("--run", default="run", help="run id: files go to RUNS_ROOT/RUN")
    p.add_argument("--runs-root", default="runs", help="folder of runs (default runs)")
    p.add_argument("--method", default="dextairity", choices=LEARNED_METHODS)
    p.add_argument("--stage", default="both", choices=STAGES)
    p.add_argument("--mode", default="peer", choices=["peer", "client"], help="zenoh mode")


def build_parser() -> argparse.ArgumentParser:
    from shared.sim.catalog import ASSET_KINDS

    parser = argparse.ArgumentParser(
        prog="dextairity",
        description="Cloth and bag manipulation with air: simulator, training, robot bridge.",
    )
    sub = parser.add_subparsers(dest="command", required=True)

    demo = sub.add_parser(
        "demo",
        help="crumple a cloth, grasp it, blow it flat, place it; writes frames and coverage",
        description="Crumple a cloth, grasp two points, lift and stretch it, blow at it, place "
        "it; write top-down PNG frames, a GIF and the coverage after each phase.",
    )
    demo.add_argument(
        "--asset",
        default="xlarge-rect",
        choices=ASSET_KINDS,
        help="cloth to use (default: xlarge-rect, 0.8-0.95 m edges)",
    )
    demo.add_argument("--seed", type=int, default=0, help="seed of the cloth and its crumpling")
    demo.add_argument("--out", default="demo_out", help="output folder (default: demo_out)")
    demo.add_argument(
        "--resolution",
        type=int,
        default=40,
        help="particles along the cloth's longest edge (default 40)",
    )
    demo.add_argument(
        "--thrust", type=float, default=None, help="jet thrust J in N (default: AirConfig's)"
    )
    demo.add_argument("--no-gif", action="store_true", help="write PNG frames only")
    demo.add_argument("--quiet", action="store_true", help="no progress bar")
    _contact_arg(demo)
    demo.set_defaults(func=_demo)

    from shared.envs.episode import METHODS

    ev = sub.add_parser(
        "eval",
        help="run episodes of one or more methods and tabulate final and delta coverage",
        description="Evaluate methods on a task (held-out test seeds): a table of final and "
        "delta coverage with 95% intervals, results.json, and coverage.png (coverage vs "
        "steps).",
    )
    ev.add_argument("--method", action="append", required=True, choices=METHODS, help="repeatable")
    ev.add_argument("--task", default="xlarge-rect", choices=ASSET_KINDS)
    ev.add_argument("--episodes", type=int, default=50, help="episodes per method (default 50)")
    ev.add_argument("--seed", type=int, default=None, help="first seed (default: test range)")
    ev.add_argument("--workers", type=int, default=2, help="worker processes (default 2)")
    ev.add_argument("--out", default="eval_out", help="output folder (default: eval_out)")
    ev.add_argument("--resolution", type=int, default=40, help="cloth resolution (default 40)")
    ev.add_argument(
        "--checkpoint",
        default=None,
        help="a training run (or its checkpoint/): the method it trained acts with its networks",
    )
    ev.add_argument(
        "--grasp-checkpoint",
        default=None,
        metavar="RUN",
        help="a run with a learned grasp network (dextairity at stage grasp or both, or "
        "flingbot-plus): dextairity-fixed and flingbot-plus grasp with it instead of the "
        "heuristic and keep their fixed blow or fling (the paper's Table I rows)",
    )
    ev.add_argument("--max-steps", type=int, default=5, help="interaction steps (default 5)")
    ev.add_argument(
        "--stop",
        action="store_true",
        help="learned policies may end an episode when their network predicts the coverage "
        "after the next step below the current one (as the paper's policy stops); "
        "heuristics never stop",
    )
    from shared.sim.config import GRIP_MODELS

    ev.add_argument(
        "--grip",
        default="patch",
        choices=list(GRIP_MODELS),
        help="what a gripper holds: every particle within 3 cm, rigidly (default), or one "
        "particle of each layer, about which the cloth pivots (the original FleX gripper)",
    )
    _contact_arg(ev)
    ev.add_argument("--quiet", action="store_true", help="no progress bar")
    _rerun_arg(ev)
    ev.set_defaults(func=_eval)

    from shared.policies.learned import LEARNED_METHODS, STAGES

    tr = sub.add_parser(
        "train",
        help="train a method's networks (self-supervised, coverage as the label)",
        description="Train the grasp and blow networks (or a baseline's) from episodes on a "
        "task; checkpoints, metrics.jsonl and curves.png go in the run folder, and running "
        "again with the same folder resumes.",
    )
    tr.add_argument("--method", default="dextairity", choices=LEARNED_METHODS)
    tr.add_argument(
        "--stage",
        default="both",
        choices=STAGES,
        help="dextairity: grasp (with the fixed blow), blow (with the heuristic grasp) or both",
    )
    tr.add_argument("--task", default="normal-rect", choices=ASSET_KINDS)
    tr.add_argument("--in-process", action="store_true", help="actor and learner in one process")
    tr.add_argument("--episodes", type=int, default=64, help="total episodes (default 64)")
    tr.add_argument("--run", default="runs/dextairity", help="run folder (default runs/dextairity)")
    tr.add_argument("--seed", type=int, default=0, help="first training seed (default 0)")
    tr.add_argument("--resolution", type=int, default=40, help="cloth resolution (default 40)")
    tr.add_argument("--max-steps", type=int, default=5, help="interaction steps per episode")
    tr.add_argument("--checkpoint-every", type=int, default=8, help="episodes (default 8)")
    tr.add_argument("--init", default=None, help="start from this checkpoint's networks")
    tr.add_argument("--init-blow", default=None, help="take the blow network from here")
    _net_args(tr)
    tr.add_argument("--quiet", action="store_true", help="no progress bar")
    _contact_arg(tr)
    tr.set_defaults(func=_train)

    ln = sub.add_parser(
        "learner",
        help="the learner service: stores episodes, trains, publishes weights over Zenoh",
        description="Ingest transitions from actors over Zenoh, store each episode (MCAP and "
        "replay), acknowledge it, train, and publish versioned weights.",
    )
    _service_args(ln)
    ln.add_argument("--listen", action="append", default=None, help="endpoint (repeatable)")
    ln.add_argument("--connect", action="append", default=None, help="router endpoint")
    ln.add_argument("--resume", action="store_true", help="continue from the run's checkpoint")
    ln.add_argument("--episodes", type=int, default=None, help="stop after this many stored")
    ln.add_argument("--checkpoint-every", type=int, default=8, help="episodes (default 8)")
    ln.add_argument(
        "--init",
        default=None,
        help="a new run starts from this checkpoint's (or export's) networks",
    )
    ln.add_argument(
        "--explore-from",
        type=int,
        default=0,
        metavar="N",
        help="explore as if N episodes had been learned already (default 0)",
    )
    _net_args(ln)
    _rerun_arg(ln)
    ln.set_defaults(func=_learner)

    ac = sub.add_parser(
        "actor",
        help="a sim actor: runs episodes with the newest weights, streams transitions",
        description="Run episodes with the newest weights and stream labelled transitions to "
        "the learner over Zenoh; episodes stay on disk until acknowledged.",
    )
    _service_args(ac)
    ac.add_argument("--connect", action="append", default=None, help="endpoint (repeatable)")
    ac.add_argument("--task", default="normal-rect", choices=ASSET_KINDS)
    ac.add_argument("--id", default="actor-0", help="this actor's id (default actor-0)")
    ac.add_argument("--seed", type=int, default=0, help="episode e uses cloth seed SEED + e")
    ac.add_argument("--episodes", type=int, default=None, help="stop after this many")
    ac.add_argument("--resolution", type=int, default=40, help="cloth resolution (default 40)")
    ac.add_argument("--max-steps", type=int, default=5, help="interaction steps per episode")
    ac.add_argument("--width", type=int, default=32, help="grasp FCN channels (default 32)")
    ac.add_argument("--blocks", type=int, default=2, help="dilated residual blocks (default 2)")
    ac.add_argument("--keep-sent", action="store_true", help="keep acknowledged episodes")
    ac.add_argument(
        "--envs", type=int, default=1, help="environments: K actor processes ID-0 .. ID-(K-1)"
    )
    _rerun_arg(ac)
    _contact_arg(ac)
    ac.set_defaults(func=_actor)

    la = sub.add_parser(
        "launch",
        help="a learner and N actors on this host, one command",
        description="Start a learner and N actors on this host over loopback; stop on Ctrl-C "
        "or once E episodes are stored.",
    )
    la.add_argument("--actors", type=int, default=2, help="actor processes (default 2)")
    la.add_argument("--task", default="normal-rect", choices=ASSET_KINDS)
    la.add_argument("--method", default="dextairity", choices=LEARNED_METHODS)
    la.add_argument("--stage", default="both", choices=STAGES)
    la.add_argument("--run", default="run", help="run id: runs/RUN (default run)")
    la.add_argument("--runs-root", default="runs", help="folder of runs (default runs)")
    la.add_argument("--episodes", type=int, default=None, help="stop once this many are stored")
    la.add_argument("--resolution", type=int, default=40, help="cloth resolution (default 40)")
    la.add_argument("--max-steps", type=int, default=5, help="interaction steps per episode")
    la.add_argument("--resume", action="store_true", help="continue the run's checkpoint")
    la.add_argument(
        "--init",
        default=None,
        help="start the new run from this checkpoint's networks (a run, or a `dextairity "
        "export` folder such as weights/grasp-normal-rect); a fresh replay",
    )
    la.add_argument(
        "--explore-from",
        type=int,
        default=0,
        metavar="N",
        help="explore as if N episodes had been learned already (continuing an --init run's "
        "schedule; default 0)",
    )
    la.add_argument(
        "--updates-per-episode",
        type=float,
        default=None,
        help="the learner's updates per network per stored episode (default 2: the paper's 64 "
        "per 32; more trains a short run harder on the same data)",
    )
    la.add_argument("--quiet", action="store_true", help="no progress bar")
    _contact_arg(la)
    _rerun_arg(la)
    la.set_defaults(func=_launch)

    ex = sub.add_parser(
        "export",
        help="copy a run's networks into a small folder to ship, evaluate or start from",
        description="Write a checkpoint's networks and config (no optimiser, no replay) to a "
        "folder that eval --checkpoint / --grasp-checkpoint and launch / train --init read.",
    )
    ex.add_argument("run", help="a run folder (runs/RUN) or a checkpoint folder")
    ex.add_argument("--out", required=True, help="the folder to write (must hold no checkpoint)")
    ex.set_defaults(func=_export)

    vw = sub.add_parser(
        "view",
        help="browse a run in Rerun: what each step saw and chose, and how training went",
        description="Build a Rerun recording from a run's MCAP files (per episode: camera, "
        "value-map heatmap with the chosen grasp, blower arrow, blow candidates, coverage; "
        "across the run: losses, eps, weights version, replay sizes, throughput, actors, "
        "coverage over training) and open the viewer, save it, or serve the web viewer.",
    )
    vw.add_argument("run", help="run id (runs/RUN) or a run folder (e.g. a train --run)")
    vw.add_argument(
        "--episode",
        action="append",
        default=None,
        help="only this episode: SOURCE/N (e.g. actor-0/3) or N (repeatable; default all)",
    )
    vw.add_argument("--save", default=None, metavar="FILE.rrd", help="write the recording")
    vw.add_argument("--web", action="store_true", help="serve the web viewer on localhost")
    vw.add_argument("--web-port", type=int, default=9090, help="web viewer port (default 9090)")
    vw.add_argument("--grpc-port", type=int, default=9876, help="data port (default 9876)")
    vw.add_argument(
        "--bind",
        default="127.0.0.1",
        help="address the web viewer listens on (default 127.0.0.1: this machine only; "
        "reach it from elsewhere with ssh -L 9090:localhost:9090 -L 9876:localhost:9876)",
    )
    vw.add_argument(
        "--screenshot",
        default=None,
        metavar="FILE.png",
        help="with --web: photograph the viewer in headless Chromium, then stop",
    )
    vw.add_argument(
        "--wait",
        type=float,
        default=10.0,
        help="seconds before the first screenshot (then until the viewer has drawn, <= 120 s)",
    )
    vw.add_argument("--runs-root", default="runs", help="folder of runs (default runs)")
    vw.add_argument("--quiet", action="store_true", help="no progress bar")
    vw.set_defaults(func=_view)

    cu = sub.add_parser(
        "curves",
        help="plot a run's training curves to a PNG",
        description="Plot a run's final coverage per stored episode (with its running mean) "
        "and each network's loss, from its MCAP files, to RUN/curves.png (or --out); print the "
        "mean final coverage over its first and last 64 episodes.",
    )
    cu.add_argument("run", help="run id (runs/RUN) or a run folder")
    cu.add_argument("--out", default=None, metavar="FILE.png", help="default RUN/curves.png")
    cu.add_argument("--runs-root", default="runs", help="folder of runs (default runs)")
    cu.set_defaults(func=_curves)

    ro = sub.add_parser(
        "router",
        help="a Zenoh router for runs across hosts",
        description="Run a Zenoh router (PyPI ships no zenohd binary) until SIGTERM/SIGINT.",
    )
    ro.add_argument("--listen", action="append", default=None, help="default tcp/0.0.0.0:7447")
    ro.add_argument("--config", default=None, help="a zenoh JSON5 config (TLS, access control)")
    ro.set_defaults(func=_router)

    mc = sub.add_parser("mcap", help="episode files", description="MCAP episode files.")
    mc_sub = mc.add_subparsers(dest="mcap_command", required=True)
    rec = mc_sub.add_parser("recover", help="rewrite a truncated MCAP file into a valid one")
    rec.add_argument("file")
    rec.add_argument("--out", default=None, help="default: FILE.recovered.mcap")
    rec.set_defaults(func=_mcap)

    bench = sub.add_parser("bench", help="measure speed", description="Benchmarks.")
    bench.add_argument(
        "target",
        choices=["sim", "episode", "learner", "transport", "view"],
        help="what to measure",
    )
    bench.add_argument("--actors", type=int, default=2, help="transport: actor processes")
    bench.add_argument("--json", action="store_true", help="print JSON only")
    bench.add_argument("--quick", action="store_true", help="shorter runs (noisier numbers)")
    bench.add_argument("--no-pybullet", action="store_true", help="skip the PyBullet reference")
    bench.add_argument(
        "--resolution",
        type=int,
        action="append",
        help="cloth resolution to measure (repeatable; default 40 and 64)",
    )
    from shared.sim.config import CONTACT_MODELS

    bench.add_argument(
        "--contact",
        action="append",
        choices=list(CONTACT_MODELS),
        help="sim, episode: self-collision model to measure (repeatable; default both, side by "
        "side, the first the headline)",
    )
    bench.set_defaults(func=_bench)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    args.argv = list(argv) if argv is not None else sys.argv[1:]
    try:
        return int(args.func(args))
    except (ValueError, FileNotFoundError) as exc:
        print(f"dextairity {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"dextairity {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())

"""``dextairity bench bag``: what a bag episode costs, per method, and what training takes.

Usage::

    report = run_bag_bench(BagBenchConfig())          # as `bench bag --json` prints
    report["methods"]["dextairity-fixed"]["cpu_s_per_episode"]

In one process with one thread, after a warm-up (the kernels loaded, the bag's threshold
calibrated): ``episodes`` episodes of each method on the validation grips (the same for every
method), CPU seconds per episode, per blow and per simulated second, and the ms per 10 ms
frame; with ``checkpoint`` the learned blow too, and the CPU seconds of one training update
(a batch of 32) of the bag network, so that a training run's cost per episode can be read off:
an episode's simulation plus ``updates_per_episode`` updates.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from shared.envs.bag import BagEnv, run_bag_episode
from shared.envs.config import BAG_TASKS
from shared.options import opt
from shared.seeds import VALIDATION
from shared.validation import check_range


@dataclass(frozen=True)
class BagBenchConfig:
    bag: str = opt("bag-train", choices=BAG_TASKS, flag="--task", aliases=("--bag",))
    episodes: int = opt(5)
    """Episodes per method (validation seeds from 1,000,000)."""
    checkpoint: str | None = opt(None, metavar="EXPORT")
    """A bag network (`bag export` folder or a `bag train` run): the learned blow and a
    training update are measured too."""
    max_blows: int = opt(4)

    def __post_init__(self) -> None:
        check_range("episodes", self.episodes, lo=1, hi=1000)
        check_range("max_blows", self.max_blows, lo=1, hi=4)


def run_bag_bench(cfg: BagBenchConfig, progress: bool = True) -> dict[str, object]:
    import numba
    import torch

    numba.set_num_threads(1)
    torch.set_num_threads(1)
    task = BagEnv(cfg.bag)
    _ = task.threshold  # calibrated once, outside the timings
    run_bag_episode(task, "dextairity-fixed", VALIDATION.start, max_blows=1)  # warm-up
    methods = ["shake", "dextairity-fixed"]
    policy = None
    if cfg.checkpoint is not None:
        from shared.learning.bag_learner import load_bag_net
        from shared.policies.bag import BagPolicy

        policy = BagPolicy(load_bag_net(cfg.checkpoint)[0], eps=0.0)
        methods.append("dextairity")
    dt = task.scene.sim.config.dt
    out: dict[str, object] = {}
    for m in methods:
        cpu, blows, frames = [], 0, 0
        for k in range(cfg.episodes):
            t = time.process_time()
            ep = run_bag_episode(task, m, VALIDATION.start + k, policy, max_blows=cfg.max_blows)
            cpu.append(time.process_time() - t)
            blows += len(ep.actions)
            frames += int(task.scene.time / dt + 0.5)
            if progress:
                print(f"bench bag: {m} episode {k + 1}/{cfg.episodes}: {cpu[-1]:.2f} CPU-s, "
                      f"{'open' if ep.success else 'closed'}", flush=True)  # fmt: skip
        sim_s = frames * dt
        out[m] = {
            "episodes": cfg.episodes,
            "cpu_s_per_episode": float(np.mean(cpu)),
            "cpu_s_per_blow": float(sum(cpu) / blows) if blows else None,
            "cpu_s_per_sim_s": float(sum(cpu) / sim_s),
            "ms_per_frame": float(1e3 * sum(cpu) / frames),
            "blows_per_episode": blows / cfg.episodes,
        }
    report: dict[str, object] = {
        "bag": cfg.bag, "particles": int(task.scene.sim.positions(0).shape[0]), "methods": out
    }  # fmt: skip
    if cfg.checkpoint is not None:
        from shared.learning.bag_learner import BagLearner, BagTrainConfig

        learner = BagLearner(BagTrainConfig())
        rng = np.random.default_rng(0)
        for _ in range(64):
            heights = rng.random((64, 64), dtype=np.float32)
            learner.add(heights, (-0.4, 0.7, -0.3), bool(rng.random() < 0.3))
        learner.update()
        t = time.process_time()
        for _ in range(20):
            learner.update()
        report["cpu_s_per_update"] = (time.process_time() - t) / 20
    return report


def format_report(r: dict[str, object]) -> str:
    lines = [f"bench bag: {r['bag']} ({r['particles']} particles), one thread"]
    for m, v in r["methods"].items():
        lines.append(
            f"  {m:<17} {v['cpu_s_per_episode']:6.2f} CPU-s per episode "
            f"({v['blows_per_episode']:.1f} blows), {v['ms_per_frame']:.2f} ms per 10 ms frame, "
            f"{v['cpu_s_per_sim_s']:.2f} CPU-s per simulated s"
        )
    if "cpu_s_per_update" in r:
        lines.append(f"  one training update (batch 32): {1e3 * r['cpu_s_per_update']:.1f} ms")
    return "\n".join(lines)

"""``dextairity bench settle``: how the cell's settles end. After every primitive the cell lets
the released cloth come to rest: until its fastest particle is slower than ``SETTLED`` m/s, at
most ``SETTLE_FRAMES`` frames (``UnfoldEnv._settle``). A settle that runs to that cap has a
cloth that never comes to rest: the frames it costs (and the candidate-list rebuilds its
moving particles cause) are the simulator's, not the task's.

Usage::

    report = run_settle_bench(SettleBenchConfig(task="shirt", seeds=6, steps=3))
    report["summary"]["capped_share"], report["summary"]["fastest_median"]

For every settle of ``--seeds`` episodes of ``--method`` (validation seeds from ``SEED0``) the
report gives the frames it ran, whether it hit the cap, the particles' speeds when it ended
(the fastest, the 99th and 90th percentiles, and how many were faster than ``SETTLED``) and the
candidate-list rebuilds during it; the summary gives, over all settles, the mean frames, the
share that hit the cap, the medians of the speeds, the rebuilds per settle frame and the share
of the episodes' frames spent settling. ``--plot FILE.png`` draws where the moving particles
are (the first episode's cloth at the end of each settle, from above).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from shared.options import opt
from shared.seeds import VALIDATION
from shared.sim.config import CONTACT_MODELS

SEED0 = VALIDATION.start + 800_000
"""Validation seeds no other command draws."""


@dataclass(frozen=True)
class SettleBenchConfig:
    task: str = opt("shirt")
    """The cloth family."""
    contact: str = opt("auto", choices=("auto", *CONTACT_MODELS))
    """Self-collision model (auto: the task's default)."""
    method: str = opt("dextairity-fixed", choices=("dextairity-fixed", "flingbot-plus"))
    """The heuristic method the episodes run."""
    seeds: int = opt(6)
    """Episodes (validation seeds from SEED0)."""
    steps: int = opt(3)
    """Interaction steps per episode (each ends with a settle)."""
    plot: str | None = opt(None, metavar="FILE.png")
    """Also draw the first episode's cloth at the end of each settle, from above, its moving
    particles coloured by speed and its seam particles marked."""

    def env(self):
        """The episodes' EnvConfig (its checks name a bad value)."""
        from shared.envs.config import EnvConfig

        return EnvConfig(task=self.task, contact=self.contact)

    def __post_init__(self) -> None:
        from shared.validation import check_range

        check_range("SettleBenchConfig.seeds", self.seeds, lo=1, hi=1000)
        check_range("SettleBenchConfig.steps", self.steps, lo=1, hi=50)
        self.env()


def _speeds(sim) -> np.ndarray:
    p0, p1 = sim.p_range[0]
    return np.linalg.norm(sim.v[p0:p1], axis=1)


def run_settle_bench(cfg: SettleBenchConfig | None = None, progress=print) -> dict[str, object]:
    from shared.envs import unfold
    from shared.envs.episode import run_episode
    from shared.envs.unfold import UnfoldEnv
    from shared.policies.heuristic import HeuristicPolicy
    from shared.sim import cloth
    from shared.sim import kernels as K

    cfg = cfg or SettleBenchConfig()
    cap = unfold.SETTLE_FRAMES
    settles: list[dict[str, object]] = []
    frames = [0]  # every frame the episodes ran
    current = {"seed": 0, "step": 0}
    shots: list[tuple] = []  # the first episode's cloth at the end of each settle
    original_settle, original_run = cloth.ClothSim.settle, cloth.ClothSim._run

    def counted_run(sim, n, moving, stop_speed):
        original_run(sim, n, moving, stop_speed)
        frames[0] += int(sim.stats[0, K.ST_FRAMES])

    def recorded_settle(sim, max_frames, speed):
        rebuilds = int(sim.stats[0, K.ST_REBUILDS])
        n = original_settle(sim, max_frames, speed)
        v = _speeds(sim)
        settles.append(
            {
                "seed": current["seed"],
                "step": current["step"],
                "frames": n,
                "capped": n >= max_frames,
                "fastest": float(v.max()),
                "p99": float(np.percentile(v, 99)),
                "p90": float(np.percentile(v, 90)),
                "above": int((v >= speed).sum()),
                "particles": len(v),
                "rebuilds": int(sim.stats[0, K.ST_REBUILDS]) - rebuilds,
            }
        )
        if current["seed"] == SEED0:
            p0, p1 = sim.p_range[0]
            t0, t1 = sim.t_range[0]
            shots.append((n, sim.x[p0:p1].copy(), v, sim.tri[t0:t1] - p0, sim.assets[0].mesh.layer))
        current["step"] += 1
        return n

    policy = HeuristicPolicy(cfg.method)
    episodes = []
    cloth.ClothSim.settle, cloth.ClothSim._run = recorded_settle, counted_run
    try:
        with UnfoldEnv(cfg.env()) as env:
            for k in range(cfg.seeds):
                seed = SEED0 + k
                current.update(seed=seed, step=0)
                f0, c0 = frames[0], time.process_time()
                ep = run_episode(env, cfg.method, policy, seed, max_steps=cfg.steps)
                episodes.append(
                    {
                        "seed": seed,
                        "frames": frames[0] - f0,
                        "cpu_s": time.process_time() - c0,
                        "coverage": [float(c) for c in ep.coverage],
                    }
                )
                contact = env.sim.config.contact
                progress(
                    f"seed {seed}: {frames[0] - f0} frames, settles "
                    + ", ".join(str(s["frames"]) for s in settles if s["seed"] == seed)
                )
    finally:
        cloth.ClothSim.settle, cloth.ClothSim._run = original_settle, original_run
    if cfg.plot:
        _plot(cfg, shots, unfold.SETTLED)
    fr = np.array([s["frames"] for s in settles], float)
    total = sum(e["frames"] for e in episodes)
    summary = {
        "settles": len(settles),
        "frames_mean": float(fr.mean()) if len(fr) else 0.0,
        "capped_share": float(np.mean([s["capped"] for s in settles])) if settles else 0.0,
        "fastest_median": float(np.median([s["fastest"] for s in settles])) if settles else 0.0,
        "p99_median": float(np.median([s["p99"] for s in settles])) if settles else 0.0,
        "p90_median": float(np.median([s["p90"] for s in settles])) if settles else 0.0,
        "above_mean": float(np.mean([s["above"] for s in settles])) if settles else 0.0,
        "rebuilds_per_settle_frame": float(sum(s["rebuilds"] for s in settles) / max(1, fr.sum())),
        "settle_share_of_frames": float(fr.sum() / total) if total else 0.0,
        "cpu_s_per_episode": float(np.mean([e["cpu_s"] for e in episodes])),
    }
    return {
        "task": cfg.task,
        "method": cfg.method,
        "contact": contact,
        "steps": cfg.steps,
        "seeds": [SEED0, SEED0 + cfg.seeds - 1],
        "settled_speed": unfold.SETTLED,
        "max_frames": cap,
        "plot": cfg.plot,
        "summary": summary,
        "settles": settles,
        "episodes": episodes,
    }


def _plot(cfg: SettleBenchConfig, shots: list[tuple], settled: float) -> None:
    """The first episode's cloth at the end of each settle, from above (``cfg.plot``)."""
    from pathlib import Path

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from shared.sim.mesh import SEAM

    fig, axes = plt.subplots(1, len(shots), figsize=(5.0 * len(shots), 5.6), squeeze=False)
    sc = None
    for ax, (n, x, v, tri, layer) in zip(axes[0], shots, strict=True):
        ax.triplot(x[:, 0], x[:, 1], tri, color="0.85", lw=0.3)
        seam = layer == SEAM
        ax.scatter(x[seam, 0], x[seam, 1], s=3, c="tab:green", label="seam particles")
        moving = v >= settled
        sc = ax.scatter(x[moving, 0], x[moving, 1], s=14, c=np.log10(v[moving]),
                        cmap="magma_r", vmin=np.log10(settled), vmax=0.5,
                        label=f"moving >= {settled:g} m/s")  # fmt: skip
        ax.set_aspect("equal")
        ax.set_title(f"{n} frames: {int(moving.sum())} moving, fastest {v.max():.2f} m/s",
                     fontsize=9)  # fmt: skip
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
    axes[0][0].legend(loc="lower left", fontsize=8)
    if sc is not None:
        fig.colorbar(sc, ax=axes[0], label="log10 speed (m/s)", shrink=0.7)
    fig.suptitle(f"{cfg.task}, seed {SEED0}, {cfg.method}: the cloth at the end of each "
                 "step's settle, from above")  # fmt: skip
    Path(cfg.plot).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(cfg.plot, dpi=110)
    plt.close(fig)


def format_report(r: dict[str, object]) -> str:
    s = r["summary"]
    return "\n".join(
        [
            f"{s['settles']} settles of {len(r['episodes'])} {r['steps']}-step {r['method']} "
            f"episodes on {r['task']} ({r['contact']} contact; a settle ends when the fastest "
            f"particle is below {r['settled_speed']:g} m/s, at most {r['max_frames']} frames):",
            f"  frames a settle      {s['frames_mean']:.0f} (at the cap: "
            f"{100 * s['capped_share']:.0f}%); {100 * s['settle_share_of_frames']:.0f}% of the "
            f"episodes' frames",
            f"  speeds at its end    fastest {s['fastest_median']:.3f} m/s, 99th percentile "
            f"{s['p99_median']:.4f}, 90th {s['p90_median']:.4f} (medians); "
            f"{s['above_mean']:.0f} particles above the threshold (mean)",
            f"  rebuilds             {s['rebuilds_per_settle_frame']:.2f} a settle frame",
            f"  CPU-s an episode     {s['cpu_s_per_episode']:.1f}",
        ]
    )

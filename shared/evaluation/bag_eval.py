"""``dextairity bag eval``: the bag-opening methods on the simulated bags, summarised as the
paper's Table III (success rate / normalised area) and Fig. 8 (success vs blow step).

Usage::

    rows = run_bag_eval(BagEvalConfig(bags=("bag-small",), episodes=20, out="bag_eval"))

Writes ``out/episodes.jsonl`` (one line per episode as it finishes: nothing lost if cut
short), ``out/results.json`` (the config, the code's commit and machine, and per bag and
method ``success_rate`` and ``normalized_area`` each with ``mean`` and ``ci95`` (mean +- 1.96
standard errors), ``success_per_blow`` (the fraction open after 1..4 blows), CPU seconds, and
``per_episode``) and ``out/success.png`` (success vs blow step per bag). Every method sees the
same grips (seeds ``seed, seed + 1, ...``: validation seeds; training seeds are refused).
"""

from __future__ import annotations

import json
import math
import multiprocessing as mp
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from shared.envs.bag import BAG_METHODS, MAX_BLOWS, BagEnv, run_bag_episode
from shared.envs.config import BAG_TASKS
from shared.evaluation.evaluate import _init_worker, mean_ci95
from shared.options import config_dict, opt
from shared.provenance import provenance
from shared.seeds import VALIDATION, check_eval_seeds
from shared.validation import ConfigError, check_range


@dataclass(frozen=True)
class BagEvalConfig:
    bags: tuple[str, ...] = opt(("bag-train",), flag="--task", choices=BAG_TASKS,
                                aliases=("--bag",))  # fmt: skip
    """The bags (the paper's training bag and its three test bags); ``--bag`` is the same."""
    methods: tuple[str, ...] = opt(("shake", "dextairity-fixed"), flag="--method",
                                   choices=BAG_METHODS)  # fmt: skip
    """The methods, each on the same grips (``dextairity`` needs --checkpoint)."""
    checkpoint: str | None = opt(None, metavar="RUN")
    """A `dextairity bag train` run (or its bag/ checkpoint folder): ``dextairity`` blows
    with its network, greedily."""
    runs_root: str = opt("runs")
    episodes: int = opt(20)
    """Episodes per bag and method."""
    seed: int = opt(VALIDATION.start)
    """The first seed (validation seeds: shared.seeds)."""
    workers: int = opt(2)
    """Worker processes."""
    max_blows: int = opt(MAX_BLOWS)
    """Blows per episode at most (the paper: 4)."""
    out: str = opt("bag_eval")
    """Output folder."""
    allow_test: bool = opt(False, cli=False)

    def __post_init__(self) -> None:
        if not self.bags or not self.methods:
            raise ValueError("bags and methods: expected at least one of each")
        check_range("episodes", self.episodes, lo=1, hi=100_000)
        check_range("workers", self.workers, lo=1, hi=256)
        check_eval_seeds(self.seed, self.episodes, self.allow_test)
        check_range("max_blows", self.max_blows, lo=1, hi=MAX_BLOWS)
        if "dextairity" in self.methods and self.checkpoint is None:
            raise ValueError("method 'dextairity' needs --checkpoint RUN (a bag train run)")
        if self.checkpoint is not None:
            from shared.learning.bag_learner import bag_folder, read_bag_state

            folder = bag_folder(self.checkpoint, self.runs_root)
            read_bag_state(folder)  # refused naming what is missing
            object.__setattr__(self, "checkpoint", str(folder))


_NETS: dict[str, object] = {}


def _job(
    bag: str, method: str, seed: int, checkpoint: str | None, max_blows: int
) -> dict[str, object]:
    policy = None
    if method == "dextairity":
        from shared.learning.bag_learner import load_bag_net
        from shared.policies.bag import BagPolicy

        if checkpoint not in _NETS:
            _NETS[checkpoint] = load_bag_net(checkpoint)[0]
        policy = BagPolicy(_NETS[checkpoint], eps=0.0)
    return run_bag_episode(BagEnv(bag), method, seed, policy, max_blows=max_blows).to_dict()


def _stat(values: list[float]) -> dict[str, object]:
    """Mean and 95% interval (mean +- 1.96 standard errors, within [0, 1]: both measures are
    fractions)."""
    st = mean_ci95(values)
    lo, hi = st["ci95"]
    return st | {"ci95": [max(lo, 0.0), min(hi, 1.0)]}


def _rate(successes: list[bool]) -> dict[str, object]:
    """A success rate and its 95% Wilson score interval (sound at 0 or n successes, where the
    normal interval collapses to a point)."""
    n, k = len(successes), int(sum(successes))
    p, z = k / n, 1.96
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return {"mean": p, "ci95": [max(centre - half, 0.0), min(centre + half, 1.0)], "n": n,
            "interval": "wilson"}  # fmt: skip


def summarise_bag(bag: str, method: str, episodes: list[dict[str, object]]) -> dict[str, object]:
    eps = sorted(episodes, key=lambda e: e["seed"])
    steps = 1 if method == "shake" else max([len(e["areas"]) for e in eps] + [1])
    per_blow = [
        float(np.mean([e["opened_at"] is not None and e["opened_at"] <= k for e in eps]))
        for k in range(1, steps + 1)
    ]
    return {
        "bag": bag,
        "method": method,
        "episodes": len(eps),
        "success_rate": _rate([bool(e["success"]) for e in eps]),
        "normalized_area": _stat([e["normalized_area"] for e in eps]),
        "success_per_blow": per_blow,
        "threshold_m2": eps[0]["threshold"] if eps else None,
        "cpu_s_per_episode": float(np.mean([e["cpu_s"] for e in eps])),
        "per_episode": eps,
    }


PAPER_TABLE_III = {
    "shake": {"bag-small": (0.00, 0.56), "bag-yellow": (0.00, 0.68), "bag-blue": (0.00, 0.65)},
    "dextairity-fixed": {"bag-small": (0.40, 0.86), "bag-yellow": (0.52, 0.92),
                         "bag-blue": (0.56, 0.94)},
    "dextairity": {"bag-small": (0.98, 0.99), "bag-yellow": (0.94, 0.99),
                   "bag-blue": (0.84, 0.99)},
}  # fmt: skip
"""The paper's Table III (real bags): success rate / normalised area per method and bag."""


def table3_markdown(rows: list[dict[str, object]], source: str = "") -> str:
    """Table III as markdown: success rate and normalised area with 95% intervals per bag and
    method, and the paper's real-bag figures beside them."""
    bags = list(dict.fromkeys(r["bag"] for r in rows))
    methods = list(dict.fromkeys(r["method"] for r in rows))
    cell = {(r["bag"], r["method"]): r for r in rows}
    lines = ["| method | " + " | ".join(bags) + " |", "|---|" + "---|" * len(bags)]
    for m in methods:
        parts = []
        for b in bags:
            r = cell.get((b, m))
            if r is None:
                parts.append("")
                continue
            s, a = r["success_rate"], r["normalized_area"]
            paper = PAPER_TABLE_III.get(m, {}).get(b)
            ref = f" (paper {paper[0]:.2f} / {paper[1]:.2f})" if paper else ""
            parts.append(
                f"{s['mean']:.2f} [{s['ci95'][0]:.2f}, {s['ci95'][1]:.2f}] / {a['mean']:.2f} "
                f"[{a['ci95'][0]:.2f}, {a['ci95'][1]:.2f}]{ref}"
            )
        lines.append(f"| {m} | " + " | ".join(parts) + " |")
    n = sorted({r["episodes"] for r in rows})
    lines.append("")
    lines.append(
        f"Success rate / normalised area, mean [95% interval], {'/'.join(map(str, n))} "
        "episodes per cell; the paper's figures are its real bags (its bag-train has none)."
        + (f" From {source}." if source else "")
    )
    lines += ["", "Success vs blow step (the paper's Fig. 8): the fraction of episodes open after "
              "at most k blows (shake: after its rocking).", ""]  # fmt: skip
    k = max(len(r["success_per_blow"]) for r in rows)
    lines.append("| method | bag | " + " | ".join(f"k = {i + 1}" for i in range(k)) + " |")
    lines.append("|---|---|" + "---|" * k)
    for m in methods:
        for b in bags:
            r = cell.get((b, m))
            if r is not None:
                ys = [f"{y:.2f}" for y in r["success_per_blow"]]
                lines.append(f"| {m} | {b} | " + " | ".join(ys + [""] * (k - len(ys))) + " |")
    return "\n".join(lines) + "\n"


def plot_success(rows: list[dict[str, object]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    bags = list(dict.fromkeys(r["bag"] for r in rows))
    fig, axes = plt.subplots(1, len(bags), figsize=(3.2 * len(bags), 3.0), squeeze=False)
    for ax, bag in zip(axes[0], bags, strict=True):
        for r in rows:
            if r["bag"] != bag:
                continue
            ys = r["success_per_blow"]
            if r["method"] == "shake":
                ax.axhline(ys[0], ls="--", color="grey", label="shake")
            else:
                ax.plot(range(1, len(ys) + 1), ys, marker="o", label=r["method"])
        ax.set_title(bag)
        ax.set_xlabel("blow step")
        ax.set_ylim(-0.02, 1.02)
        ax.set_xticks(range(1, MAX_BLOWS + 1))
    axes[0][0].set_ylabel("success rate")
    axes[0][-1].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def run_bag_eval(cfg: BagEvalConfig, progress: bool = True) -> list[dict[str, object]]:
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    jobs = [
        (b, m, cfg.seed + k, cfg.checkpoint, cfg.max_blows)
        for b in cfg.bags
        for m in cfg.methods
        for k in range(cfg.episodes)
    ]
    done: dict[tuple[str, str], list[dict[str, object]]] = {
        (b, m): [] for b in cfg.bags for m in cfg.methods
    }
    bar = tqdm(total=len(jobs), desc="bag eval", unit="episode", disable=not progress)
    with (
        (out / "episodes.jsonl").open("w") as log,
        ProcessPoolExecutor(
            cfg.workers, mp_context=mp.get_context("spawn"), initializer=_init_worker
        ) as pool,
    ):
        futures = [pool.submit(_job, *j) for j in jobs]
        for fut in as_completed(futures):
            ep = fut.result()
            done[(ep["task"], ep["method"])].append(ep)
            log.write(json.dumps(ep) + "\n")
            log.flush()
            bar.set_postfix_str(f"{ep['task']} {ep['method']} {'open' if ep['success'] else '-'}")
            bar.update(1)
    bar.close()
    rows = [summarise_bag(b, m, done[(b, m)]) for b in cfg.bags for m in cfg.methods]
    nets = {}
    if cfg.checkpoint is not None:
        from shared.learning.bag_learner import read_bag_state

        st = read_bag_state(Path(cfg.checkpoint))
        nets = {"checkpoint": cfg.checkpoint, "sha256": st["sha256"]["nets.safetensors"],
                "episodes": st["episodes"], "trained_commit": st["commit"]}  # fmt: skip
    (out / "results.json").write_text(
        json.dumps(
            {"config": config_dict(cfg), "network": nets, "results": rows, **provenance()},
            indent=2,
        )
    )
    plot_success(rows, out / "success.png")
    (out / "table3.md").write_text(table3_markdown(rows, str(out / "results.json")))
    return rows


def render_table3(results: str | Path | list[str | Path], out: str | Path | None = None) -> Path:
    """table3.md (and success.png) from one or more results.json files that ``run_bag_eval``
    wrote (beside the first, or in ``out``), every cell summarised again from its episodes
    (``per_episode``) by this code. Cells of several files must be on the same seeds per bag
    (the same grips), and no cell may come twice."""
    paths = [Path(p) for p in (results if isinstance(results, list) else [results])]
    rows, seeds, seen = [], {}, set()
    for path in paths:
        for r in json.loads(path.read_text())["results"]:
            key = (r["bag"], r["method"])
            if key in seen:
                raise ConfigError(f"{path}: {key[1]} on {key[0]} again: each cell once")
            seen.add(key)
            got = [e["seed"] for e in r["per_episode"]]
            if seeds.setdefault(r["bag"], got) != got:
                raise ConfigError(
                    f"{path}: {r['method']} on {r['bag']} ran seeds {got[0]}..{got[-1]} "
                    f"({len(got)}), the other cells {seeds[r['bag']][0]}.."
                    f"{seeds[r['bag']][-1]} ({len(seeds[r['bag']])}): not the same grips"
                )
            rows.append(summarise_bag(r["bag"], r["method"], r["per_episode"]))
    folder = Path(out) if out is not None else paths[0].parent
    folder.mkdir(parents=True, exist_ok=True)
    source = ", ".join(map(str, paths))
    (folder / "table3.md").write_text(table3_markdown(rows, source))
    plot_success(rows, folder / "success.png")
    return folder / "table3.md"


# ------------------------------------------------------------------------------ the sweep
SWEEP_P_Y = (-0.5, -0.35)
SWEEP_P_Z = (0.55, 0.7, 0.85)
SWEEP_R_X_DEG = (-60.0, -40.0, -20.0, 0.0)


@dataclass(frozen=True)
class BagSweepConfig:
    bag: str = opt("bag-train", choices=BAG_TASKS, flag="--task", aliases=("--bag",))
    """The bag, held at its reference grip (the grasp box's centre, the middle spacing, no
    tilt)."""
    pressure: bool = opt(True)
    """The control-volume pressure on (off: the jet's particles alone)."""
    p_y: tuple[float, ...] = opt(SWEEP_P_Y)
    """Nozzle positions along y, m."""
    p_z: tuple[float, ...] = opt(SWEEP_P_Z)
    """Nozzle heights, m."""
    r_x: tuple[float, ...] = opt(SWEEP_R_X_DEG, metavar="DEG")
    """Nozzle pitches, degrees (negative: down)."""
    workers: int = opt(2)
    out: str = opt("bag_sweep")
    """Output folder: sweep.json and sweep.png."""

    def __post_init__(self) -> None:
        check_range("workers", self.workers, lo=1, hi=256)
        from shared.sim.bag import BlowAction

        for py in self.p_y:  # each pose in the action space, or refused naming the field
            for pz in self.p_z:
                for rx in self.r_x:
                    BlowAction(py, pz, math.radians(rx))


def _sweep_job(bag: str, pressure: bool, p_y: float, p_z: float, r_x: float) -> dict:
    from shared.envs.bag import BLOW_ON_S, FPS, MEASURE_S
    from shared.sim.bag import (
        BagAirConfig,
        BagScene,
        BlowAction,
        bag_spec,
        open_threshold,
        reference_pose,
    )

    spec = bag_spec(bag)
    sc = BagScene(spec, seed=0, pose=reference_pose(spec), air=BagAirConfig(pressure=pressure))
    closed = sc.air_model.volume
    sc.set_blower(BlowAction(p_y, p_z, r_x))
    sc.run(BLOW_ON_S)
    area = sc.measure(MEASURE_S, FPS)
    thr = open_threshold(spec)
    return {"p_y": p_y, "p_z": p_z, "r_x": r_x, "area_m2": area, "open": area >= thr,
            "threshold_m2": thr, "volume_m3": sc.air_model.volume, "closed_volume_m3": closed,
            "pressure_pa": sc.air_model.dp}  # fmt: skip


def run_bag_sweep(cfg: BagSweepConfig, progress: bool = True) -> dict[str, object]:
    """The fixed blow's grid of poses at the reference grip: the area each opens (the band of
    poses that opens a bag, and how ``FIXED_BLOW`` was chosen)."""
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    jobs = [(cfg.bag, cfg.pressure, py, pz, math.radians(rx))
            for py in cfg.p_y for pz in cfg.p_z for rx in cfg.r_x]  # fmt: skip
    rows = []
    bar = tqdm(total=len(jobs), desc="bag sweep", unit="pose", disable=not progress)
    with ProcessPoolExecutor(
        cfg.workers, mp_context=mp.get_context("spawn"), initializer=_init_worker
    ) as pool:
        for fut in as_completed([pool.submit(_sweep_job, *j) for j in jobs]):
            rows.append(fut.result())
            bar.update(1)
    bar.close()
    rows.sort(key=lambda r: (r["p_y"], r["p_z"], r["r_x"]))
    best = max(rows, key=lambda r: r["area_m2"])
    report = {"config": config_dict(cfg), "poses": rows, "best": best,
              "opened": sum(r["open"] for r in rows), **provenance()}  # fmt: skip
    (out / "sweep.json").write_text(json.dumps(report, indent=2))
    _plot_sweep(rows, out / "sweep.png", cfg)
    return report


def _plot_sweep(rows: list[dict], path: Path, cfg: BagSweepConfig) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(cfg.p_y), figsize=(3.4 * len(cfg.p_y), 3.0), squeeze=False)
    axes = list(axes[0])
    thr = rows[0]["threshold_m2"]
    for ax, py in zip(axes, cfg.p_y, strict=True):
        grid = np.array([[next(r["area_m2"] for r in rows if r["p_y"] == py and r["p_z"] == pz
                               and math.isclose(r["r_x"], math.radians(rx)))
                          for rx in cfg.r_x] for pz in cfg.p_z])  # fmt: skip
        im = ax.imshow(grid / thr, origin="lower", vmin=0.0, vmax=1.5, cmap="viridis")
        for i in range(grid.shape[0]):
            for j in range(grid.shape[1]):
                ax.text(j, i, f"{grid[i, j] / thr:.2f}", ha="center", va="center",
                        color="w" if grid[i, j] < thr else "k", fontsize=8)  # fmt: skip
        ax.set_xticks(range(len(cfg.r_x)), [f"{r:.0f}" for r in cfg.r_x])
        ax.set_yticks(range(len(cfg.p_z)), [f"{z:.2f}" for z in cfg.p_z])
        ax.set_xlabel("r_x (deg)")
        ax.set_title(f"p_y = {py} m")
    axes[0].set_ylabel("p_z (m)")
    fig.colorbar(im, ax=axes, label="area / threshold")
    fig.suptitle(f"{cfg.bag}, reference grip, pressure {'on' if cfg.pressure else 'off'}",
                 fontsize=9)  # fmt: skip
    fig.savefig(path, dpi=120)
    plt.close(fig)

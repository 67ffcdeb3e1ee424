"""``dextairity bench crumple``: how crumpled the starts are (the top camera's coverage after
``shared.sim.crumple``), as the model is now and with one suspect changed at a time, on
validation seeds: which of the model's choices makes the piles looser than the paper's.

Usage::

    report = run_crumple_bench(CrumpleBenchConfig(task="xlarge-rect", seeds=16))
    report["variants"]["as is"]["mean"], report["variants"]["no air drag"]["mean"]

The paper's start coverage (its Table I, final minus delta): 31.5 / 25.9 / 24.3 / 23.5 % for
Large, X-Large, Shirt and Dress (``PAPER_START``). Each variant crumples the same seeds' cloths
(the same draws: lift point, height, yaw) in one batched simulation and measures each start as
an episode does (``Cameras.table``, 4 mm cells); the report gives every start, the mean with a
95 % interval (1.96 standard errors), the mean's change from "as is" and the CPU seconds per start.
The paper's numbers were measured with the original code's metric (particles splatted +-1 cm on
a grid over the cloth's bounding box, ``coverage.original_cover_area``), which reads a pile higher
than ours; each start is also given in it (``original_metric``: the pile's area over the flat
cloth's, at the original's 1 cm or half our spacing where that is coarser, so as to leave no
gaps), to compare like with like.

A looser model crumples tighter but may no longer be opened by the jet (the air was calibrated
with the model as it is). ``--jet`` also runs, for every variant, the physics tests' jet scene
(``scenes.blow_half_folded``: a 0.9 m square folded in half, at the variant's resolution, with
its model changes and the task's contact model), blown into the fold and aimed away: the
coverage before and after each, and whether it passes as the physics tests require (into the
fold gains more than ``FOLD_OPENS``, aimed away changes less than ``AWAY_CHANGES``).

A model that crumples as the paper's and whose jet opens a fold may still unfold worse in the
cell. ``--episodes N`` also runs N episodes of ``--method`` (a heuristic one, or a learned one
with ``--checkpoint`` / ``--grasp-checkpoint``, as ``eval`` takes them) with every variant that
the cell's config can express (bending, resolution and spacing: ``EnvConfig.bending``,
``EnvConfig.resolution``, ``EnvConfig.spacing``), from the same seeds as the starts, so each
episode starts from the pile measured above: start, final and delta coverage, and the final's
change from "as is", paired over the seeds.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace

import numpy as np

from shared.envs.config import MAX_STEPS
from shared.evaluation.evaluate import METHODS, mean_ci95
from shared.options import opt
from shared.seeds import VALIDATION
from shared.validation import check_choice, check_range

PAPER_START = {"large-rect": 0.315, "xlarge-rect": 0.259, "shirt": 0.243, "dress": 0.235}
"""The paper's start coverage (Table I's final minus its delta)."""
SEED0 = VALIDATION.start + 700_000
"""Validation seeds no other command draws (a tuning study must never see the test split)."""
VARIANTS: dict[str, dict[str, dict[str, float]]] = {
    "as is": {},
    "bending x0.25": {"sim": {"bending_rigidity": 0.25}},
    "no air drag": {"sim": {"air_density": 0.0}},
    "self-friction 1.0": {"sim": {"self_friction": 1.0}},
    "damping 1.0": {"sim": {"damping": 1.0}},
    "held until still (8 s)": {"crumple": {"max_hold_s": 8.0}},
    "resolution 64": {"asset": {"resolution": 64}},
    "bending x0.1": {"sim": {"bending_rigidity": 0.1}},
    "thickness 4 mm": {"sim": {"thickness": 0.004}},
    "no height rejection": {"crumple": {"max_height": 10.0}},
    "bending x0.25, resolution 64": {
        "sim": {"bending_rigidity": 0.25},
        "asset": {"resolution": 64},
    },
    "bending x0.1, resolution 64": {
        "sim": {"bending_rigidity": 0.1},
        "asset": {"resolution": 64},
    },
    "bending x0.1, thickness 4 mm": {"sim": {"bending_rigidity": 0.1, "thickness": 0.004}},
    "bending x0.1, thickness 4 mm, resolution 64": {
        "sim": {"bending_rigidity": 0.1, "thickness": 0.004},
        "asset": {"resolution": 64},
    },
    "resolution 80": {"asset": {"resolution": 80}},
    "bending x0.03": {"sim": {"bending_rigidity": 0.03}},
    "bending x0.03, resolution 64": {
        "sim": {"bending_rigidity": 0.03},
        "asset": {"resolution": 64},
    },
    "bending x0.1, resolution 80": {
        "sim": {"bending_rigidity": 0.1},
        "asset": {"resolution": 80},
    },
    "bending x0.03, thickness 4 mm, resolution 64": {
        "sim": {"bending_rigidity": 0.03, "thickness": 0.004},
        "asset": {"resolution": 64},
    },
    "spacing 1 cm": {"asset": {"spacing": 0.01}},
    "spacing 1 cm, bending x0.3": {"sim": {"bending_rigidity": 0.3}, "asset": {"spacing": 0.01}},
    "spacing 1 cm, bending x0.1": {"sim": {"bending_rigidity": 0.1}, "asset": {"spacing": 0.01}},
    "spacing 1.4 cm": {"asset": {"spacing": 0.014}},
    # The original loads its garment meshes with the arguments shifted by one
    # (``pyflex.add_cloth_mesh(..., stiffness, cloth_mass)`` where the binding takes ``uvs,
    # stiffness, mass``): the scalar mass becomes a one-element stiffness array whose bend and
    # shear entries are read past its end, uninitialised memory (the top half of a heap pointer:
    # ~1e-41, no bending; shear anything). These variants are garments as limp as that.
    "bending ~0": {"sim": {"bending_rigidity": 2e-4}},
    "bending ~0, shear ~0": {"sim": {"bending_rigidity": 2e-4, "shear_stiffness": 0.001}},
    "bending ~0, shear ~0, resolution 80": {
        "sim": {"bending_rigidity": 2e-4, "shear_stiffness": 0.001},
        "asset": {"resolution": 80},
    },
}
"""Each suspect: SimConfig fields (bending_rigidity as a factor of the task's own),
``crumple`` arguments, or the asset's resolution or particle spacing (m, the same for every
size as in the original code: ``named_asset``'s ``spacing``)."""


@dataclass(frozen=True)
class CrumpleBenchConfig:
    task: str = opt("xlarge-rect")
    """The cloth (large-rect, xlarge-rect, shirt, dress)."""
    seeds: int = opt(16)
    """Starts per variant (validation seeds from SEED0)."""
    variants: tuple[str, ...] = opt(tuple(VARIANTS))
    """Which suspects (names of VARIANTS; "as is" is always measured)."""
    jet: bool = opt(False)
    """Also blow each variant's half-folded square (the physics tests' jet scene)."""
    episodes: int = opt(0)
    """Also run this many episodes with each variant the cell can take (bending, resolution),
    from the first of the same seeds (0: none)."""
    method: str = opt("dextairity-fixed", choices=METHODS)
    """The episodes' method."""
    checkpoint: str | None = opt(None, metavar="RUN")
    """As eval's: the method the run trained acts with its networks."""
    grasp_checkpoint: str | None = opt(None, metavar="RUN")
    """As eval's: the method grasps with that run's grasp network."""
    stop: bool = opt(False)
    """As eval's: learned policies may end an episode (Table I's rows do)."""
    max_steps: int = opt(MAX_STEPS)
    """Interaction steps per episode."""
    workers: int = opt(2)
    """Worker processes for the episodes."""

    def __post_init__(self) -> None:
        check_choice("task", self.task, tuple(PAPER_START))
        check_range("seeds", self.seeds, lo=2, hi=256)
        for v in self.variants:
            check_choice("variants", v, tuple(VARIANTS))
        check_range("episodes", self.episodes, lo=0, hi=self.seeds)
        check_range("workers", self.workers, lo=1, hi=256)
        check_range("max_steps", self.max_steps, lo=1, hi=MAX_STEPS)
        if self.episodes:
            self.eval_config("as is", "/nonexistent")  # the method and networks checked now

    def eval_config(self, variant: str, out: str):
        """The episodes' EvalConfig with ``variant``'s model (None: the cell cannot take it)."""
        from shared.evaluation.evaluate import EvalConfig

        env = cell_env(self.task, VARIANTS[variant])
        if env is None:
            return None
        return EvalConfig(
            methods=(self.method,), env=env, episodes=self.episodes, seed=SEED0,
            workers=self.workers, out=out, checkpoint=self.checkpoint,
            grasp_checkpoint=self.grasp_checkpoint, stop=self.stop, max_steps=self.max_steps,
        )  # fmt: skip


def cell_env(task: str, change: dict[str, dict[str, float]]):
    """The cell's EnvConfig with a variant's model, or None where the variant changes what the
    cell's config does not take (anything but the bending rigidity, resolution and spacing)."""
    from shared.envs.config import EnvConfig

    sim = change.get("sim", {})
    if change.get("crumple") or set(sim) - {"bending_rigidity"}:
        return None
    bending = _sim_config(task, change).bending_rigidity if sim else None
    return EnvConfig(task=task, resolution=_resolution(change), bending=bending,
                     spacing=_spacing(change))  # fmt: skip


def _sim_config(task: str, change: dict[str, dict[str, float]]):
    """The task's SimConfig with a variant's model changes (bending as a factor)."""
    from shared.sim.catalog import task_contact
    from shared.sim.config import SimConfig

    cfg = SimConfig(contact=task_contact(task))
    sim_change = dict(change.get("sim", {}))
    if "bending_rigidity" in sim_change:
        sim_change["bending_rigidity"] *= cfg.bending_rigidity
    return replace(cfg, **sim_change)


def _resolution(change: dict[str, dict[str, float]]) -> int:
    from shared.sim.catalog import DEFAULT_RESOLUTION

    return int(change.get("asset", {}).get("resolution", DEFAULT_RESOLUTION))


def _spacing(change: dict[str, dict[str, float]]) -> float | None:
    return change.get("asset", {}).get("spacing")


def _starts(task: str, seeds: list[int], change: dict[str, dict[str, float]]) -> dict:
    from shared.sim.catalog import named_asset
    from shared.sim.cloth import ClothSim
    from shared.sim.coverage import ORIGINAL_RADIUS, coverage_from_mask, original_cover_area
    from shared.sim.crumple import crumple
    from shared.sim.render import Cameras

    res, spacing = _resolution(change), _spacing(change)
    assets = [named_asset(task, s, res, spacing) for s in seeds]
    cfg = _sim_config(task, change)
    c0 = time.process_time()
    sim = ClothSim(assets, cfg, seeds=seeds)
    flat = [sim.positions(c).copy() for c in range(len(assets))]
    reports = crumple(sim, seeds, **change.get("crumple", {}))
    cpu = time.process_time() - c0
    cams = Cameras()
    cell = cams.table_cell**2
    cov = [
        coverage_from_mask(cams.table(sim.positions(c), sim.triangles(c)), cell, a.flat_area)
        for c, a in enumerate(assets)
    ]
    original = []  # the original code's metric: its 1 cm, or half our spacing where coarser
    for c, a in enumerate(assets):
        r = max(ORIGINAL_RADIUS, 0.5 * a.mesh.spacing)
        original.append(original_cover_area(sim.positions(c), r) / original_cover_area(flat[c], r))
    return {
        "coverage": cov,
        "original_metric": original,
        "attempts": [r.attempts for r in reports],
        "cpu_s_per_start": cpu / len(seeds),
        "resolution": res if spacing is None else None,  # with a spacing: per cloth
        "spacing_m": [float(a.mesh.spacing) for a in assets],
        "particles": [int(a.mesh.rest.shape[0]) for a in assets],
        "thickness_m": [float(t) for t in sim.thickness],  # capped at 0.45 x each spacing
    }


def _jet(task: str, change: dict[str, dict[str, float]]) -> dict:
    """The jet scene with a variant's model: blown into the fold and aimed away."""
    from shared.sim import scenes
    from shared.sim.assets import rectangle
    from shared.sim.catalog import spacing_resolution
    from shared.sim.cloth import ClothSim

    side = 0.9  # the jet scene's square, m
    cfg, res, spacing = _sim_config(task, change), _resolution(change), _spacing(change)
    if spacing is not None:
        res = spacing_resolution(side, spacing)
    out: dict[str, float | bool | str] = {"contact": cfg.contact, "resolution": res}
    c0 = time.process_time()
    for name, yaw in (("into", 0.0), ("away", math.pi)):
        sim = ClothSim([rectangle(side, side, resolution=res)], cfg)
        out["before"], out[name] = scenes.blow_half_folded(sim, 0, yaw=yaw)
    out["thickness_m"] = float(sim.thickness[0])  # capped at 0.45 x the spacing
    out["gain_into"] = out["into"] - out["before"]
    out["change_away"] = out["away"] - out["before"]
    out["opens"] = bool(out["gain_into"] > scenes.FOLD_OPENS)
    out["away_still"] = bool(abs(out["change_away"]) < scenes.AWAY_CHANGES)
    out["cpu_s"] = time.process_time() - c0
    return out


def _episodes(cfg: CrumpleBenchConfig, variant: str) -> dict:
    """``cfg.episodes`` episodes in the cell with ``variant``'s model (eval's machinery)."""
    import tempfile

    from shared.evaluation.evaluate import run_eval

    with tempfile.TemporaryDirectory(prefix="crumple-episodes-") as tmp:
        ecfg = cfg.eval_config(variant, tmp)
        if ecfg is None:
            return {"skipped": "the cell's config takes only the bending rigidity, the "
                               "resolution and the spacing"}  # fmt: skip
        (row,) = run_eval(ecfg, progress=False)
    eps = row["per_episode"]
    return {
        "method": cfg.method,
        "policy": row["policy"],
        "resolution": ecfg.env.resolution,
        "spacing": ecfg.env.spacing,
        "bending": ecfg.env.bending,
        "seeds": [e["seed"] for e in eps],
        "starts": [e["coverage"][0] for e in eps],
        "finals": [e["final"] for e in eps],
        "final": row["final_coverage"],
        "delta": row["delta_coverage"],
        "coverage_per_step": row["coverage_per_step"],
        "cpu_s_per_episode": row["cpu_s_per_episode"],
        "per_episode": [
            {k: e[k] for k in ("seed", "coverage", "blows", "stopped", "ended", "cpu_s")}
            for e in eps
        ],
    }


def _paired(values: list[float], base: list[float]) -> tuple[float, list[float]]:
    """The mean of ``values - base`` over the same seeds, with its 95 % interval."""
    st = mean_ci95((np.asarray(values) - np.asarray(base)).tolist())
    return st["mean"], st["ci95"]


def run_crumple_bench(cfg: CrumpleBenchConfig, progress=print) -> dict:
    seeds = [SEED0 + k for k in range(cfg.seeds)]
    names = ["as is", *[v for v in cfg.variants if v != "as is"]]
    out: dict[str, dict] = {}
    for name in names:
        progress(f"crumple: {cfg.task}, {name} ({cfg.seeds} starts) ...")
        r = _starts(cfg.task, seeds, VARIANTS[name])
        st = mean_ci95(r["coverage"])
        r["mean"], r["interval"], r["change"] = st["mean"], st["ci95"], VARIANTS[name]
        r["original_metric_mean"] = float(np.mean(r["original_metric"]))
        if cfg.jet:
            progress(f"crumple: {name}: the jet on a half-folded square ...")
            r["jet"] = _jet(cfg.task, VARIANTS[name])
        if cfg.episodes:
            progress(f"crumple: {name}: {cfg.episodes} episodes of {cfg.method} ...")
            r["episodes"] = _episodes(cfg, name)
        out[name] = r
    for r in out.values():  # paired: the same seeds' draws ("as is" against itself: 0 [0, 0])
        r["vs_as_is"], r["vs_as_is_interval"] = _paired(r["coverage"], out["as is"]["coverage"])
        e = r.get("episodes", {})
        if "finals" in e:
            base = out["as is"]["episodes"]["finals"]
            e["final_vs_as_is"], e["final_vs_as_is_interval"] = _paired(e["finals"], base)
    return {
        "task": cfg.task,
        "seeds": [seeds[0], seeds[-1]],
        "paper_start": PAPER_START[cfg.task],
        "variants": out,
    }


def format_report(r: dict) -> str:
    lines = [
        f"crumpled starts, {r['task']}, validation seeds {r['seeds'][0]}-{r['seeds'][1]} "
        f"(the paper's start: {100 * r['paper_start']:.1f} %):"
    ]
    for name, v in r["variants"].items():
        lo, hi = v["interval"]
        dlo, dhi = v["vs_as_is_interval"]
        lines.append(
            f"  {name:24s} {100 * v['mean']:5.1f} % [{100 * lo:5.1f}, {100 * hi:5.1f}]"
            + ("" if name == "as is" else
               f"   vs as is {100 * v['vs_as_is']:+5.1f} [{100 * dlo:+5.1f}, {100 * dhi:+5.1f}]")
            + f"   original metric {100 * v['original_metric_mean']:5.1f} %"
            + f"   {v['cpu_s_per_start']:.1f} CPU-s a start"
            + f", layers {1000 * float(np.mean(v['thickness_m'])):.1f} mm"
        )  # fmt: skip
        if "jet" in v:
            j = v["jet"]
            lines.append(
                f"  {'':24s} the jet ({j['contact']}, layers {1000 * j['thickness_m']:.1f} mm): "
                f"into the fold {100 * j['before']:.1f} -> "
                f"{100 * j['into']:.1f} % ({'opens' if j['opens'] else 'does NOT open'}), aimed "
                f"away {100 * j['change_away']:+.1f} ({'still' if j['away_still'] else 'MOVES'})"
            )
        e = v.get("episodes")
        if e and "skipped" in e:
            lines.append(f"  {'':24s} episodes: skipped ({e['skipped']})")
        elif e:
            f, d = e["final"], e["delta"]
            vs = ("" if name == "as is" else
                  f", final vs as is {100 * e['final_vs_as_is']:+.1f} "
                  f"[{100 * e['final_vs_as_is_interval'][0]:+.1f}, "
                  f"{100 * e['final_vs_as_is_interval'][1]:+.1f}]")  # fmt: skip
            lines.append(
                f"  {'':24s} {len(e['finals'])} episodes of {e['method']} ({e['policy']}): "
                f"start {100 * float(np.mean(e['starts'])):.1f}, final {100 * f['mean']:.1f} "
                f"[{100 * f['ci95'][0]:.1f}, {100 * f['ci95'][1]:.1f}], delta "
                f"{100 * d['mean']:.1f}{vs}, {e['cpu_s_per_episode']:.1f} CPU-s an episode"
            )
    return "\n".join(lines)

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

A looser model crumples tighter but may no longer be opened by the jet (the air was calibrated
with the model as it is). ``--jet`` also runs, for every variant, the physics tests' jet scene
(``scenes.blow_half_folded``: a 0.9 m square folded in half, at the variant's resolution, with
its model changes and the task's contact model), blown into the fold and aimed away: the
coverage before and after each, and whether it passes as the physics tests require (into the
fold gains more than ``FOLD_OPENS``, aimed away changes less than ``AWAY_CHANGES``).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace

import numpy as np

from shared.evaluation.evaluate import mean_ci95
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
}
"""Each suspect: SimConfig fields (bending_rigidity as a factor of the task's own),
``crumple`` arguments, or the asset's resolution."""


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

    def __post_init__(self) -> None:
        check_choice("task", self.task, tuple(PAPER_START))
        check_range("seeds", self.seeds, lo=2, hi=256)
        for v in self.variants:
            check_choice("variants", v, tuple(VARIANTS))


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


def _starts(task: str, seeds: list[int], change: dict[str, dict[str, float]]) -> dict:
    from shared.sim.catalog import named_asset
    from shared.sim.cloth import ClothSim
    from shared.sim.coverage import coverage_from_mask
    from shared.sim.crumple import crumple
    from shared.sim.render import Cameras

    res = _resolution(change)
    assets = [named_asset(task, s, res) for s in seeds]
    cfg = _sim_config(task, change)
    c0 = time.process_time()
    sim = ClothSim(assets, cfg, seeds=seeds)
    reports = crumple(sim, seeds, **change.get("crumple", {}))
    cpu = time.process_time() - c0
    cams = Cameras()
    cell = cams.table_cell**2
    cov = [
        coverage_from_mask(cams.table(sim.positions(c), sim.triangles(c)), cell, a.flat_area)
        for c, a in enumerate(assets)
    ]
    return {
        "coverage": cov,
        "attempts": [r.attempts for r in reports],
        "cpu_s_per_start": cpu / len(seeds),
        "resolution": res,
        "thickness_m": [float(t) for t in sim.thickness],  # capped at 0.45 x each spacing
    }


def _jet(task: str, change: dict[str, dict[str, float]]) -> dict:
    """The jet scene with a variant's model: blown into the fold and aimed away."""
    from shared.sim import scenes
    from shared.sim.assets import rectangle
    from shared.sim.cloth import ClothSim

    cfg, res = _sim_config(task, change), _resolution(change)
    out: dict[str, float | bool | str] = {"contact": cfg.contact}
    c0 = time.process_time()
    for name, yaw in (("into", 0.0), ("away", math.pi)):
        sim = ClothSim([rectangle(0.9, 0.9, resolution=res)], cfg)
        out["before"], out[name] = scenes.blow_half_folded(sim, 0, yaw=yaw)
    out["thickness_m"] = float(sim.thickness[0])  # capped at 0.45 x the spacing
    out["gain_into"] = out["into"] - out["before"]
    out["change_away"] = out["away"] - out["before"]
    out["opens"] = bool(out["gain_into"] > scenes.FOLD_OPENS)
    out["away_still"] = bool(abs(out["change_away"]) < scenes.AWAY_CHANGES)
    out["cpu_s"] = time.process_time() - c0
    return out


def run_crumple_bench(cfg: CrumpleBenchConfig, progress=print) -> dict:
    seeds = [SEED0 + k for k in range(cfg.seeds)]
    names = ["as is", *[v for v in cfg.variants if v != "as is"]]
    out: dict[str, dict] = {}
    for name in names:
        progress(f"crumple: {cfg.task}, {name} ({cfg.seeds} starts) ...")
        r = _starts(cfg.task, seeds, VARIANTS[name])
        st = mean_ci95(r["coverage"])
        r["mean"], r["interval"], r["change"] = st["mean"], st["ci95"], VARIANTS[name]
        if cfg.jet:
            progress(f"crumple: {name}: the jet on a half-folded square ...")
            r["jet"] = _jet(cfg.task, VARIANTS[name])
        out[name] = r
    base = np.asarray(out["as is"]["coverage"])
    for r in out.values():  # paired: the same seeds' draws ("as is" against itself: 0 [0, 0])
        st = mean_ci95((np.asarray(r["coverage"]) - base).tolist())
        r["vs_as_is"], r["vs_as_is_interval"] = st["mean"], st["ci95"]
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
    return "\n".join(lines)

"""``dextairity blow-stats RUN``: do the blow actions a run tried differ in outcome at all?

Usage::

    stats = blow_stats(read_blow_steps(Path("runs/blow2")))
    stats["per_blow"][0]["r2_action"]       # what the action adds to explaining blow 1's gain

The learned blow can only beat the fixed one if the blow it chooses changes what follows. From
every blow step a run stored (its step view: the action (p_x, r_z) in [-1, 1]^2, the coverage
before and after, explored or greedy), per blow index (1-4): the mean and spread of the
coverage gain, how much of the gain's variance the coverage before explains (R^2, a line),
how much more a quadratic in the action adds (``r2_action``: R^2 of [coverage before, p_x,
r_z, p_x^2, r_z^2, p_x r_z] minus that of coverage before alone), the gain binned by p_x and
by r_z (quarters of [-1, 1]), and the best bin's gain over the whole mean. A state-blind
measure: the network sees the image, so a small ``r2_action`` bounds what aiming by action
alone can gain, not what aiming by what the camera sees can.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

BINS = np.linspace(-1.0, 1.0, 5)


STEP_COLUMNS = ("blow", "px", "rz", "coverage_before", "coverage_after", "greedy")
"""The columns of ``read_blow_steps``' rows."""
ID_COLUMNS = ("source", "episode", "seed", "step")
"""What names each row's blow step: the episode's source folder and file, its cloth seed, and
the step's index in the episode."""


def read_blow_table(run_dir: Path) -> tuple[np.ndarray, list[tuple[str, str, int, int]]]:
    """``read_blow_steps``' rows and, for each, the blow step it came from (ID_COLUMNS)."""
    from shared.recording.episodes import read_episode

    rows, ids = [], []
    for p in sorted(run_dir.glob("episodes/*/*.mcap")):
        try:
            ep = read_episode(p)
        except Exception:
            continue
        seed = int(ep["end"].seed) if ep["end"] is not None else -1
        for v in ep["views"]:
            if v.kind == "blow" and len(v.blow_action) >= 2:
                rows.append((v.blow, v.blow_action[0], v.blow_action[1], v.coverage_before,
                             v.coverage_after, float(v.policy == "learned")))  # fmt: skip
                ids.append((p.parent.name, p.stem, seed, int(v.index)))
    return np.asarray(rows, np.float64).reshape(-1, len(STEP_COLUMNS)), ids


def read_blow_steps(run_dir: Path) -> np.ndarray:
    """(N, 6): blow index (0-based), p_x, r_z, coverage before, coverage after, greedy (1/0),
    one row per blow step with a view in the run's episode files."""
    return read_blow_table(run_dir)[0]


def _r2(X: np.ndarray, y: np.ndarray) -> float:
    coef, *_ = np.linalg.lstsq(X, y, rcond=None)
    tot = float(((y - y.mean()) ** 2).sum())
    return 0.0 if tot == 0 else 1.0 - float(((y - X @ coef) ** 2).sum()) / tot


def blow_stats(steps: np.ndarray) -> dict[str, object]:
    """The statistics of ``steps`` (read_blow_steps' rows); see the module docstring."""
    out: dict[str, object] = {
        "blow_steps": len(steps),
        "greedy": int(steps[:, 5].sum()) if len(steps) else 0,
        "per_blow": [],
    }
    for b in range(int(steps[:, 0].max()) + 1 if len(steps) else 0):
        s = steps[steps[:, 0] == b]
        if len(s) < 8:
            continue
        gain = s[:, 4] - s[:, 3]
        px, rz, before = s[:, 1], s[:, 2], s[:, 3]
        one = np.ones_like(px)
        r2_before = _r2(np.stack([one, before], 1), gain)
        r2_all = _r2(np.stack([one, before, px, rz, px**2, rz**2, px * rz], 1), gain)
        binned = {}
        for name, col in (("p_x", px), ("r_z", rz)):
            idx = np.clip(np.digitize(col, BINS[1:-1]), 0, len(BINS) - 2)
            binned[name] = [
                {"lo": float(BINS[i]), "hi": float(BINS[i + 1]), "n": int((idx == i).sum()),
                 "gain": float(gain[idx == i].mean()) if (idx == i).any() else float("nan")}
                for i in range(len(BINS) - 1)
            ]  # fmt: skip
        best = max(x["gain"] for v in binned.values() for x in v if x["n"] >= 5)
        out["per_blow"].append(
            {  # type: ignore[union-attr]
                "blow": b + 1,
                "n": len(s),
                "gain_mean": float(gain.mean()),
                "gain_sd": float(gain.std(ddof=1)),
                "r2_before": r2_before,
                "r2_action": max(0.0, r2_all - r2_before),
                "binned": binned,
                "best_bin_over_mean": float(best - gain.mean()),
            }
        )
    return out


def format_stats(st: dict) -> str:
    lines = [f"{st['blow_steps']} blow steps ({st['greedy']} greedy)"]
    for b in st["per_blow"]:
        lines.append(
            f"blow {b['blow']}: gain {100 * b['gain_mean']:+.1f} points "
            f"(sd {100 * b['gain_sd']:.1f}, n {b['n']}); R^2 from the coverage before "
            f"{b['r2_before']:.2f}, the action adds "
            f"{b['r2_action']:.2f}; the best quarter of p_x or r_z gains "
            f"{100 * b['best_bin_over_mean']:+.1f} over the mean"
        )
        for name, bins in b["binned"].items():
            lines.append(
                f"    by {name}: "
                + "  ".join(
                    f"[{x['lo']:+.1f},{x['hi']:+.1f}] {100 * x['gain']:+.1f} (n {x['n']})"
                    for x in bins
                )
            )
    return "\n".join(lines)

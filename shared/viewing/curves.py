"""``dextairity curves RUN``: a run's training curves as a PNG, from what the run persisted.

Usage::

    summary = write_curves(find_run("grasp4"))      # writes runs/grasp4/curves.png

Every stored episode's final coverage (the EpisodeEnd of ``episodes/SOURCE/N.mcap``, in the
order the learner stored them) with its running mean, and each network's loss at that point
(the learner's ``learner/metrics-*.mcap``, or a ``train --in-process`` run's
``metrics.jsonl``); a bag run's share opened and its held-out loss. The per-episode data
goes beside the PNG as JSON (``curves.json``). Reads no images, so a run of thousands of
episodes takes seconds. A file a crash cut short is skipped and named.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from shared.recording.episodes import read_episode_end
from shared.validation import ConfigError
from shared.viewing.view import episode_files, run_metrics, training_order

WINDOW = 64
"""Episodes at each end of the run whose mean final coverage the summary reports."""
LOSS_WINDOW = 16
"""Points of each loss curve in its running mean."""


def plot_curves(lines: list[dict], path: Path, title: str) -> None:
    """Final coverage per episode (and its running mean) and each network's loss."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    gains = [ln for ln in lines if ln.get("gains")]
    bag = "open" in lines[0]  # a bag cell's run: success, not coverage
    panels = 3 if gains and not bag else 2
    fig, axes = plt.subplots(1, panels, figsize=(5 * panels, 3.8), dpi=110)
    a, b = axes[0], axes[1]
    ep = np.array([ln["episode"] for ln in lines])
    final = np.array([ln["open"] if bag else ln["final"] for ln in lines], np.float64)
    if bag:
        area = np.minimum([ln["final"] for ln in lines], 1.0)
        a.plot(ep, 100 * area, ".", alpha=0.3, label="normalised area")
    else:
        a.plot(ep, 100 * final, ".", alpha=0.4, label="final coverage")
    if len(final) >= 2:
        w = min(25 if bag else 16, len(final))
        run_mean = np.convolve(final, np.ones(w) / w, mode="valid")
        a.plot(ep[w - 1 :], 100 * run_mean, "-", label=f"{'opened, ' if bag else ''}mean of {w}")
    a.set_xlabel("episode")
    a.set_ylabel("opened / normalised area (%)" if bag else "coverage (%)")
    a.set_ylim(0, 105)
    a.grid(alpha=0.3)
    a.legend()
    if bag:
        pts = [(ln["episode"], v) for ln in lines for v in ln.get("val_loss", {}).values()]
        if pts:
            x, y = (np.asarray(v) for v in zip(*pts, strict=True))
            b.semilogy(x, y, "k.", ms=3, label="validation loss (held out)")
        gains = []
    names = sorted({n for ln in lines for n in ln["loss"]})
    for n in names:
        pts = [(ln["episode"], ln["loss"][n]) for ln in lines if n in ln["loss"]]
        if pts:
            x, y = (np.asarray(v) for v in zip(*pts, strict=True))
            if len(y) >= 2 * LOSS_WINDOW:  # one batch's loss is noisy: its running mean too
                (raw,) = b.semilogy(x, y, alpha=0.25)
                mean = np.convolve(y, np.ones(LOSS_WINDOW) / LOSS_WINDOW, mode="valid")
                b.semilogy(x[LOSS_WINDOW - 1 :], mean, color=raw.get_color(), label=f"{n} loss")
            else:
                b.semilogy(x, y, label=f"{n} loss")
    b.set_xlabel("episode")
    b.set_ylabel("binary cross-entropy" if bag else "MSE")
    b.grid(alpha=0.3)
    if names:
        b.legend()
    if gains:
        g = axes[2]
        ge = np.array([ln["episode"] for ln in gains])
        per = np.array([np.mean(ln["gains"], axis=0) for ln in gains])  # (E, blows)
        w = min(32, len(per))
        c = np.cumsum(np.vstack([np.zeros((1, per.shape[1])), per]), axis=0)
        n = np.arange(1, len(per) + 1)
        lo = np.maximum(0, n - w)  # a trailing mean of up to w episodes, from the first on
        running = (c[n] - c[lo]) / (n - lo)[:, None]
        for k in range(per.shape[1]):
            g.plot(ge, 100 * running[:, k], label=f"blow {k + 1}")
        g.axhline(0.0, color="grey", lw=0.8)
        g.set_xlabel("episode")
        g.set_ylabel(f"coverage gain (points, mean of last {w})")
        g.set_title("gain per blow step", fontsize=10)
        g.grid(alpha=0.3)
        g.legend(fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def blow_gains(end) -> list[list[float]]:
    """Per grasp of an episode, each blow step's coverage gain (from its EpisodeEnd: the held
    coverage after each grasp and the coverage after each blow); [] without them."""
    held, blows = list(end.held_coverage), list(end.blow_coverage)
    if not held or len(blows) % len(held):
        return []
    n = len(blows) // len(held)
    out = []
    for i, h in enumerate(held):
        bs = blows[i * n : (i + 1) * n]
        out.append([b - a for a, b in zip([h, *bs[:-1]], bs, strict=True)])
    return out


def training_lines(run_dir: Path) -> tuple[list[dict], list[str], str]:
    """(one line per stored episode: ``episode`` (its rank), ``source``, ``start``, ``final``
    and ``loss`` (each network's latest loss by then); the files skipped, with why; a title)."""
    ends, skipped = [], []
    for src, e, path in episode_files(run_dir):
        try:
            meta, end = read_episode_end(path)
        except Exception as err:  # a file cut by a crash: say so, go on
            skipped.append(f"{path}: {err} (try `dextairity mcap recover {path}`)")
            continue
        if end is None or not end.coverage:
            skipped.append(f"{path}: no episode end")
            continue
        ends.append((*training_order(meta, end), src, e, end))
    ends.sort(key=lambda x: x[:4])
    service, in_process = run_metrics(run_dir)
    metrics = service or in_process
    from shared.envs.config import BAG_TASKS

    lines, j = [], -1
    for k, (_stored, _t, src, _e, end) in enumerate(ends):
        while j + 1 < len(metrics) and metrics[j + 1].episodes <= k + 1:
            j += 1
        lines.append(
            {
                "episode": k,
                "source": src,
                "start": float(end.coverage[0]),
                "final": float(end.coverage[-1]),
                "loss": dict(metrics[j].losses) if j >= 0 else {},
                "gains": blow_gains(end),
            }
        )
        if end.task in BAG_TASKS:  # coverage is the side area over the open threshold
            lines[-1]["open"] = bool(end.coverage[-1] >= 1.0)
            lines[-1]["blows"] = len(end.blow_coverage)
            if j >= 0 and hasattr(metrics[j], "val_losses"):
                lines[-1]["val_loss"] = dict(metrics[j].val_losses)
    title = f"{run_dir.name}: {len(lines)} episodes"
    if ends:
        title += f" of {ends[0][4].method} on {ends[0][4].task}"
    return lines, skipped, title


def write_curves(run_dir: Path, out: str | Path | None = None) -> dict[str, object]:
    """Plot ``run_dir``'s training curves to ``out`` (default RUN/curves.png); the summary."""
    lines, skipped, title = training_lines(run_dir)
    if not lines:
        raise ConfigError(
            f"run {str(run_dir)!r} has no finished episode to plot (episodes/SOURCE/N.mcap"
            + (f"; skipped {len(skipped)}: {skipped[0]}" if skipped else "")
            + ")"
        )
    path = Path(out) if out is not None else run_dir / "curves.png"
    path.parent.mkdir(parents=True, exist_ok=True)
    plot_curves(lines, path, title)
    from shared.provenance import provenance

    # What the figure shows, per episode, beside it (to check it and draw it again).
    keep = [{k: v for k, v in ln.items() if k != "gains"} for ln in lines]
    path.with_suffix(".json").write_text(
        json.dumps(
            {"run": str(run_dir), "title": title, "per_episode": keep, **provenance()},
            separators=(",", ":"),
        )
    )
    final = np.array([ln["final"] for ln in lines])
    w = min(WINDOW, max(1, len(final) // 2))
    out = {
        "run": str(run_dir),
        "episodes": len(lines),
        "window": w,
        "first_final_mean": float(final[:w].mean()),
        "last_final_mean": float(final[-w:].mean()),
        "skipped": skipped,
        "out": str(path),
        "data": str(path.with_suffix(".json")),
    }
    if "open" in lines[0]:  # a bag run: the share that opened at each end
        opened = np.array([ln["open"] for ln in lines], np.float64)
        out |= {"first_opened": float(opened[:w].mean()), "last_opened": float(opened[-w:].mean())}
    return out


COMPARE_WINDOW = 32
"""Episodes in each run's running mean on the comparison plot."""


def compare_curves(run_dirs: list[Path], out: str | Path) -> dict[str, object]:
    """Several runs' training curves on one episodes axis (the running mean of the final and
    of the delta coverage of each), to ``out`` (PNG), and beside it ``out`` with .json: every
    run's per-episode start and final coverage, its method and task, and the code's commit
    (what the figure shows, so it can be checked and redrawn). The summary."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from shared.provenance import provenance

    runs = []
    for d in run_dirs:
        lines, skipped, _title = training_lines(d)
        if not lines:
            raise ConfigError(f"run {str(d)!r} has no finished episode to plot")
        meta = read_episode_end(episode_files(d)[0][2])[1]
        runs.append({"run": d.name, "method": meta.method, "task": meta.task,
                     "skipped": skipped,
                     "per_episode": [{"episode": ln["episode"], "source": ln["source"],
                                      "start": ln["start"], "final": ln["final"]}
                                     for ln in lines]})  # fmt: skip
    fig, axes = plt.subplots(1, 2, figsize=(11, 4), dpi=110)
    for r in runs:
        start = np.array([e["start"] for e in r["per_episode"]])
        final = np.array([e["final"] for e in r["per_episode"]])
        label = f"{r['run']} ({r['method']}, {len(final)} episodes)"
        n = np.arange(1, len(final) + 1)
        lo = np.maximum(0, n - COMPARE_WINDOW)  # a trailing mean of up to the window, from 1
        for ax, y in ((axes[0], final), (axes[1], final - start)):
            c = np.concatenate([[0.0], np.cumsum(y)])
            ax.plot(n - 1, 100 * (c[n] - c[lo]) / (n - lo), label=label)
        r["first_final_mean"] = float(final[: min(WINDOW, len(final))].mean())
        r["last_final_mean"] = float(final[-min(WINDOW, len(final)) :].mean())
    for ax, what in ((axes[0], "final coverage"), (axes[1], "delta coverage")):
        ax.set_xlabel("training episode")
        ax.set_ylabel(f"{what} (%, mean of {COMPARE_WINDOW})")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle(f"training on {runs[0]['task']} (exploring episodes, as stored)")
    fig.tight_layout()
    path = Path(out)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    data = {"runs": runs, "window": COMPARE_WINDOW, **provenance()}
    path.with_suffix(".json").write_text(json.dumps(data, separators=(",", ":")))
    return {"out": str(path), "runs": [{k: r[k] for k in ("run", "method", "first_final_mean",
                                                          "last_final_mean")} | {
        "episodes": len(r["per_episode"])} for r in runs]}  # fmt: skip

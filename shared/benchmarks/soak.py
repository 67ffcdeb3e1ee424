"""``dextairity bench soak``: a real run (``dextairity launch``: a learner and actors over
Zenoh) kept going for many minutes while every process's memory, open files and threads and
every actor's outbox are sampled; says whether they stay flat.

Usage::

    report = run_soak_bench(SoakBenchConfig(minutes=30, actors=2))
    report["processes"]["learner"]["rss_mb_per_h"], report["flat"]

Every ``sample_s`` seconds: the resident memory (VmRSS), open file descriptors and threads of
the learner and of each actor (found by their command lines under the run's folder), each
actor's outbox (episodes pending, MB) and the episodes stored. The verdict looks at the second
half of the run (the first fills the replay up to ``capacity`` and warms the caches): the
least-squares slope of each process's memory (MB per hour) and the growth of its open files,
judged only when every replay was full by then (their arrays' pages are committed as they
fill: a replay still filling looks like a leak); ``flat`` when every memory slope is under
``max_rss_mb_per_h``, no process gained more than ``max_fd_growth`` descriptors and the
outboxes stayed under ``max_pending``. With ``plot``, a PNG of the series.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

from tqdm import tqdm

from shared.options import opt
from shared.validation import check_range


@dataclass(frozen=True)
class SoakBenchConfig:
    minutes: float = opt(30.0)
    """How long the run goes on."""
    actors: int = opt(2)
    """Actor processes."""
    sample_s: float = opt(15.0)
    """Seconds between samples."""
    resolution: int = opt(24)
    """The cloth's particles per side (small: many episodes, many messages)."""
    max_steps: int = opt(2)
    """Interaction steps per episode."""
    capacity: int = opt(256)
    """Each replay's capacity: it fills early (the grasp replay's 256 x 256 images are 196 kB
    an entry, committed as they are written), so a growing memory afterwards is a leak; the
    verdict needs them full by half time."""
    max_rss_mb_per_h: float = opt(50.0)
    """The verdict's bound on any process's memory growth over the second half, MB per hour
    (a falling memory is no leak: a 30-minute soak's learner read -194 MB/h, its checkpoint
    spikes ebbing)."""
    max_fd_growth: int = opt(4)
    """The verdict's bound on any process's gain of open files over the second half."""
    max_pending: int = opt(16)
    """The verdict's bound on any outbox's pending episodes at any sample."""
    plot: str | None = opt(None, metavar="FILE.png")
    """Also draw the series."""

    def __post_init__(self) -> None:
        check_range("minutes", self.minutes, lo=0.5)
        check_range("actors", self.actors, lo=1, hi=64)
        check_range("sample_s", self.sample_s, lo=1.0)
        check_range("resolution", self.resolution, lo=8, hi=80)
        check_range("max_steps", self.max_steps, lo=1)
        check_range("capacity", self.capacity, lo=64)


def _procs(root: Path) -> dict[str, int]:
    """The learner's and actors' pids, by their names (``learner``, ``actor-K``)."""
    out: dict[str, int] = {}
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            argv = [a.decode() for a in (d / "cmdline").read_bytes().split(b"\0") if a]
        except OSError:
            continue
        if str(root) not in argv:
            continue
        if "services.learner" in argv:
            out["learner"] = int(d.name)
        elif "services.actor" in argv and "--id" in argv:
            out[argv[argv.index("--id") + 1]] = int(d.name)
    return out


def _replay_sizes(log: Path) -> dict[str, int]:
    """The replays' sizes in the learner's last progress line."""
    import json

    try:
        lines = [x for x in log.read_text().splitlines() if x.startswith("progress ")]
        return dict(json.loads(lines[-1][len("progress ") :])["replay_sizes"]) if lines else {}
    except (OSError, ValueError, KeyError):
        return {}


def _status(pid: int) -> dict[str, float] | None:
    try:
        fields = dict(
            line.split(":", 1) for line in Path(f"/proc/{pid}/status").read_text().splitlines()
        )
        fds = len(os.listdir(f"/proc/{pid}/fd"))
    except (OSError, ValueError):
        return None
    return {
        "rss_mb": int(fields["VmRSS"].split()[0]) / 1024.0,
        "fds": float(fds),
        "threads": float(fields["Threads"]),
    }


def _slope(ts: list[float], ys: list[float]) -> float:
    """Least-squares slope dy/dt (per second); 0 for fewer than 2 points."""
    n = len(ts)
    if n < 2:
        return 0.0
    mt, my = sum(ts) / n, sum(ys) / n
    var = sum((t - mt) ** 2 for t in ts)
    return sum((t - mt) * (y - my) for t, y in zip(ts, ys, strict=True)) / var if var else 0.0


def run_soak_bench(cfg: SoakBenchConfig | None = None, progress: bool = True) -> dict:
    from shared.transport.outbox import Outbox

    cfg = cfg or SoakBenchConfig()
    samples: list[dict] = []
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        cmd = [
            sys.executable, "-m", "services.cli", "launch", "--actors", str(cfg.actors),
            "--task", "normal-rect", "--method", "dextairity", "--run", "soak",
            "--runs-root", str(root), "--resolution", str(cfg.resolution), "--max-steps",
            str(cfg.max_steps), "--capacity", str(cfg.capacity), "--quiet",
        ]  # fmt: skip
        launch = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                                  text=True)  # fmt: skip
        t0 = time.time()
        end = t0 + 60.0 * cfg.minutes
        bar = tqdm(total=int(60 * cfg.minutes), desc="bench soak", unit="s", disable=not progress)
        try:
            while time.time() < end:
                if launch.poll() is not None:
                    raise RuntimeError(
                        f"launch exited (code {launch.returncode}) after "
                        f"{time.time() - t0:.0f} s: {launch.stderr.read()[-2000:]}"
                    )
                s: dict = {"t": time.time() - t0, "procs": {}, "outbox": {}}
                for name, pid in sorted(_procs(root).items()):
                    st = _status(pid)
                    if st is not None:
                        s["procs"][name] = st | {"pid": pid}
                for d in sorted((root / "soak" / "actors").glob("*")):
                    box = Outbox(d)
                    s["outbox"][d.name] = {"pending": box.pending(),
                                           "mb": box.size_bytes() / 1e6}  # fmt: skip
                s["stored"] = len(list((root / "soak" / "episodes").glob("*/*.mcap")))
                s["replay"] = _replay_sizes(root / "soak" / "logs" / "learner.log")
                samples.append(s)
                bar.n = int(min(s["t"], 60 * cfg.minutes))
                bar.set_postfix_str(
                    f"stored={s['stored']} "
                    + " ".join(f"{k}={v['rss_mb']:.0f}MB" for k, v in s["procs"].items())
                )
                bar.refresh()
                time.sleep(max(0.0, min(cfg.sample_s, end - time.time())))
        finally:
            bar.close()
            if launch.poll() is None:
                launch.send_signal(signal.SIGTERM)
                try:
                    launch.wait(180)
                except subprocess.TimeoutExpired:
                    launch.kill()
    report = summarise(cfg, samples)
    report["launch_exit"] = launch.returncode
    if cfg.plot:
        plot(samples, cfg.plot)
        report["plot"] = cfg.plot
    return report


def summarise(cfg: SoakBenchConfig, samples: list[dict]) -> dict:
    """The verdict over the second half of ``samples`` (see the module docstring)."""
    half = samples[len(samples) // 2 :]
    names = sorted({n for s in samples for n in s["procs"]})
    procs = {}
    for n in names:
        series = [(s["t"], s["procs"][n]) for s in half if n in s["procs"]]
        every = [s["procs"][n] for s in samples if n in s["procs"]]
        ts = [t for t, _ in series]
        pids = {s["procs"][n]["pid"] for s in samples if n in s["procs"]}
        procs[n] = {
            "rss_mb_first": every[0]["rss_mb"] if every else 0.0,
            "rss_mb_last": every[-1]["rss_mb"] if every else 0.0,
            "rss_mb_max": max((x["rss_mb"] for x in every), default=0.0),
            "rss_mb_per_h": 3600.0 * _slope(ts, [x["rss_mb"] for _, x in series]),
            "fds_first": every[0]["fds"] if every else 0.0,
            "fds_last": every[-1]["fds"] if every else 0.0,
            "fd_growth": (series[-1][1]["fds"] - series[0][1]["fds"]) if series else 0.0,
            "threads_last": every[-1]["threads"] if every else 0.0,
            "restarts": len(pids) - 1,
        }
    full = [s["t"] for s in samples
            if s.get("replay") and min(s["replay"].values()) >= cfg.capacity]  # fmt: skip
    full_at = full[0] if full else None
    judged = full_at is not None and bool(half) and full_at <= half[0]["t"]
    pending = max((o["pending"] for s in samples for o in s["outbox"].values()), default=0)
    outbox_mb = max((o["mb"] for s in samples for o in s["outbox"].values()), default=0.0)
    flat = judged and (
        all(p["rss_mb_per_h"] <= cfg.max_rss_mb_per_h for p in procs.values())
        and all(p["fd_growth"] <= cfg.max_fd_growth for p in procs.values())
        and pending <= cfg.max_pending
    )
    return {
        "minutes": samples[-1]["t"] / 60.0 if samples else 0.0,
        "samples": len(samples),
        "actors": cfg.actors,
        "capacity": cfg.capacity,
        "episodes_stored": samples[-1]["stored"] if samples else 0,
        "processes": procs,
        "outbox_pending_max": pending,
        "outbox_mb_max": outbox_mb,
        "bounds": {
            "rss_mb_per_h": cfg.max_rss_mb_per_h,
            "fd_growth": cfg.max_fd_growth,
            "pending": cfg.max_pending,
        },
        "replays_full_at_min": None if full_at is None else full_at / 60.0,
        "judged": judged,
        "flat": flat,
        "series": samples,
    }


def plot(samples: list[dict], path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = sorted({n for s in samples for n in s["procs"]})
    fig, axes = plt.subplots(1, 3, figsize=(15, 4))
    for n in names:
        pts = [(s["t"] / 60, s["procs"][n]) for s in samples if n in s["procs"]]
        axes[0].plot([t for t, _ in pts], [p["rss_mb"] for _, p in pts], label=n)
        axes[1].plot([t for t, _ in pts], [p["fds"] for _, p in pts], label=n)
    for a in sorted({a for s in samples for a in s["outbox"]}):
        pending = [s["outbox"].get(a, {}).get("pending", 0) for s in samples]
        axes[2].plot([s["t"] / 60 for s in samples], pending, label=a)
    for ax, title in zip(axes, ("resident memory, MB", "open files", "outbox, episodes pending"),
                         strict=True):  # fmt: skip
        ax.set_title(title)
        ax.set_xlabel("minutes")
        ax.legend(fontsize=8)
        ax.grid(alpha=0.3)
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)


def format_report(r: dict) -> str:
    lines = [
        f"soak: {r['minutes']:.1f} min, {r['actors']} actors, replay capacity {r['capacity']}, "
        f"{r['episodes_stored']} episodes stored, {r['samples']} samples",
        f"{'process':<10} {'RSS first':>10} {'last':>8} {'max':>8} {'MB/h (2nd half)':>16} "
        f"{'fds':>9} {'fd growth':>10} {'threads':>8} {'restarts':>9}",
    ]
    for n, p in r["processes"].items():
        lines.append(
            f"{n:<10} {p['rss_mb_first']:>10.0f} {p['rss_mb_last']:>8.0f} "
            f"{p['rss_mb_max']:>8.0f} {p['rss_mb_per_h']:>+16.1f} "
            f"{p['fds_first']:>4.0f}->{p['fds_last']:<4.0f} {p['fd_growth']:>+10.0f} "
            f"{p['threads_last']:>8.0f} {p['restarts']:>9d}"
        )
    lines.append(
        f"outboxes: at most {r['outbox_pending_max']} episodes pending "
        f"({r['outbox_mb_max']:.1f} MB)"
    )
    full = r["replays_full_at_min"]
    lines.append(
        f"replays full (capacity {r['capacity']}) from minute {full:.1f}"
        if full is not None
        else f"replays never full (capacity {r['capacity']})"
    )
    if not r["judged"]:
        lines.append(
            "verdict: NOT JUDGED: the replays were still filling in the second half "
            "(their memory grows until full); lower --capacity or run longer"
        )
    else:
        lines.append(f"verdict: {'flat' if r['flat'] else 'NOT flat'} (bounds {r['bounds']})")
    return "\n".join(lines)

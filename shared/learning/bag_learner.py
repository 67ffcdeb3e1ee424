"""``dextairity bag train``: the bag network trained on simulated bag episodes, in-process.

Usage::

    state = train_bag(BagTrainConfig(run="bag1", episodes=300))     # runs/bag1/bag/
    net = load_bag_net("runs/bag1")                                  # for bag eval

Each episode hangs a training-split bag (``shared.seeds.training_seed(slot, episode)``) and
runs the closed-loop policy: before each of up to four blows, eps-greedy over 64 candidate
poses scored by the network on the top camera's depth; every blow is a sample (depth, pose,
open after it). The network (``shared.policies.bag.bag_net``) is trained with binary
cross-entropy on minibatches from the replay, ``updates_per_episode`` after each episode once
``min_replay`` samples are in. eps falls linearly from ``eps_start`` to ``eps_end`` over
``eps_episodes``.

The run folder's ``bag/`` holds a checkpoint (``nets.safetensors``, ``optim.safetensors``,
``replay.safetensors``, ``state.json`` with the config, the counters, the code's commit and the
files' SHA-256), written every ``checkpoint_every`` episodes and at the end, atomically (a new
folder renamed over the old), ``bag_metrics.jsonl`` beside it (one line per episode: seed,
eps, blows, open, loss) and ``bag_curve.png`` (the training curve, redrawn at each
checkpoint). ``--resume`` continues a run from its checkpoint to ``episodes`` in total.
"""

from __future__ import annotations

import json
import shutil
import signal
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import safetensors.numpy
import safetensors.torch
import torch
import torch.nn.functional as F
from tqdm import tqdm

from shared.envs.bag import MAX_BLOWS, BagEnv, run_bag_episode
from shared.envs.config import BAG_TASKS
from shared.learning.learner import (
    BAG_FORMAT,
    Learner,
    _narrowed,
    _sha256,
    read_tensors,
    replace_folder,
    write_tensors,
)
from shared.learning.learner import FORMAT as LEARNER_FORMAT
from shared.options import opt
from shared.policies.bag import BAG_IMAGE, BAG_WIDTH, BagPolicy, bag_net
from shared.provenance import commit
from shared.runs import DEFAULT_ROOT, resolve_run
from shared.seeds import training_seed
from shared.validation import ConfigError, check_range

FORMAT = BAG_FORMAT
FILES = ("nets.safetensors", "optim.safetensors", "replay.safetensors", "state.json")


@dataclass(frozen=True)
class BagTrainConfig:
    run: str = opt("bag")
    """The run (an id under --runs-root, or a folder): its bag/ holds the checkpoint."""
    runs_root: str = opt(DEFAULT_ROOT)
    bag: str = opt("bag-train", choices=BAG_TASKS, flag="--task", aliases=("--bag",))
    """The bag trained on (the paper: its training bag only)."""
    episodes: int = opt(300)
    """Episodes in total (a resumed run goes on to this many)."""
    slot: int = opt(0)
    """The training slot whose seeds hang the bags (shared.seeds)."""
    eps_start: float = opt(1.0)
    eps_end: float = opt(0.1)
    eps_episodes: int = opt(200)
    """Episodes over which eps falls from eps_start to eps_end."""
    lr: float = opt(3e-4)
    batch: int = opt(32)
    updates_per_episode: int = opt(8)
    min_replay: int = opt(32)
    """Samples in the replay before the first update."""
    capacity: int = opt(20_000)
    """Replay samples kept (oldest dropped)."""
    width: int = opt(16)
    """The network's first convolution's channels."""
    checkpoint_every: int = opt(10)
    max_blows: int = opt(MAX_BLOWS)
    """Blows per episode at most (the paper: 4)."""
    seed: int = opt(0)
    """Seeds the network's initialisation, the exploration and the minibatches."""
    threads: int = opt(1)
    """Threads for the simulator and torch (1: one core; more spin more than they gain on a
    single bag: measured at 1.94 cores busy for the same episodes)."""
    resume: bool = opt(False)
    """Continue the run from its checkpoint (the same config but for ``episodes``)."""
    init: str | None = opt(None, metavar="EXPORT")
    """Start a new run from a `dextairity bag export` folder (e.g. weights/bag-train): its
    network, optimiser and episode count, a fresh replay."""

    def __post_init__(self) -> None:
        check_range("episodes", self.episodes, lo=1, hi=10_000_000)
        for name in ("eps_start", "eps_end"):
            check_range(name, getattr(self, name), lo=0.0, hi=1.0)
        check_range("eps_episodes", self.eps_episodes, lo=1)
        check_range("lr", self.lr, lo=0.0, lo_open=True, hi=1.0)
        check_range("batch", self.batch, lo=1, hi=4096)
        check_range("updates_per_episode", self.updates_per_episode, lo=0, hi=10_000)
        check_range("min_replay", self.min_replay, lo=1)
        check_range("capacity", self.capacity, lo=1)
        check_range("width", self.width, lo=4, hi=128)
        check_range("checkpoint_every", self.checkpoint_every, lo=1)
        check_range("max_blows", self.max_blows, lo=1, hi=MAX_BLOWS)
        check_range("threads", self.threads, lo=1, hi=256)

    def eps(self, episode: int) -> float:
        f = min(1.0, episode / self.eps_episodes)
        return self.eps_start + f * (self.eps_end - self.eps_start)


class BagLearner:
    """The network, its optimiser and the replay."""

    def __init__(self, cfg: BagTrainConfig) -> None:
        self.cfg = cfg
        torch.manual_seed(cfg.seed)
        self.net = bag_net(cfg.width)
        self.opt = torch.optim.Adam(self.net.parameters(), lr=cfg.lr)
        n = cfg.capacity
        self.obs = np.zeros((n, BAG_IMAGE, BAG_IMAGE), np.float16)
        self.act = np.zeros((n, 3), np.float32)
        self.label = np.zeros(n, np.float32)
        self.added = 0
        self.episodes = 0
        self.updates = 0
        self.last_loss = float("nan")
        self.gen = torch.Generator().manual_seed(cfg.seed)

    @property
    def size(self) -> int:
        return min(self.added, self.cfg.capacity)

    def add(self, h: np.ndarray, a: np.ndarray, opened: float) -> None:
        """One blow: the heights the policy saw, its normalised action, 1.0 if it opened."""
        k = self.added % self.cfg.capacity
        self.obs[k] = h
        self.act[k] = a
        self.label[k] = float(opened)
        self.added += 1

    def update(self) -> float:
        idx = torch.randint(self.size, (min(self.cfg.batch, self.size),), generator=self.gen)
        i = idx.numpy()
        x = torch.from_numpy(self.obs[i].astype(np.float32))[:, None]
        logits = self.net(x, torch.from_numpy(self.act[i]))
        loss = F.binary_cross_entropy_with_logits(logits, torch.from_numpy(self.label[i]))
        self.opt.zero_grad()
        loss.backward()
        self.opt.step()
        self.updates += 1
        self.last_loss = float(loss.detach())
        return self.last_loss

    # ------------------------------------------------------------------ checkpoints
    def save(self, folder: Path) -> Path:
        tmp = folder.with_name(folder.name + ".new")
        shutil.rmtree(tmp, ignore_errors=True)
        tmp.mkdir(parents=True)
        safetensors.torch.save_file(
            {k: v.contiguous() for k, v in self.net.state_dict().items()},
            str(tmp / "nets.safetensors"),
        )
        optim = {}
        for i, st in self.opt.state_dict()["state"].items():
            for k, v in st.items():
                optim[f"{i}.{k}"] = v.contiguous() if torch.is_tensor(v) else torch.tensor(v)
        safetensors.torch.save_file(optim, str(tmp / "optim.safetensors"))
        n = self.size
        safetensors.numpy.save_file(
            {"obs": self.obs[:n], "act": self.act[:n], "label": self.label[:n]},
            str(tmp / "replay.safetensors"),
        )
        state = {
            "format": FORMAT,
            "task": self.cfg.bag,
            "config": asdict(self.cfg),
            "episodes": self.episodes,
            "updates": self.updates,
            "added": self.added,
            "last_loss": self.last_loss,
            "generator": self.gen.get_state().tolist(),
            "commit": commit(),
            "sha256": {f: _sha256(tmp / f) for f in FILES[:3]},
            "saved": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        }
        (tmp / "state.json").write_text(json.dumps(state, indent=1))
        return replace_folder(tmp, folder, FILES)

    def load(self, folder: Path) -> dict[str, Any]:
        state = read_bag_state(folder)
        self.net.load_state_dict(_float32(read_tensors(folder, "nets")))
        optim = _float32(read_tensors(folder, "optim"))
        sd = self.opt.state_dict()
        for key, v in optim.items():
            i, k = key.split(".", 1)
            sd["state"].setdefault(int(i), {})[k] = v
        self.opt.load_state_dict(sd)
        self.episodes, self.updates = state["episodes"], state["updates"]
        self.last_loss = state["last_loss"]
        self.gen.set_state(torch.tensor(state["generator"], dtype=torch.uint8))
        if not (folder / "replay.safetensors").is_file():  # an export: a fresh replay
            return state
        rep = safetensors.numpy.load_file(str(folder / "replay.safetensors"))
        n = len(rep["label"])
        keep = min(n, self.cfg.capacity)
        self.obs[:keep], self.act[:keep] = rep["obs"][-keep:], rep["act"][-keep:]
        self.label[:keep] = rep["label"][-keep:]
        self.added = keep if state["added"] > self.cfg.capacity else state["added"]
        return state


def bag_folder(run: str, runs_root: str = DEFAULT_ROOT) -> Path:
    """The checkpoint folder of a run (or of a path to a checkpoint folder itself): a `bag
    train` run's bag/, or a learner's checkpoint/ (a `launch --task bag-...` run)."""
    p = Path(run)
    if (p / "state.json").is_file():
        return p
    d = resolve_run(run, runs_root).dir
    return d / "checkpoint" if (d / "checkpoint" / "state.json").is_file() else d / "bag"


def read_bag_state(folder: Path) -> dict[str, Any]:
    """The state of a bag checkpoint or export; a learner's checkpoint (or export) of stage
    ``bag`` reads as one (``learner``: its own state; the network under ``nets`` key prefix
    ``bag.``)."""
    path = folder / "state.json"
    if not path.is_file():
        raise ConfigError(f"bag checkpoint {str(folder)!r}: no state.json (train one with "
                          "`dextairity bag train --run RUN` or `dextairity launch --task "
                          "bag-train`)")  # fmt: skip
    state = json.loads(path.read_text())
    if state.get("format") == LEARNER_FORMAT:
        _, st = Learner.read_state(folder)  # checks every file's SHA-256
        if st["config"]["stage"] != "bag":
            raise ConfigError(f"{path}: a learner checkpoint of stage {st['config']['stage']!r}: "
                              "expected stage 'bag' (a bag task's run)")  # fmt: skip
        return {
            "format": LEARNER_FORMAT,
            "learner": st,
            "episodes": st["episodes"],
            "config": {"width": BAG_WIDTH},
            "sha256": st["sha256"],
            "commit": st.get("export", {}).get("commit", st.get("extra", {}).get("commit")),
        }
    if state.get("format") != FORMAT:
        raise ConfigError(f"{path}: format {state.get('format')!r}, expected {FORMAT!r}")
    return state


def _float32(tensors: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    return {k: v.float() if v.is_floating_point() else v for k, v in tensors.items()}


def load_bag_net(run: str, runs_root: str = DEFAULT_ROOT) -> tuple[torch.nn.Module, dict]:
    """The trained bag network of a run (its checkpoint) or of an export, and its state."""
    folder = bag_folder(run, runs_root)
    state = read_bag_state(folder)
    net = bag_net(state["config"]["width"])
    tensors = _float32(read_tensors(folder, "nets"))
    if state["format"] == LEARNER_FORMAT:
        tensors = {k[len("bag.") :]: v for k, v in tensors.items() if k.startswith("bag.")}
    net.load_state_dict(tensors)
    net.eval()
    return net, state | {"folder": str(folder)}


def export_bag(
    run: str, out: str | Path, half: bool = True, max_mb: float | None = 1.9,
    runs_root: str = DEFAULT_ROOT,
) -> Path:  # fmt: skip
    """A run's bag network (and its optimiser, to continue it) as a small folder to ship:
    ``nets*.safetensors`` and ``optim*.safetensors`` (with ``half`` float16 and bfloat16;
    parts of at most ``max_mb`` MB), ``state.json`` (the checkpoint's, with ``export``: where
    it came from, every file's SHA-256). The replay is not shipped: a run continued from an export
    (``bag train --init``) starts a fresh one."""
    src = bag_folder(run, runs_root)
    state = read_bag_state(src)
    if state["format"] == LEARNER_FORMAT:
        raise ConfigError(f"{src} is a learner's checkpoint (a `launch --task bag-...` run): "
                          "export it with `dextairity export RUN`")  # fmt: skip
    dst = Path(out)
    tmp = dst.with_name(dst.name + ".new")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    max_bytes = None if max_mb is None else int(max_mb * 1e6)
    files = []
    for stem in ("nets", "optim"):
        t = read_tensors(src, stem)
        if half:
            # The network as float16; the optimiser's moments as bfloat16 (Adam's squared
            # gradients, ~1e-10, vanish in float16: a run continued from such an export took
            # steps a million times too large); its step counts exact.
            dtype = torch.float16 if stem == "nets" else torch.bfloat16
            t = {k: v if k.endswith(".step") else _narrowed(k, v, dtype)
                 for k, v in t.items()}  # fmt: skip
        files += write_tensors(t, tmp, stem, max_bytes)
    state = dict(state)
    state["sha256"] = {f: _sha256(tmp / f) for f in files}
    state["export"] = {"from": str(src), "half": half, "replay": "not shipped",
                       "files": files, "commit": commit()}  # fmt: skip
    (tmp / "state.json").write_text(json.dumps(state, indent=1))
    return replace_folder(tmp, dst, [*files, "state.json"])


def plot_bag_curve(metrics: Path, png: Path, window: int = 25) -> None:
    """The run's training curve from bag_metrics.jsonl: the share of episodes that opened the
    bag (and at the first blow) over a moving window, eps, and the loss."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [json.loads(x) for x in metrics.read_text().splitlines() if x.strip()]
    if not rows:
        return
    ep = np.array([r["episode"] for r in rows])
    opened = np.array([float(r["open"]) for r in rows])
    first = np.array([float(r["opened_at"] == 1) for r in rows])
    k = np.ones(min(window, len(rows))) / min(window, len(rows))
    fig, (a, b) = plt.subplots(2, 1, figsize=(6, 4.5), sharex=True)
    a.plot(ep[len(k) - 1 :], np.convolve(opened, k, "valid"), label="opened (within 4 blows)")
    a.plot(ep[len(k) - 1 :], np.convolve(first, k, "valid"), label="opened at the first blow")
    a.plot(ep, [r["eps"] for r in rows], "k:", lw=1, label="eps")
    a.set_ylim(-0.02, 1.02)
    a.set_ylabel(f"share (last {len(k)})")
    a.legend(fontsize=7)
    loss = [(r["episode"], r["loss"]) for r in rows if r["loss"] is not None]
    if loss:
        b.plot(*zip(*loss, strict=True), lw=0.8)
    b.set_yscale("log")
    b.set_ylabel("BCE loss")
    b.set_xlabel("episode")
    fig.tight_layout()
    fig.savefig(png, dpi=110)
    plt.close(fig)


def train_bag(cfg: BagTrainConfig, progress: bool = True, log=print) -> dict[str, Any]:
    """Train (or, with ``resume``, continue) the bag network; see the module docstring."""
    import numba

    numba.set_num_threads(min(cfg.threads, numba.config.NUMBA_NUM_THREADS))
    torch.set_num_threads(cfg.threads)
    folder = bag_folder(cfg.run, cfg.runs_root)
    learner = BagLearner(cfg)
    if (folder / "state.json").is_file():
        if not cfg.resume:
            raise ConfigError(f"run {cfg.run!r} already has a bag checkpoint at {folder}: "
                              "--resume continues it, or choose another --run")  # fmt: skip
        old = learner.load(folder)
        for k in ("bag", "width", "seed", "slot"):
            if old["config"][k] != getattr(cfg, k):
                raise ConfigError(f"--resume with {k} = {getattr(cfg, k)!r}: the run was "
                                  f"trained with {old['config'][k]!r}")  # fmt: skip
        log(f"bag train: resuming {folder} at episode {learner.episodes}")
    elif cfg.init is not None:
        src = bag_folder(cfg.init, cfg.runs_root)
        old = learner.load(src)
        if old["config"]["width"] != cfg.width:
            raise ConfigError(f"--init {cfg.init}: its network has width "
                              f"{old['config']['width']}, --width is {cfg.width}")  # fmt: skip
        learner.added = 0
        log(f"bag train: from {src} (episode {learner.episodes}, a fresh replay)")
    folder.parent.mkdir(parents=True, exist_ok=True)
    path = folder.parent / "bag_metrics.jsonl"
    if path.is_file():  # episodes after the checkpoint (a kill) run again: keep them once
        kept = [x for x in path.read_text().splitlines()
                if x.strip() and json.loads(x)["episode"] < learner.episodes]  # fmt: skip
        path.write_text("".join(x + "\n" for x in kept))
    metrics = path.open("a")

    def stop(signum, frame):  # SIGTERM (a service manager, `kill`) saves like Ctrl-C
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, stop)
    env = BagEnv(cfg.bag)
    bar = tqdm(total=cfg.episodes, initial=learner.episodes, desc="bag train", unit="episode",
               disable=not progress)  # fmt: skip
    recent: list[bool] = []
    try:
        while learner.episodes < cfg.episodes:
            e = learner.episodes
            eps = cfg.eps(e)
            seed = training_seed(cfg.slot, e)
            learner.net.eval()
            blows: list = []
            ep = run_bag_episode(
                env, "dextairity", seed, BagPolicy(learner.net, eps),
                np.random.default_rng([cfg.seed, e]), max_blows=cfg.max_blows,
                on_transition=lambda *t, into=blows: into.append(t),
            )  # fmt: skip
            learner.net.train()
            for _kind, _obs, d, opened in blows:
                learner.add(d.record["heights"], d.record["a"], opened)
            losses = []
            if learner.size >= cfg.min_replay:
                losses = [learner.update() for _ in range(cfg.updates_per_episode)]
            learner.episodes += 1
            recent = (recent + [ep.success])[-20:]
            metrics.write(json.dumps({
                "episode": e, "seed": seed, "eps": eps, "blows": len(ep.areas),
                "open": ep.success, "opened_at": ep.opened_at, "areas": ep.areas,
                "threshold": ep.threshold, "loss": float(np.mean(losses)) if losses else None,
                "replay": learner.size, "cpu_s": ep.cpu_s,
            }) + "\n")  # fmt: skip
            metrics.flush()
            bar.set_postfix_str(f"eps {eps:.2f} open(20) {np.mean(recent):.2f} "
                                f"loss {learner.last_loss:.3f}")  # fmt: skip
            bar.update(1)
            if learner.episodes % cfg.checkpoint_every == 0:
                learner.save(folder)
                plot_bag_curve(folder.parent / "bag_metrics.jsonl", folder.parent / "bag_curve.png")
    finally:
        signal.signal(signal.SIGTERM, previous)
        bar.close()
        metrics.close()
        if learner.episodes:
            learner.save(folder)
            plot_bag_curve(folder.parent / "bag_metrics.jsonl", folder.parent / "bag_curve.png")
    return {"folder": str(folder), "episodes": learner.episodes, "updates": learner.updates,
            "replay": learner.size, "last_loss": learner.last_loss}  # fmt: skip

"""The learner: one FIFO replay per network, supervised regression of observed coverage, paced
updates, versioned weights, and checkpoints that resume exactly.

Usage::

    learner = Learner(LearnerConfig(method="dextairity", stage="both"))
    learner.insert(sample)              # a policy.Sample from an actor
    learner.end_episode()
    losses = learner.train_due()        # the updates the data allows: {"grasp": [...], ...}
    version, blobs = learner.weights()  # safetensors bytes per network, for the actors
    learner.save("runs/a/checkpoint")   # networks, optimisers, replays, counters, RNG
    learner = Learner.load("runs/a/checkpoint")

Loss: MSE between the predicted value of the action taken and the coverage observed after it
(grasp: at the end of its blows; blow: after that blow step; fling, pick: after settling); the
bag network (stage ``bag``): binary cross-entropy of its logit against whether the bag opened.
Adam, lr 1e-4, weight decay 1e-6; batches of 16 (grasp, fling, pick) and 128 (blow, bag). Pacing:
``updates_per_episode`` updates per network per collected episode (the paper: 64 per 32
episodes = 2), counted from when its replay first holds ``min_replay`` entries.

A checkpoint is a folder of safetensors files (never pickle) and a JSON file with counters, the
replay sampler's generator state (training draws no torch random numbers) and a SHA-256 of
every file; it is written beside the old one and swapped in, so a crash while saving leaves the
previous checkpoint whole.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np
import safetensors.numpy
import safetensors.torch
import torch
import torch.nn.functional as F

from shared.learning.replay import Replay, Spec
from shared.learning.schedule import BLOW_HORIZON, FLOOR, GRASP_HORIZON, exploration
from shared.options import opt as option
from shared.policies.bag import HEIGHT_SCALE
from shared.policies.learned import LEARNED_METHODS, STAGES, check_stage, learned_nets, make_nets
from shared.policies.nets import DEFAULT_BLOCKS, DEFAULT_WIDTH, BlowNet
from shared.runs import DEFAULT_ROOT, is_path
from shared.schema.messages import Sample
from shared.validation import ConfigError, check_range

FORMAT = 1
"""Checkpoint format version."""
FILES = ("nets.safetensors", "optim.safetensors", "replay.safetensors", "state.json")


@dataclass(frozen=True)
class LearnerConfig:
    method: str = option("dextairity", choices=LEARNED_METHODS)
    """The method whose networks are trained."""
    stage: str = option("both", choices=STAGES)
    """dextairity: grasp (with the fixed blow), blow (with the heuristic grasp) or both."""
    capacity: int = option(30_000)
    """Entries per replay (FIFO; a blow entry is 49 kB, a grasp entry 197 kB)."""
    lr: float = option(1e-4)
    """Adam's learning rate."""
    weight_decay: float = option(1e-6)
    """Adam's weight decay."""
    grasp_batch: int = option(16)
    """Batch of the grasp, fling and pick-and-place networks."""
    blow_batch: int = option(128)
    """Batch of the blow network."""
    updates_per_episode: float = option(2.0)
    """Updates per network per collected episode (2: the paper's 64 per 32; more trains a
    short run harder on the same data)."""
    min_replay: int = option(32)
    """Entries a replay needs before its network trains."""
    width: int = option(DEFAULT_WIDTH)
    """Channels of the rotated value nets' FCN."""
    blocks: int = option(DEFAULT_BLOCKS)
    """Dilated residual blocks of the rotated value nets' FCN."""
    seed: int = option(0, flag="--learner-seed")
    """Seed of the networks' initial weights and of the replay sampler."""
    grasp_horizon: int = option(GRASP_HORIZON)
    """Epochs (of 32 episodes) until the grasp (fling, pick) networks' eps reaches its floor
    (the paper: 100)."""
    blow_horizon: int = option(BLOW_HORIZON)
    """Epochs until the blow network's eps reaches its floor (the paper: 50)."""
    eps_floor: float = option(FLOOR)
    """The exploration rate every schedule ends at (the paper: 0.1)."""
    validation_every: int = option(0, metavar="N")
    """Hold out one episode in N of every source (chosen by a hash of the source and its
    episode number, so a resend or a restart holds out the same ones) as validation data:
    stored and acknowledged, its samples never trained on; each network's loss on them is in
    the metrics (``val_losses``) and the checkpoint. The paper kept 400 of 4,400 real bag
    interactions: 11. 0: none."""

    def __post_init__(self) -> None:
        check_stage(self.method, self.stage)
        check_range("LearnerConfig.capacity", self.capacity, lo=1)
        check_range("LearnerConfig.lr", self.lr, lo=0.0, lo_open=True, hi=1.0)
        check_range("LearnerConfig.weight_decay", self.weight_decay, lo=0.0, hi=1.0)
        check_range("LearnerConfig.grasp_batch", self.grasp_batch, lo=1, hi=4096)
        check_range("LearnerConfig.blow_batch", self.blow_batch, lo=1, hi=65536)
        check_range("LearnerConfig.updates_per_episode", self.updates_per_episode, lo=0.0)
        check_range("LearnerConfig.min_replay", self.min_replay, lo=1)
        check_range("LearnerConfig.width", self.width, lo=8, hi=512)
        check_range("LearnerConfig.blocks", self.blocks, lo=0, hi=32)
        check_range("LearnerConfig.grasp_horizon", self.grasp_horizon, lo=1, hi=100_000)
        check_range("LearnerConfig.blow_horizon", self.blow_horizon, lo=1, hi=100_000)
        check_range("LearnerConfig.eps_floor", self.eps_floor, lo=0.0, hi=1.0)
        check_range("LearnerConfig.validation_every", self.validation_every, lo=0, hi=1_000_000)


def replay_spec(name: str, net: torch.nn.Module) -> Spec:
    """The fields of one network's replay entries (what policy.LearnedPolicy.samples makes)."""
    side = net.image if isinstance(net, BlowNet) else net.config.image
    if name == "bag":  # heights (m), the normalised (p_y, p_z, r_x), opened (0 or 1)
        return {"image": ((side, side), np.float32), "target": ((), np.float32),
                "a": ((3,), np.float32)}  # fmt: skip
    spec: Spec = {"image": ((side, side, 3), np.uint8), "target": ((), np.float32)}
    if name == "blow":
        return spec | {"a": ((2,), np.float32)}
    keys = ("k", "s", "u", "v") if name == "fling" else ("k", "u", "v")
    return spec | {k: ((), np.int64) for k in keys}


def _images(batch: dict[str, np.ndarray]) -> torch.Tensor:
    return torch.from_numpy(batch["image"]).permute(0, 3, 1, 2).float() / 255.0


def predict(name: str, net: torch.nn.Module, batch: dict[str, np.ndarray]) -> torch.Tensor:
    """The network's value of each entry's action (B,) (the bag network's: a logit)."""
    if name == "bag":
        x = torch.from_numpy(batch["image"])[:, None] / HEIGHT_SCALE
        return net(x, torch.from_numpy(batch["a"]))
    x = _images(batch)
    if name == "blow":
        return net(x, torch.from_numpy(batch["a"]))
    k, u, v = (torch.from_numpy(batch[key]) for key in ("k", "u", "v"))
    out = net.value_at(x, k, u, v)  # (B, C)
    if name == "fling":
        return out[torch.arange(len(k)), torch.from_numpy(batch["s"])]
    return out[:, 0]


def replace_folder(tmp: Path, final: Path, files: tuple[str, ...] | list[str]) -> Path:
    """Put the folder ``tmp`` (``files`` in it, synced to disk first) in place of ``final``:
    the old one is renamed aside, the new one renamed in, the old one removed. A crash leaves
    ``final`` or ``final.old`` whole (``Learner.find`` reads either)."""
    for f in files:
        with (tmp / f).open("rb") as fh:
            os.fsync(fh.fileno())
    old = final.with_name(final.name + ".old")
    shutil.rmtree(old, ignore_errors=True)
    if final.exists():
        final.rename(old)
    tmp.rename(final)
    shutil.rmtree(old, ignore_errors=True)
    return final


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with path.open("rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


class Learner:
    def __init__(self, config: LearnerConfig | None = None) -> None:
        self.config = cfg = config or LearnerConfig()
        torch.manual_seed(cfg.seed)
        self.nets = make_nets(cfg.method, cfg.width, cfg.blocks, cfg.stage)
        self.active = learned_nets(cfg.method, cfg.stage)
        self.replays = {n: Replay(replay_spec(n, self.nets[n]), cfg.capacity) for n in self.active}
        self.optims = {
            n: torch.optim.Adam(self.nets[n].parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
            for n in self.active
        }
        self.rng = np.random.default_rng([cfg.seed, 7])
        self.episodes = 0
        self.updates = {n: 0 for n in self.active}
        self.started = {n: -1 for n in self.active}
        """Episode count when each replay first reached min_replay (-1: not yet)."""
        self.version = 0
        self.last_loss = {n: float("nan") for n in self.active}
        self.extra: dict[str, Any] = {}
        """What a service keeps with the checkpoint (e.g. which episodes are stored)."""
        every = cfg.validation_every
        self.held = {
            n: Replay(replay_spec(n, self.nets[n]), max(1, -(-cfg.capacity // every)))
            for n in self.active
        } if every else {}  # fmt: skip
        """Each network's held-out validation samples (``validation_every``)."""
        self.val_loss = {n: float("nan") for n in self.held}
        """Each network's loss on its held-out samples, as of the last ``validate``."""

    # ---------------------------------------------------------------- data
    def held_out(self, source: str, episode: int) -> bool:
        """Whether episode ``episode`` of ``source`` is validation data (``validation_every``)."""
        every = self.config.validation_every
        if not every:
            return False
        digest = hashlib.sha256(f"{source}/{int(episode)}".encode()).digest()
        return int.from_bytes(digest[:8], "little") % every == 0

    def insert(self, sample: Sample, held_out: bool = False) -> None:
        """A sample into its network's replay (``held_out``: into its validation samples)."""
        if sample.net not in self.replays:
            raise ValueError(
                f"sample for network {sample.net!r}: this learner trains {list(self.active)}"
            )
        if held_out and not self.held:
            raise ValueError("a held-out sample, but this learner holds none out "
                             "(LearnerConfig.validation_every = 0)")  # fmt: skip
        (self.held if held_out else self.replays)[sample.net].add(**sample.fields)

    def validate(self, limit: int = 256) -> dict[str, float]:
        """Each network's loss on (the newest ``limit`` of) its held-out samples, no
        gradients; kept in ``val_loss``."""
        for n, rb in self.held.items():
            if len(rb) == 0:
                continue
            idx = rb.indices_oldest_first()[-limit:]
            batch = {k: a[idx] for k, a in rb.data.items()}
            with torch.no_grad():
                self.val_loss[n] = float(self._loss(n, batch))
        return dict(self.val_loss)

    def _loss(self, name: str, batch: dict[str, np.ndarray]) -> torch.Tensor:
        pred, target = predict(name, self.nets[name], batch), torch.from_numpy(batch["target"])
        if name == "bag":  # opened or not: binary cross-entropy on the logit
            return F.binary_cross_entropy_with_logits(pred, target)
        return F.mse_loss(pred, target)

    def end_episode(self) -> None:
        self.episodes += 1
        for n, rb in self.replays.items():
            if self.started[n] < 0 and len(rb) >= self.config.min_replay:
                self.started[n] = self.episodes - 1

    @property
    def schedule_episodes(self) -> tuple[int, int]:
        """Where the exploration schedules are: (grasp, blow) episodes, the stored ones plus
        the offsets the run started from (``extra``: ``explore_from``, ``blow_explore_from``)."""
        g = self.episodes + int(self.extra.get("explore_from", 0))
        b = self.episodes + int(
            self.extra.get("blow_explore_from", self.extra.get("explore_from", 0))
        )
        return g, b

    def eps(self) -> dict[str, float]:
        """The exploration rate of each network now (what the actors act with)."""
        c = self.config
        g, b = self.schedule_episodes
        rates = exploration(g, b, c.grasp_horizon, c.blow_horizon, c.eps_floor)
        return {n: rates[n] for n in self.nets}

    def batch_size(self, name: str) -> int:
        return self.config.blow_batch if name in ("blow", "bag") else self.config.grasp_batch

    def due(self, name: str) -> int:
        """Updates network ``name`` may make now to keep pace with the data."""
        if self.started[name] < 0:
            return 0
        allowed = int(self.config.updates_per_episode * (self.episodes - self.started[name]))
        return max(0, allowed - self.updates[name])

    # ---------------------------------------------------------------- training
    def update(self, name: str) -> float:
        """One gradient step of network ``name`` on a batch from its replay; the loss."""
        opt = self.optims[name]
        batch = self.replays[name].sample(self.batch_size(name), self.rng)
        loss = self._loss(name, batch)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        self.updates[name] += 1
        value = loss.item()
        self.last_loss[name] = value
        return value

    def train_due(self, limit: int | None = None) -> dict[str, list[float]]:
        """Every update due now (at most ``limit`` per network: the rest stay due); bumps the
        weights' version when any was made."""
        due = {n: self.due(n) for n in self.active}
        if limit is not None:
            due = {n: min(k, limit) for n, k in due.items()}
        out = {n: [self.update(n) for _ in range(k)] for n, k in due.items()}
        if any(out.values()):
            self.version += 1
        return out

    def weights(self) -> tuple[int, dict[str, bytes]]:
        """(version, safetensors bytes of every network's state)."""
        return self.version, {
            n: safetensors.torch.save(net.state_dict()) for n, net in self.nets.items()
        }

    # ---------------------------------------------------------------- checkpoints
    def save(self, path: str | os.PathLike[str]) -> Path:
        final = Path(path)
        tmp = final.with_name(final.name + ".new")
        shutil.rmtree(tmp, ignore_errors=True)
        tmp.mkdir(parents=True)
        tensors = {
            f"{n}.{k}": v.contiguous()
            for n, net in self.nets.items()
            for k, v in net.state_dict().items()
        }
        safetensors.torch.save_file(tensors, str(tmp / "nets.safetensors"))
        optim, groups = self.optimiser_tensors()
        safetensors.torch.save_file(optim, str(tmp / "optim.safetensors"))
        arrays = {f"{n}.{k}": a for n, rb in self.replays.items() for k, a in rb.state().items()}
        arrays |= {f"held.{n}.{k}": a for n, rb in self.held.items() for k, a in rb.state().items()}
        safetensors.numpy.save_file(arrays, str(tmp / "replay.safetensors"))
        state = {
            "format": FORMAT,
            "config": asdict(self.config),
            "episodes": self.episodes,
            "updates": self.updates,
            "started": self.started,
            "version": self.version,
            "last_loss": self.last_loss,
            "replay_added": {n: rb.added for n, rb in self.replays.items()},
            "held_added": {n: rb.added for n, rb in self.held.items()},
            "val_loss": self.val_loss,
            "optim_groups": groups,
            "rng": self.rng.bit_generator.state,
            "sha256": {f: _sha256(tmp / f) for f in FILES[:3]},
            "extra": self.extra,
        }
        (tmp / "state.json").write_text(json.dumps(state, indent=1, default=int))
        return replace_folder(tmp, final, FILES)

    @staticmethod
    def find(path: str | os.PathLike[str], runs_root: str = DEFAULT_ROOT) -> Path:
        """The checkpoint folder of ``path``: a checkpoint or an export folder, a run folder
        holding one, or a run id (``runs_root/ID``; shared.runs)."""
        bases = [Path(path)] if is_path(str(path)) else [Path(runs_root) / path, Path(path)]
        for p in bases:
            for cand in (p, p / "checkpoint", p.with_name(p.name + ".old"), p / "checkpoint.old"):
                if (cand / "state.json").is_file():
                    return cand
        raise ConfigError(
            f"checkpoint {str(path)!r}: no state.json at {' or '.join(map(str, bases))} "
            "(expected a checkpoint or export folder, a run folder with checkpoint/ in it, or "
            "a run id)"
        )

    @staticmethod
    def read_state(
        path: str | os.PathLike[str], runs_root: str = DEFAULT_ROOT
    ) -> tuple[Path, dict[str, Any]]:
        ck = Learner.find(path, runs_root)
        try:
            state = json.loads((ck / "state.json").read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as e:
            raise ConfigError(f"checkpoint {ck}/state.json is corrupted: {e}") from None
        if state.get("format") != FORMAT:
            raise ConfigError(
                f"checkpoint {ck}: format = {state.get('format')!r}: expected {FORMAT}"
            )
        for f, digest in state.get("sha256", {}).items():
            fp = ck / f
            if not fp.is_file():
                raise ConfigError(f"checkpoint {ck}: {f} is missing")
            if _sha256(fp) != digest:
                raise ConfigError(
                    f"checkpoint {ck}: {f} is corrupted (its SHA-256 does not match state.json)"
                )
        return ck, state

    @staticmethod
    def load_nets(
        nets: dict[str, torch.nn.Module], path: str | os.PathLike[str], only: tuple[str, ...] = ()
    ) -> dict[str, Any]:
        """Load network weights from a checkpoint into ``nets`` (all it holds: every network,
        or an export's learned ones; or ``only`` these); returns the checkpoint's state."""
        ck, state = Learner.read_state(path)
        held = state.get("nets", list(nets))
        for n in only:
            if n not in held:
                raise ConfigError(f"checkpoint {ck} holds no {n!r} network (it holds {held})")
        wanted = only or held
        tensors = read_tensors(ck, "nets")
        for n, net in nets.items():
            if n in wanted:
                _load_state(net, _prefixed(tensors, n), f"checkpoint {ck}: network {n!r}")
        return state

    def load_optimisers(self, ck: Path, state: dict[str, Any]) -> None:
        """Adam's moments and steps of the learned networks from checkpoint (or resumable
        export) ``ck`` whose state.json is ``state``."""
        optim = read_tensors(ck, "optim")
        for n, opt in self.optims.items():
            if n not in state["optim_groups"]:
                raise ConfigError(f"checkpoint {ck} holds no optimiser of {n!r}")
            st: dict[int, dict[str, torch.Tensor]] = {}
            for k, v in optim.items():
                net, pid, key = k.split(".", 2)
                if net == n:
                    st.setdefault(int(pid), {})[key] = v
            try:
                opt.load_state_dict({"state": st, "param_groups": state["optim_groups"][n]})
            except (ValueError, KeyError, RuntimeError) as e:
                raise ConfigError(
                    f"checkpoint {ck}: optimiser of {n!r} does not fit: {e}"
                ) from None

    def optimiser_tensors(self, only: tuple[str, ...] | None = None):
        """(tensors, param groups) of the optimisers (of ``only`` these networks)."""
        optim: dict[str, torch.Tensor] = {}
        groups = {}
        for n, opt in self.optims.items():
            if only is not None and n not in only:
                continue
            sd = opt.state_dict()
            groups[n] = sd["param_groups"]
            for pid, st in sd["state"].items():
                for key, val in st.items():
                    optim[f"{n}.{pid}.{key}"] = torch.as_tensor(val).contiguous()
        return optim, groups

    @classmethod
    def load(cls, path: str | os.PathLike[str], expect: LearnerConfig | None = None) -> Learner:
        """Resume from a checkpoint. With ``expect``, its method and stage must match."""
        ck, state = cls.read_state(path)
        if state.get("weights_only"):
            raise ConfigError(
                f"checkpoint {ck} holds networks only (written by `dextairity export`): it "
                f"cannot be resumed; start a run from its networks with --init {ck}"
            )
        known = {f.name for f in fields(LearnerConfig)}
        cfg = LearnerConfig(**{k: v for k, v in state["config"].items() if k in known})
        if expect is not None:
            for key in ("method", "stage"):
                if getattr(expect, key) != getattr(cfg, key):
                    raise ConfigError(
                        f"checkpoint {ck}: {key} = {getattr(cfg, key)!r}: expected "
                        f"{getattr(expect, key)!r} (use another --run folder)"
                    )
        self = cls(cfg)
        tensors = read_tensors(ck, "nets")
        for n, net in self.nets.items():
            _load_state(net, _prefixed(tensors, n), f"checkpoint {ck}: network {n!r}")
        self.load_optimisers(ck, state)
        arrays = safetensors.numpy.load_file(str(ck / "replay.safetensors"))
        for n, rb in self.replays.items():
            try:
                rb.load_state(_prefixed(arrays, n), state["replay_added"][n])
            except (ValueError, KeyError) as e:
                raise ConfigError(f"checkpoint {ck}: replay of {n!r}: {e}") from None
        for n, rb in self.held.items():
            try:
                rb.load_state(_prefixed(arrays, f"held.{n}"), state["held_added"][n])
                self.val_loss[n] = float(state["val_loss"][n])
            except (ValueError, KeyError) as e:
                raise ConfigError(f"checkpoint {ck}: held-out samples of {n!r}: {e}") from None
        self.episodes = int(state["episodes"])
        self.updates = {n: int(state["updates"][n]) for n in self.active}
        self.started = {n: int(state["started"][n]) for n in self.active}
        self.version = int(state["version"])
        self.last_loss = {n: float(state["last_loss"][n]) for n in self.active}
        self.rng.bit_generator.state = state["rng"]
        self.extra = dict(state.get("extra", {}))
        return self


def export_weights(
    src: str | os.PathLike[str],
    dst: str | os.PathLike[str],
    optimiser: bool = False,
    made_with: dict[str, Any] | None = None,
    half: bool = False,
    max_bytes: int | None = None,
) -> Path:
    """Write the networks of checkpoint ``src`` to the folder ``dst`` as a weights-only
    checkpoint (nets.safetensors and a state.json with the config, the counters it was trained
    to, ``episodes_total`` and ``init`` when the run started from another's networks (its
    ancestry's episodes included), ``schedule`` (where its exploration schedules were) and a
    SHA-256; no replay; only the networks the run learned): about a MB per network, which
    evaluation (``--checkpoint``, ``--grasp-checkpoint``) and a new run (``--init``) read like
    a checkpoint, and which can be shipped. ``optimiser``: Adam's state too (``--init X
    --continue`` goes on with it, in a later session, on another machine). ``made_with``: how
    the run was made (its command, environment, commit), kept in state.json. ``half``: the
    networks in float16 and Adam's moments in bfloat16 (half the bytes, for shipping in git;
    loading upcasts to float32; ``dtype`` in state.json says so, and ``nets_sha256`` is over
    the stored tensors). ``max_bytes``: no file larger than this (more tensors go to
    ``nets.1.safetensors``, ... : ``read_tensors`` joins them; for git's file-size limits).
    ``dst`` must not hold a checkpoint already."""
    ck, state = Learner.read_state(src)
    out = Path(dst)
    if (out / "state.json").exists():
        raise ConfigError(f"export: {str(out)!r} already holds a checkpoint; choose another --out")
    out.mkdir(parents=True, exist_ok=True)
    cfg = state["config"]
    learned = sorted(learned_nets(cfg["method"], cfg["stage"]))
    tensors = read_tensors(ck, "nets")
    mine = {k: v for k, v in tensors.items() if k.split(".", 1)[0] in learned}
    if half:
        mine = {k: _narrowed(k, v, torch.float16) for k, v in mine.items()}
    written = write_tensors(mine, out, "nets", max_bytes)
    keep = ("config", "episodes", "updates", "version", "last_loss")
    extra = state.get("extra", {})
    init = extra.get("init")  # a run started from another's networks
    if init is not None and "nets_sha256" not in init:  # a run started before they were kept
        try:
            init = init | {"nets_sha256": net_hashes(init["from"]), "nets_sha256_read": "at export"}
        except (OSError, ValueError):
            pass
    before = 0 if init is None else int(init.get("episodes_total", init["episodes"]))
    g = int(state["episodes"]) + int(extra.get("explore_from", 0))
    b = int(state["episodes"]) + int(extra.get("blow_explore_from", extra.get("explore_from", 0)))
    meta = {
        "format": FORMAT,
        "weights_only": True,
        "nets": learned,
        **{k: state[k] for k in keep},
        "episodes_total": int(state["episodes"]) + before,
        "init": init,
        "schedule": {"grasp": g, "blow": b},
        "source": str(ck),
        "sha256": {f: _sha256(out / f) for f in written},
        "nets_sha256": {n: _tensors_sha256(_prefixed(mine, n)) for n in learned},
    }
    if half:
        meta["dtype"] = {"nets": "float16", "optim": "bfloat16"}
    if made_with is not None:
        meta["made_with"] = made_with
    if optimiser:
        optim = read_tensors(ck, "optim")
        mine_optim = {k: v for k, v in optim.items() if k.split(".", 1)[0] in learned}
        if half:  # the moments (not the step counts) in bfloat16: float16 would lose the tiny
            # second moments; a resumed Adam casts them back to its parameters' float32
            mine_optim = {
                k: _narrowed(k, v, torch.bfloat16) if k.endswith(("exp_avg", "exp_avg_sq")) else v
                for k, v in mine_optim.items()
            }
        written = write_tensors(mine_optim, out, "optim", max_bytes)
        meta["optim_groups"] = {n: state["optim_groups"][n] for n in learned}
        meta["sha256"] |= {f: _sha256(out / f) for f in written}
    (out / "state.json").write_text(json.dumps(meta, indent=1))
    return out


def write_tensors(
    tensors: dict[str, torch.Tensor], folder: Path, stem: str, max_bytes: int | None = None
) -> list[str]:
    """Save ``tensors`` as ``STEM.safetensors``, or, with ``max_bytes``, as that and
    ``STEM.1.safetensors``, ``STEM.2...`` of at most about that many bytes each (a tensor
    is never split); returns the file names written."""
    groups: list[dict[str, torch.Tensor]] = [{}]
    size = 0
    for k in sorted(tensors):
        n = tensors[k].numel() * tensors[k].element_size()
        if max_bytes is not None and groups[-1] and size + n > max_bytes:
            groups.append({})
            size = 0
        groups[-1][k] = tensors[k].contiguous()
        size += n
    names = [f"{stem}.safetensors"] + [f"{stem}.{i}.safetensors" for i in range(1, len(groups))]
    for name, g in zip(names, groups, strict=True):
        safetensors.torch.save_file(g, str(folder / name))
    return names


def read_tensors(folder: Path, stem: str) -> dict[str, torch.Tensor]:
    """The tensors ``write_tensors`` saved: ``STEM.safetensors`` and its parts, joined."""
    out = safetensors.torch.load_file(str(folder / f"{stem}.safetensors"))
    i = 1
    while (part := folder / f"{stem}.{i}.safetensors").is_file():
        out |= safetensors.torch.load_file(str(part))
        i += 1
    return out


def _narrowed(name: str, t: torch.Tensor, dtype: torch.dtype) -> torch.Tensor:
    """A float32 tensor stored as ``dtype``; refused where a value would not survive it."""
    if not t.is_floating_point():
        return t
    n = t.to(dtype)
    if not bool(torch.isfinite(n).all()) and bool(torch.isfinite(t).all()):
        raise ConfigError(
            f"export --half: tensor {name!r} has values up to {float(t.abs().max()):.3g}, "
            f"beyond {dtype}: export it without --half"
        )
    return n


def _tensors_sha256(tensors: dict[str, torch.Tensor]) -> str:
    """A network's SHA-256 over its tensors' names and bytes (the same network hashes the
    same in a checkpoint, an export and a file written by another version)."""
    h = hashlib.sha256()
    for k in sorted(tensors):
        h.update(k.encode())
        h.update(tensors[k].contiguous().numpy().tobytes())
    return h.hexdigest()


def net_hashes(path: str | os.PathLike[str]) -> dict[str, str]:
    """Each network's SHA-256 (``_tensors_sha256``) in a checkpoint or an export (a `bag
    train` one: {"bag": ...})."""
    bag = bag_checkpoint(path)
    if bag is not None:
        return {"bag": _tensors_sha256(read_tensors(bag, "nets"))}
    ck, _ = Learner.read_state(path)
    tensors = read_tensors(ck, "nets")
    names = sorted({k.split(".", 1)[0] for k in tensors})
    return {n: _tensors_sha256(_prefixed(tensors, n)) for n in names}


def _prefixed(d: dict[str, Any], name: str) -> dict[str, Any]:
    """The entries of ``d`` under ``name.``, without the prefix."""
    return {k[len(name) + 1 :]: v for k, v in d.items() if k.startswith(name + ".")}


def _load_state(net: torch.nn.Module, sd: dict[str, torch.Tensor], where: str) -> None:
    own = net.state_dict()
    missing = sorted(set(own) - set(sd))
    extra = sorted(set(sd) - set(own))
    if missing or extra:
        raise ConfigError(f"{where}: missing tensors {missing[:3]}, unexpected {extra[:3]}")
    for k, v in sd.items():
        if tuple(v.shape) != tuple(own[k].shape):
            raise ConfigError(
                f"{where}: tensor {k!r} has shape {tuple(v.shape)}: expected "
                f"{tuple(own[k].shape)} (a network of another size?)"
            )
    net.load_state_dict(sd)


def load_weights(nets: dict[str, torch.nn.Module], blobs: dict[str, bytes]) -> None:
    """Load ``Learner.weights()`` bytes into an actor's copies of the networks."""
    for n, blob in blobs.items():
        _load_state(nets[n], safetensors.torch.load(blob), f"weights of {n!r}")


def load_policy(path: str | os.PathLike[str], method: str, stop: bool = False):
    """The greedy (eps = 0) policy of a checkpoint's networks, for evaluation; ``stop``: it
    may end an episode (LearnedPolicy)."""
    from shared.policies.learned import LearnedPolicy

    _, state = Learner.read_state(path)
    cfg = state["config"]
    if cfg["method"] != method:
        raise ConfigError(
            f"checkpoint {str(path)!r} holds networks of method {cfg['method']!r}: "
            f"expected {method!r}"
        )
    nets = make_nets(method, cfg["width"], cfg["blocks"], cfg["stage"])
    Learner.load_nets(nets, path, only=tuple(learned_nets(method, cfg["stage"])))
    return LearnedPolicy(method, nets, cfg["stage"], stop=stop)


GRASP_METHODS = ("dextairity-fixed", "flingbot-plus")
"""The methods whose grasp is edge-coincident (pixel, angle) and can come from a learned grasp
network while they keep their own follow-up (the fixed blow, the fling)."""


def grasp_source(path: str | os.PathLike[str], runs_root: str = DEFAULT_ROOT) -> dict[str, Any]:
    """The config of a checkpoint with a learned edge-coincident grasp network (a dextairity
    run at stage grasp or both, or a flingbot-plus run); a ValueError naming what it holds
    otherwise."""
    _, state = Learner.read_state(path, runs_root)
    cfg = state["config"]
    method, stage = cfg["method"], cfg["stage"]
    if method not in ("dextairity", "flingbot-plus") or "grasp" not in learned_nets(method, stage):
        raise ConfigError(
            f"grasp checkpoint {str(path)!r} trained method {method!r} at stage {stage!r}, "
            "which learns no edge-coincident grasp: expected a dextairity run at stage "
            "'grasp' or 'both', or a flingbot-plus run"
        )
    return cfg


BAG_FORMAT = "dextairity-bag-checkpoint-1"
"""The format of a `bag train` checkpoint or `bag export` (shared.learning.bag_learner)."""


def bag_checkpoint(path: str | os.PathLike[str]) -> Path | None:
    """``path`` as a `bag train` checkpoint or export folder (its bag/ for a run folder), or
    None when it is not one."""
    for folder in (Path(path), Path(path) / "bag"):
        try:
            if json.loads((folder / "state.json").read_text()).get("format") == BAG_FORMAT:
                return folder
        except (OSError, ValueError):
            continue
    return None


def init_nets(
    nets: dict[str, torch.nn.Module], method: str, path: str | os.PathLike[str]
) -> dict[str, Any]:
    """Load a new ``method`` run's networks from another run's checkpoint or export (--init):
    one of the same method (every network it holds), or for flingbot-plus a dextairity run's
    learned grasp (the same edge-coincident grasp network, its value the coverage after the
    step), or for a stage-bag run a `bag train` checkpoint or export (the bag network: a run
    pre-trained in simulation, fine-tuned here). The same network size. Returns the
    checkpoint's state."""
    bag = bag_checkpoint(path)
    if bag is not None:
        if "bag" not in nets:
            raise ConfigError(f"init = {str(path)!r} holds a bag network: expected a run of "
                              "stage 'bag' (a bag task)")  # fmt: skip
        from shared.learning.bag_learner import load_bag_net

        net, state = load_bag_net(str(bag))
        _load_state(nets["bag"], net.state_dict(), f"bag checkpoint {bag}")
        return state
    _, state = Learner.read_state(path)
    theirs = state["config"]["method"]
    if theirs == method:
        return Learner.load_nets(nets, path)
    if (theirs, method) != ("dextairity", "flingbot-plus"):
        also = " or a dextairity run that learned its grasp" if method == "flingbot-plus" else ""
        raise ConfigError(
            f"init = {str(path)!r} holds networks of method {theirs!r}: expected {method!r}{also}"
        )
    grasp_source(path)  # it learned the grasp (stage grasp or both)
    return Learner.load_nets(nets, path, only=("grasp",))


def load_grasp_policy(path: str | os.PathLike[str], method: str, stop: bool = False):
    """The greedy policy of ``method`` (one of GRASP_METHODS) that grasps with a checkpoint's
    learned grasp network (see grasp_source) and keeps the method's own follow-up: the fixed
    blow for dextairity-fixed, the fling for flingbot-plus. The paper's Table I rows use such
    grasps ("FlingBot+ uses our grasping policy"). ``stop``: it may end an episode
    (LearnedPolicy; every grasp network predicts the coverage after its step)."""
    from shared.policies.learned import LearnedPolicy

    if method not in GRASP_METHODS:
        raise ConfigError(
            f"method = {method!r} has no edge-coincident grasp to learn: expected one of "
            f"{list(GRASP_METHODS)}"
        )
    cfg = grasp_source(path)
    nets = make_nets(cfg["method"], cfg["width"], cfg["blocks"])
    Learner.load_nets(nets, path, only=("grasp",))
    grasp = {"grasp": nets["grasp"]}
    if method == "flingbot-plus":
        return LearnedPolicy("flingbot-plus", grasp, stop=stop)
    # dextairity at stage grasp: the blow is the heuristic's, the fixed blow.
    return LearnedPolicy("dextairity", grasp, stage="grasp", stop=stop)


START_FILE = "learner/start.json"
"""What a run's learner was started with (written before it takes anything in), so that a run
that crashed before its first checkpoint resumes with the same networks and schedule."""


def has_checkpoint(ckpt: Path) -> bool:
    """A checkpoint at ``ckpt`` (or the whole previous one a crash in a save left beside it)."""
    old = ckpt.with_name(ckpt.name + ".old")
    return (ckpt / "state.json").is_file() or (old / "state.json").is_file()


def check_start(
    ckpt: Path, resume: bool, init: str | None, explore_from: int, runs_root: str = DEFAULT_ROOT
) -> str | None:
    """Refuse a run start that cannot work, before anything starts (``dextairity learner``
    and ``launch`` both ask): resuming a run that never started, starting anew over a
    checkpoint at ``ckpt`` (or over a run started without one: it has ``START_FILE``), ``init`` or
    ``explore_from`` with ``resume``, an ``init`` that names no readable checkpoint. A resume
    without a checkpoint is allowed where the run's learner wrote ``START_FILE`` (it crashed
    before its first checkpoint): it starts over from what that file says and the stored
    episodes. Returns ``init`` as the checkpoint folder it names."""
    check_range("explore_from", explore_from, lo=0)
    if explore_from and resume:
        raise ConfigError(
            f"explore_from = {explore_from} with resume: a resumed run keeps the schedule it "
            "started with"
        )
    if init is not None and resume:
        raise ConfigError(
            f"init = {init!r} with resume: a resumed run keeps its own networks; pass one of them"
        )
    if not resume and has_checkpoint(ckpt):
        raise ConfigError(
            f"run {str(ckpt.parent)!r} has a checkpoint: pass --resume to continue it, or "
            "choose another --run"
        )
    if not resume and (ckpt.parent / START_FILE).exists():
        raise ConfigError(
            f"run {str(ckpt.parent)!r} was started before (it has {START_FILE}, stored "
            "episodes perhaps, no checkpoint yet): pass --resume to continue it, or choose "
            "another --run"
        )
    if resume and has_checkpoint(ckpt):
        Learner.read_state(ckpt)  # names a corrupted checkpoint now
    elif resume and not (ckpt.parent / START_FILE).is_file():
        raise ConfigError(
            f"resume: run {str(ckpt.parent)!r} has no checkpoint and no {START_FILE}: nothing "
            "was started there (start it without --resume)"
        )
    if init is not None and bag_checkpoint(init) is not None:
        return str(bag_checkpoint(init))
    return None if init is None else str(Learner.read_state(init, runs_root)[0])


SCHEDULE_FIELDS = ("method", "stage", "grasp_horizon", "blow_horizon", "eps_floor")
"""What a continued run must share with the run it continues (its exploration schedule)."""


def check_continue(
    continue_run: bool,
    init: str | None,
    explore_from: int,
    blow_explore_from: int | None,
    config: LearnerConfig | None = None,
) -> None:
    """``--continue`` needs ``--init`` of an export with its optimiser, and takes the
    schedules from it (so not with --explore-from); ``config``, the new run's, must keep the
    export's exploration schedule (SCHEDULE_FIELDS)."""
    if not continue_run:
        return
    if init is None:
        raise ConfigError("--continue needs --init EXPORT (an export written with --optimiser)")
    if explore_from or blow_explore_from is not None:
        raise ConfigError(
            "--continue takes the exploration schedules from the export: leave out "
            "--explore-from and --blow-explore-from"
        )
    if bag_checkpoint(init) is not None:
        raise ConfigError(
            f"--continue with init = {init!r}: a `bag train` checkpoint holds no learner "
            "schedule to go on with; start from its network with --init alone (and "
            "--explore-from N to explore less)"
        )
    _, state = Learner.read_state(init)
    if "optim_groups" not in state:
        raise ConfigError(
            f"init = {init!r} holds no optimiser to continue: export the run with "
            "`dextairity export RUN --out DIR --optimiser`"
        )
    if config is None:
        return
    for key in SCHEDULE_FIELDS:
        theirs, ours = state["config"].get(key), getattr(config, key)
        if theirs is not None and theirs != ours:
            flag = "--" + key.replace("_", "-")
            raise ConfigError(
                f"--continue: {init} was trained with {key} = {theirs!r}, this run has "
                f"{ours!r}: pass {flag} {theirs} to go on with its schedule (or start a new "
                "schedule with --init and no --continue)"
            )


def continue_from(learner: Learner, path: str | os.PathLike[str]) -> None:
    """Go on where an export's run stopped (its networks are loaded already: init_nets): Adam's
    state of the networks this learner trains, and the exploration schedules where the export
    left them."""
    ck, state = Learner.read_state(path)
    learner.load_optimisers(ck, state)
    sched = state["schedule"]
    learner.extra["explore_from"] = int(sched["grasp"])
    learner.extra["blow_explore_from"] = int(sched["blow"])

"""The actor's side of learning: networks turned into actions (eps-greedy), and the labelled
transitions an episode yields for the learner's replays.

Usage::

    nets = make_nets("dextairity")                          # {"grasp": GraspNet, "blow": BlowNet}
    policy = LearnedPolicy("dextairity", nets, stage="both", eps={"grasp": 0.5, "blow": 0.3})
    samples = []
    run_episode(env, "dextairity", policy, seed,
                on_transition=lambda *t: samples.extend(policy.samples(*t)))
    # samples: [Sample("blow", {...}), ..., Sample("grasp", {...})] for Learner.insert

Which networks act and learn, per method and stage:

| method | stage | acts (learned) | heuristic | learns |
|---|---|---|---|---|
| dextairity | grasp | grasp | fixed blow | grasp |
| dextairity | blow | blow | heuristic grasp | blow |
| dextairity | both | grasp, blow | - | grasp, blow |
| flingbot-plus | - | grasp (edge-coincident, then fling) | - | grasp |
| flingbot | - | fling (centre, angle, width) | - | fling |
| pick-place | - | pick (point, drag direction) | - | pick |

Decoding masks invalid actions before the argmax: pixels off the cloth, then candidates the
environment refuses (``env.check``: no grasp there, unreachable points), best first. Blow
candidates are sampled in [-1, 1]^2 and scaled by the environment's action spec.
"""

from __future__ import annotations

import math
from dataclasses import replace

import cv2
import numpy as np
import numpy.typing as npt
import torch

from shared.envs.contract import Environment, Fling, Grasp, Observation, PickPlace
from shared.envs.episode import Decision
from shared.envs.unfold import width_grasps_on_cloth
from shared.policies.heuristic import HeuristicPolicy
from shared.policies.nets import (
    DEFAULT_BLOCKS,
    DEFAULT_WIDTH,
    FLING_WIDTHS,
    PICK_DISTANCE,
    BlowNet,
    FlingNet,
    GraspNet,
    PickPlaceNet,
)
from shared.schema.messages import Sample

STAGES = ("grasp", "blow", "both", "bag")
"""``bag``: dextairity on a bag cell (shared.envs.bag): the bag network, on the top camera's
heights with the (p_y, p_z, r_x) action, binary cross-entropy on whether the bag opened."""
LEARNED_METHODS = ("dextairity", "flingbot-plus", "flingbot", "pick-place")
BLOW_CANDIDATES = 64
"""The paper's M: candidate blow actions scored per decision."""
MAX_DECODE_TRIES = 1024
"""Best-first candidates tried before a decision gives up (all unreachable). A trained grasp
net's best values cluster: on a spread large-rect cloth the first executable candidate was
rank 125 (its betters: one arm out of reach), so 64 tries ended 8 of 50 evaluation episodes
early. A check costs ~0.4 ms, so the worst case is ~0.4 s per decision."""


def check_stage(method: str, stage: str) -> None:
    if method not in LEARNED_METHODS:
        raise ValueError(f"method = {method!r}: expected one of {list(LEARNED_METHODS)} to learn")
    if stage not in STAGES:
        raise ValueError(f"stage = {stage!r}: expected one of {list(STAGES)}")
    if stage == "bag" and method != "dextairity":
        raise ValueError(f"stage = 'bag' with method = {method!r}: the bag network is "
                         "dextairity's (method dextairity)")  # fmt: skip


def learned_nets(method: str, stage: str = "both") -> tuple[str, ...]:
    """Names of the networks that act and learn for ``method`` at ``stage``."""
    check_stage(method, stage)
    if method == "dextairity":
        return {"grasp": ("grasp",), "blow": ("blow",), "both": ("grasp", "blow"),
                "bag": ("bag",)}[stage]  # fmt: skip
    return {"flingbot-plus": ("grasp",), "flingbot": ("fling",), "pick-place": ("pick",)}[method]


def make_nets(
    method: str, width: int = DEFAULT_WIDTH, blocks: int = DEFAULT_BLOCKS, stage: str = "both"
) -> dict[str, torch.nn.Module]:
    """Every network ``method`` has on a cloth (all its stages), or at stage ``bag`` the bag
    network (``width`` and ``blocks`` are the cloth FCN's: the bag network has its own)."""
    check_stage(method, stage)
    if stage == "bag":
        from shared.policies.bag import bag_net

        return {"bag": bag_net()}
    if method == "dextairity":
        return {"grasp": GraspNet(width, blocks), "blow": BlowNet()}
    if method == "flingbot-plus":
        return {"grasp": GraspNet(width, blocks)}
    if method == "flingbot":
        return {"fling": FlingNet(width, blocks)}
    return {"pick": PickPlaceNet(width, blocks)}


def arch_of(nets: dict[str, torch.nn.Module], width: int, blocks: int) -> dict:
    """The architecture a Weights message carries: the FCN's ``width`` and ``blocks`` and
    each network's input image side."""
    images = {
        n: int(net.image if isinstance(net, BlowNet) else net.config.image)
        for n, net in nets.items()
    }
    return {"width": int(width), "blocks": int(blocks), "images": dict(sorted(images.items()))}


def image_tensor(rgb: npt.NDArray[np.uint8], side: int | None = None) -> torch.Tensor:
    """(H, W, 3) uint8 -> (1, 3, side, side) float in [0, 1] (area-resized when side is given)."""
    if side is not None:
        rgb = resized(rgb, side)
    return torch.from_numpy(np.ascontiguousarray(rgb)).permute(2, 0, 1)[None].float() / 255.0


def resized(rgb: npt.NDArray[np.uint8], side: int) -> npt.NDArray[np.uint8]:
    if rgb.shape[0] == side:
        return np.ascontiguousarray(rgb)
    return cv2.resize(rgb, (side, side), interpolation=cv2.INTER_AREA)


def best_first(values: npt.NDArray[np.float32], valid: npt.NDArray[np.bool_], n: int):
    """Up to n multi-indices of the largest valid values, largest first."""
    flat = np.where(valid, values, -np.inf).ravel()
    n = min(n, int(valid.sum()))
    if n == 0:
        return []
    top = np.argpartition(-flat, n - 1)[:n]
    top = top[np.argsort(-flat[top], kind="stable")]
    return [np.unravel_index(int(i), values.shape) for i in top]


def decode_grasp(
    values: npt.NDArray[np.float32], obs: Observation, env: Environment, angles: npt.NDArray
) -> Decision | None:
    """The best (rotation, pixel) of a (R, H, W) value map whose edge-coincident grasp exists
    and which the cell can reach; None when no candidate qualifies."""
    valid = np.broadcast_to(obs.mask, values.shape)
    for k, v, u in best_first(values, valid, MAX_DECODE_TRIES):
        action = Grasp((float(u), float(v)), float(angles[k]))
        if env.check(action) is None:
            return Decision(action, {"k": int(k), "u": int(u), "v": int(v)})
    return None


def _map_info(values: npt.NDArray[np.float32], rec: dict[str, int], explore: bool) -> dict:
    """What a viewer shows of a value-map decision: the chosen rotation's (and width's) map and
    the chosen pixel's value; an exploring one only says so (its map is noise)."""
    if explore:
        return {"policy": "explore"}
    m = values[rec["k"], rec["s"]] if "s" in rec else values[rec["k"]]
    return {"policy": "learned", "values": m, "predicted": float(m[rec["v"], rec["u"]])}


class LearnedPolicy(HeuristicPolicy):
    """eps-greedy over the learned networks of ``method`` at ``stage`` (see the module table);
    the rest is the heuristic policy. ``eps`` maps a network name to its exploration rate.
    ``stop``: end an episode when the grasp (fling, pick) network predicts the coverage after
    the next step below the current one (shared.envs.episode.stop_reason)."""

    def __init__(
        self,
        method: str,
        nets: dict[str, torch.nn.Module],
        stage: str = "both",
        eps: dict[str, float] | None = None,
        stop: bool = False,
    ) -> None:
        super().__init__(method)
        self.stop = stop
        self.nets = nets
        self.stage = stage
        self.active = learned_nets(method, stage)
        missing = [n for n in self.active if n not in nets]
        if missing:
            raise ValueError(f"networks {missing} missing for {method} at stage {stage!r}")
        self.eps = {n: 0.0 for n in self.active} | (eps or {})

    def _explore(self, net: str, rng: np.random.Generator) -> bool:
        return float(rng.random()) < self.eps[net]

    def bag_blow(self, env: Environment, obs: Observation, rng: np.random.Generator) -> Decision:
        """A bag cell's blow: the bag network's choice among 64 candidates, eps-greedy."""
        from shared.policies.bag import BagPolicy

        if "bag" not in self.active:
            raise ValueError(f"a bag blow needs stage 'bag' (this policy is {self.stage!r})")
        return BagPolicy(self.nets["bag"], self.eps["bag"]).bag_blow(env, obs, rng)

    # ---------------------------------------------------------------- primitives
    def grasp(
        self, env: Environment, obs: Observation, rng: np.random.Generator
    ) -> Decision | None:
        if "grasp" not in self.active:
            return super().grasp(env, obs, rng)
        net: GraspNet = self.nets["grasp"]
        angles = net.angles().numpy()
        explore = self._explore("grasp", rng)
        if explore:  # random values: a uniform valid action
            values = rng.random((len(angles), *obs.mask.shape)).astype(np.float32)
        else:
            with torch.no_grad():
                values = net(image_tensor(obs.rgb, net.config.image))[0].numpy()
        if values.shape[-2:] != obs.mask.shape:
            raise ValueError(
                f"grasp net image = {values.shape[-1]} px: expected the observation's "
                f"{obs.mask.shape[-1]} px"
            )
        d = decode_grasp(values, obs, env, angles)
        return None if d is None else replace(d, info=_map_info(values, d.record, explore))

    def blow(self, env: Environment, obs: Observation, rng: np.random.Generator) -> Decision:
        if "blow" not in self.active:
            return super().blow(env, obs, rng)
        net: BlowNet = self.nets["blow"]
        cand = rng.uniform(-1.0, 1.0, size=(BLOW_CANDIDATES, 2)).astype(np.float32)
        if self._explore("blow", rng):
            a, info = cand[0], {"policy": "explore"}
        else:
            with torch.no_grad():
                scores = net(image_tensor(obs.rgb, net.image), torch.from_numpy(cand)).numpy()
            best = int(np.argmax(scores))
            a = cand[best]
            info = {
                "policy": "learned",
                "candidates": cand,
                "scores": scores.astype(np.float32),
                "predicted": float(scores[best]),
            }
        return Decision(env.action_spec().blow(a), {"a": a.copy()}, info)

    def fling(
        self, env: Environment, obs: Observation, rng: np.random.Generator
    ) -> Decision | None:
        if self.method == "flingbot-plus":
            d = self.grasp(env, obs, rng)
            if d is None:
                return None
            return Decision(Fling(d.action.pixel, d.action.angle), d.record, d.info)
        if "fling" not in self.active:
            return super().fling(env, obs, rng)
        net: FlingNet = self.nets["fling"]
        side, full = net.config.image, obs.mask.shape[0]
        small = cv2.resize(obs.mask.astype(np.uint8), (side, side), cv2.INTER_NEAREST) > 0
        angles = net.angles().numpy()
        explore = self._explore("fling", rng)
        if explore:
            values = rng.random((len(angles), len(FLING_WIDTHS), side, side)).astype(np.float32)
        else:
            with torch.no_grad():
                values = net(image_tensor(obs.rgb, side))[0].numpy()  # (R, S, h, w)
        scale = full / side
        grid = (np.mgrid[0:side, 0:side][::-1].transpose(1, 2, 0) + 0.5) * scale  # (v, u) -> (u, v)
        # Only where both grippers land on the cloth (FlingBot's valid actions): a tight pile
        # has none at the wide widths a net's best values can all be at.
        ends = width_grasps_on_cloth(env.camera, obs.mask, grid, angles, FLING_WIDTHS)
        cands = best_first(values, small & ends, MAX_DECODE_TRIES)
        for k, s, v, u in cands:
            centre = (float(grid[v, u, 0]), float(grid[v, u, 1]))  # the centre ends were tested at
            action = Fling(centre, float(angles[k]), FLING_WIDTHS[int(s)])
            if env.check(action) is None:
                rec = {"k": int(k), "s": int(s), "u": int(u), "v": int(v)}
                return Decision(action, rec, _map_info(values, rec, explore))
        return None

    def pick_place(
        self, env: Environment, obs: Observation, rng: np.random.Generator
    ) -> Decision | None:
        if "pick" not in self.active:
            return super().pick_place(env, obs, rng)
        net: PickPlaceNet = self.nets["pick"]
        angles = net.angles().numpy()
        explore = self._explore("pick", rng)
        if explore:
            values = rng.random((len(angles), *obs.mask.shape)).astype(np.float32)
        else:
            with torch.no_grad():
                values = net(image_tensor(obs.rgb, net.config.image))[0].numpy()
        cands = best_first(values, np.broadcast_to(obs.mask, values.shape), MAX_DECODE_TRIES)
        r = obs.mask.shape[0]
        step = PICK_DISTANCE / env.camera.top_pixel_size
        for k, v, u in cands:
            a = float(angles[k])
            pu = float(np.clip(u + 0.5 + step * math.cos(a), 0, r - 1))
            pv = float(np.clip(v + 0.5 + step * math.sin(a), 0, r - 1))
            action = PickPlace((float(u), float(v)), (pu, pv))
            if env.check(action) is None:
                rec = {"k": int(k), "u": int(u), "v": int(v)}
                return Decision(action, rec, _map_info(values, rec, explore))
        return None

    # ---------------------------------------------------------------- transitions
    def samples(self, kind: str, obs: Observation, d: Decision, target: float) -> list[Sample]:
        """The replay entries of one transition (none for heuristic actions or inactive nets)."""
        if d.record is None:
            return []
        if kind == "bag":  # the heights the network saw, its normalised action, opened or not
            if "bag" not in self.active:
                return []
            return [Sample("bag", {"image": np.asarray(d.record["heights"], np.float32),
                                   "a": np.asarray(d.record["a"], np.float32),
                                   "target": np.float32(target)})]  # fmt: skip
        net = {"grasp": "grasp", "blow": "blow", "fling": "fling", "pick": "pick"}[kind]
        if self.method == "flingbot-plus" and kind == "fling":
            net = "grasp"
        if net not in self.active:
            return []
        side = self.nets[net].image if net == "blow" else self.nets[net].config.image
        fields = {"image": resized(obs.rgb, side), "target": np.float32(target)}
        for key, val in d.record.items():
            fields[key] = np.asarray(val, np.float32 if key == "a" else np.int64)
        return [Sample(net, fields)]

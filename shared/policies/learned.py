"""The actor's side of learning: networks turned into actions (eps-greedy), and the labelled
transitions an episode yields for the learner's replays.

Usage::

    nets = make_nets("dextairity")                          # {"grasp": GraspNet, "blow": BlowNet}
    policy = LearnedPolicy("dextairity", nets, stage="both", eps={"grasp": 0.5, "blow": 0.3})
    samples = []
    run_episode("dextairity", "normal-rect", seed, policy=policy,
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
cell rejects (unreachable grasp points), best first.
"""

from __future__ import annotations

import math
from dataclasses import replace

import cv2
import numpy as np
import numpy.typing as npt
import torch

from shared.envs.episode import Decision, HeuristicPolicy
from shared.envs.unfold import BLOW_PX, BLOW_RZ, Observation, UnfoldEnv
from shared.policies.nets import (
    FLING_WIDTHS,
    PICK_DISTANCE,
    BlowNet,
    FlingNet,
    GraspNet,
    PickPlaceNet,
)
from shared.schema.messages import Sample

STAGES = ("grasp", "blow", "both")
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


def learned_nets(method: str, stage: str = "both") -> tuple[str, ...]:
    """Names of the networks that act and learn for ``method`` at ``stage``."""
    check_stage(method, stage)
    if method == "dextairity":
        return {"grasp": ("grasp",), "blow": ("blow",), "both": ("grasp", "blow")}[stage]
    return {"flingbot-plus": ("grasp",), "flingbot": ("fling",), "pick-place": ("pick",)}[method]


def make_nets(method: str, width: int = 32, blocks: int = 2) -> dict[str, torch.nn.Module]:
    """Every network ``method`` has (all stages)."""
    check_stage(method, "both")
    if method == "dextairity":
        return {"grasp": GraspNet(width, blocks), "blow": BlowNet()}
    if method == "flingbot-plus":
        return {"grasp": GraspNet(width, blocks)}
    if method == "flingbot":
        return {"fling": FlingNet(width, blocks)}
    return {"pick": PickPlaceNet(width, blocks)}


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
    values: npt.NDArray[np.float32], obs: Observation, env: UnfoldEnv, angles: npt.NDArray
) -> Decision | None:
    """The best (rotation, pixel) of a (R, H, W) value map whose edge-coincident grasp exists
    and which the cell can reach; None when no candidate qualifies."""
    valid = np.broadcast_to(obs.mask, values.shape)
    for k, v, u in best_first(values, valid, MAX_DECODE_TRIES):
        angle = float(angles[k])
        if not env.check_grasp((u, v), angle, obs=obs):
            return Decision(((float(u), float(v)), angle), {"k": int(k), "u": int(u), "v": int(v)})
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

    # ---------------------------------------------------------------- primitives
    def grasp(self, env: UnfoldEnv, obs: Observation, rng: np.random.Generator) -> Decision | None:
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

    def blow(self, env: UnfoldEnv, obs: Observation, rng: np.random.Generator) -> Decision:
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
        action = (float(a[0]) * BLOW_PX, float(a[1]) * BLOW_RZ)
        return Decision(action, {"a": a.copy()}, info)

    def fling(self, env: UnfoldEnv, obs: Observation, rng: np.random.Generator) -> Decision | None:
        if self.method == "flingbot-plus":
            d = self.grasp(env, obs, rng)
            return None if d is None else Decision((*d.action, None), d.record, d.info)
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
        cands = best_first(values, np.broadcast_to(small, values.shape), MAX_DECODE_TRIES)
        scale = full / side
        for k, s, v, u in cands:
            centre = ((u + 0.5) * scale, (v + 0.5) * scale)
            angle, width = float(angles[k]), FLING_WIDTHS[int(s)]
            if not env.check_grasp(centre, angle, width, obs=obs):
                rec = {"k": int(k), "s": int(s), "u": int(u), "v": int(v)}
                return Decision((centre, angle, width), rec, _map_info(values, rec, explore))
        return None

    def pick_place(
        self, env: UnfoldEnv, obs: Observation, rng: np.random.Generator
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
        step = PICK_DISTANCE / env.cams.top_pixel_size
        for k, v, u in cands:
            a = float(angles[k])
            pu = float(np.clip(u + 0.5 + step * math.cos(a), 0, r - 1))
            pv = float(np.clip(v + 0.5 + step * math.sin(a), 0, r - 1))
            p_from = env.cams.top_pixel_to_point(int(u), int(v), obs.depth)
            to = env.cams.top_pixel_to_world([pu, pv])
            p_to = np.array([to[0], to[1], 0.02])
            ok = not (env.cell.check_pick(p_from) or env.cell.check_pick(p_to))
            if ok:
                rec = {"k": int(k), "u": int(u), "v": int(v)}
                info = _map_info(values, rec, explore)
                return Decision(((float(u), float(v)), (pu, pv)), rec, info)
        return None

    # ---------------------------------------------------------------- transitions
    def samples(self, kind: str, obs: Observation, d: Decision, target: float) -> list[Sample]:
        """The replay entries of one transition (none for heuristic actions or inactive nets)."""
        if d.record is None:
            return []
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

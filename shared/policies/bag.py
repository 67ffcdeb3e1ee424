"""The learned bag-opening blow (the paper's section IV-D): the blow network on the top
camera's heights, the action (p_y, p_z, r_x), a logit of the bag being open after the blow.

Usage::

    net = bag_net()
    policy = BagPolicy(net, eps=0.1)                 # M = 64 random candidates, the best
    decision = policy.bag_blow(env, obs, rng)        # env: a bag cell (shared.envs.bag.BagEnv)

Actions are normalised to [-1, 1]^3 over the cell's blow box for the network
(``ActionSpec.bag_normalised`` and ``bag_blow``). Exploration: with probability ``eps`` a
uniformly random pose.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
import torch

from shared.envs.bag import heights
from shared.envs.contract import Environment, Observation
from shared.envs.episode import Decision
from shared.policies.nets import BlowNet
from shared.validation import check_range

BAG_IMAGE = 64
"""Side of the height image the network sees (``shared.envs.bag.TOP_VIEW``)."""
CANDIDATES = 64
"""The paper's M: candidate poses scored per blow."""
HEIGHT_SCALE = 1.0
"""Heights (m) are divided by this for the network (the bag hangs below 1 m)."""


BAG_WIDTH = 16
"""Channels of the bag network's encoder (what the services train; `bag train --width`)."""


def bag_net(width: int = BAG_WIDTH) -> BlowNet:
    """The bag network: ``BlowNet`` on one height channel with the three-number action."""
    return BlowNet(image=BAG_IMAGE, width=width, channels=1, actions=3)


def depth_tensor(h: npt.NDArray[np.float32]) -> torch.Tensor:
    """(S, S) heights in m -> (1, 1, S, S) network input (or (B, S, S) -> (B, 1, S, S))."""
    t = torch.from_numpy(np.ascontiguousarray(h, np.float32) / HEIGHT_SCALE)
    return t[None, None] if t.ndim == 2 else t[:, None]


class BagPolicy:
    """Before each blow: ``candidates`` random normalised poses scored by the network, the
    best executed (or, with probability ``eps``, a random one)."""

    def __init__(self, net: BlowNet, eps: float = 0.0, candidates: int = CANDIDATES) -> None:
        check_range("eps", eps, lo=0.0, hi=1.0)
        check_range("candidates", candidates, lo=1, hi=100_000)
        self.net, self.eps, self.candidates = net, float(eps), int(candidates)

    def bag_blow(self, env: Environment, obs: Observation, rng: np.random.Generator) -> Decision:
        """The blow, with what a learner keeps (``record``: the normalised action and the
        heights it was chosen on) and what a viewer shows (``info``: the policy, the
        candidates and their scores, the predicted probability of opening)."""
        spec = env.action_spec()
        h = heights(obs, env.camera)
        cands = rng.uniform(-1.0, 1.0, (self.candidates, 3)).astype(np.float32)
        if rng.random() < self.eps:
            k = _first_accepted(env, spec, cands, range(len(cands)))
            rec = {"a": cands[k].copy(), "heights": h}
            return Decision(spec.bag_blow(cands[k]), rec, {"policy": "explore"})
        with torch.no_grad():
            scores = self.net(depth_tensor(h), torch.from_numpy(cands)).numpy().astype(np.float32)
        k = _first_accepted(env, spec, cands, np.argsort(-scores, kind="stable"))
        prob = float(1.0 / (1.0 + np.exp(-scores[k])))
        info = {"policy": "learned", "candidates": cands, "scores": scores, "predicted": prob}
        return Decision(spec.bag_blow(cands[k]), {"a": cands[k].copy(), "heights": h}, info)


def _first_accepted(env: Environment, spec, cands: npt.NDArray, order) -> int:
    """The first candidate in ``order`` the cell can execute (``env.check``: the simulator
    takes every pose of the blow box, a real blower arm not all of them); the first in
    ``order`` when it takes none (its step then says why)."""
    order = list(order)
    for k in order:
        if env.check(spec.bag_blow(cands[k])) is None:
            return int(k)
    return int(order[0])

"""The learned bag-opening blow (the paper's section IV-D): the blow network on the top
camera's depth, the action (p_y, p_z, r_x), a logit of the bag being open after the blow.

Usage::

    net = bag_net()
    policy = BagPolicy(net, eps=0.1)                 # M = 64 random candidates, the best
    action, info = policy.choose(task.observe(), rng)

Actions are normalised to [-1, 1]^3 over ``BLOW_BOX`` for the network (``normalise``,
``denormalise``). Exploration: with probability ``eps`` a uniformly random pose.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
import torch

from shared.policies.nets import BlowNet
from shared.sim.bag import BLOW_BOX, BlowAction
from shared.validation import check_range

BAG_IMAGE = 64
"""Side of the depth image the network sees (``shared.envs.bag.TOP_VIEW``)."""
CANDIDATES = 64
"""The paper's M: candidate poses scored per blow."""
HEIGHT_SCALE = 1.0
"""Heights (m) are divided by this for the network (the bag hangs below 1 m)."""

_LO = np.array([b[0] for b in BLOW_BOX])
_HI = np.array([b[1] for b in BLOW_BOX])


def bag_net(width: int = 16) -> BlowNet:
    """The bag network: ``BlowNet`` on one depth channel with the three-number action."""
    return BlowNet(image=BAG_IMAGE, width=width, channels=1, actions=3)


def normalise(action: tuple[float, float, float] | BlowAction) -> npt.NDArray[np.float32]:
    a = np.asarray(action.as_tuple() if isinstance(action, BlowAction) else action, np.float64)
    return (2.0 * (a - _LO) / (_HI - _LO) - 1.0).astype(np.float32)


def denormalise(a: npt.ArrayLike) -> BlowAction:
    a = np.clip(np.asarray(a, np.float64), -1.0, 1.0)
    p = _LO + (a + 1.0) * 0.5 * (_HI - _LO)
    return BlowAction(float(p[0]), float(p[1]), float(p[2]))


def depth_tensor(heights: npt.NDArray[np.float32]) -> torch.Tensor:
    """(S, S) heights in m -> (1, 1, S, S) network input."""
    return torch.from_numpy(np.ascontiguousarray(heights, np.float32) / HEIGHT_SCALE)[None, None]


class BagPolicy:
    """Before each blow: ``candidates`` random normalised poses scored by the network, the
    best executed (or, with probability ``eps``, a random one)."""

    def __init__(self, net: BlowNet, eps: float = 0.0, candidates: int = CANDIDATES) -> None:
        check_range("eps", eps, lo=0.0, hi=1.0)
        check_range("candidates", candidates, lo=1, hi=100_000)
        self.net, self.eps, self.candidates = net, float(eps), int(candidates)

    def choose(
        self, heights: npt.NDArray[np.float32], rng: np.random.Generator
    ) -> tuple[BlowAction, dict[str, object]]:
        cands = rng.uniform(-1.0, 1.0, (self.candidates, 3)).astype(np.float32)
        if rng.random() < self.eps:
            return denormalise(cands[0]), {"explored": True}
        with torch.no_grad():
            scores = self.net(depth_tensor(heights), torch.from_numpy(cands)).numpy()
        k = int(np.argmax(scores))
        prob = float(1.0 / (1.0 + np.exp(-scores[k])))
        return denormalise(cands[k]), {"explored": False, "p_open": prob}

"""The value networks of every method in the paper's Table I, in plain torch (CPU-first).

Usage::

    grasp = GraspNet()                              # DextAIRity / FlingBot+: 8 rotations
    v = grasp(images)                               # (B, 3, 256, 256) in [0, 1] -> (B, 8, 256, 256)
    blow = BlowNet()
    scores = blow(image, actions)                   # (1, 3, 128, 128), (64, 2) -> (64,)
    fling = FlingNet()                              # FlingBot: 12 rotations x 8 widths
    pick = PickPlaceNet()                           # pick point x 8 drag directions

A rotated value net predicts, for every pixel and every rotation k (angle ``k * span / R``), the
value of acting there at that angle. It rotates the input so that the action's line is
horizontal, runs one fully convolutional network, and rotates the output back, so the same
weights serve every angle (rotating the image rotates the value map: tested).

The fully convolutional network is a small DeepLabv3: a residual backbone with output stride 8
(the last blocks dilated instead of strided) and atrous spatial pyramid pooling, upsampled
bilinearly to the input size. The original used a ResNet-101; ``width`` and ``blocks`` scale it.
Normalisation is GroupNorm (batches of 16 on a CPU are too small for BatchNorm statistics, and
there is no train/eval difference to forget).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from shared.validation import check_range

DEFAULT_WIDTH = 32
"""Channels of the rotated value nets' FCN (every shipped network: 32)."""
DEFAULT_BLOCKS = 2
"""Dilated residual blocks of the FCN (every shipped network: 2)."""


def _norm(c: int) -> nn.GroupNorm:
    return nn.GroupNorm(min(8, c), c)


class ResBlock(nn.Module):
    def __init__(self, cin: int, cout: int, stride: int = 1, dilation: int = 1) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(cin, cout, 3, stride, dilation, dilation, bias=False)
        self.n1 = _norm(cout)
        self.conv2 = nn.Conv2d(cout, cout, 3, 1, dilation, dilation, bias=False)
        self.n2 = _norm(cout)
        self.skip = (
            nn.Sequential(nn.Conv2d(cin, cout, 1, stride, bias=False), _norm(cout))
            if stride != 1 or cin != cout
            else nn.Identity()
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = F.relu(self.n1(self.conv1(x)))
        return F.relu(self.n2(self.conv2(y)) + self.skip(x))


class ASPP(nn.Module):
    """Atrous spatial pyramid pooling: parallel 1x1 and dilated 3x3 convs + image pooling."""

    def __init__(self, cin: int, cout: int, rates: tuple[int, ...]) -> None:
        super().__init__()
        self.branches = nn.ModuleList(
            [nn.Sequential(nn.Conv2d(cin, cout, 1, bias=False), _norm(cout), nn.ReLU())]
            + [
                nn.Sequential(nn.Conv2d(cin, cout, 3, 1, r, r, bias=False), _norm(cout), nn.ReLU())
                for r in rates
            ]
        )
        self.pool = nn.Sequential(nn.Conv2d(cin, cout, 1, bias=False), nn.ReLU())
        self.project = nn.Sequential(
            nn.Conv2d(cout * (len(rates) + 2), cout, 1, bias=False), _norm(cout), nn.ReLU()
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h, w = x.shape[-2:]
        pooled = self.pool(x.mean(dim=(2, 3), keepdim=True)).expand(-1, -1, h, w)
        return self.project(torch.cat([b(x) for b in self.branches] + [pooled], dim=1))


class ValueFCN(nn.Module):
    """DeepLabv3-style fully convolutional net: (B, cin, H, W) -> (B, cout, H, W)."""

    def __init__(
        self,
        cin: int = 3,
        cout: int = 1,
        width: int = DEFAULT_WIDTH,
        blocks: int = DEFAULT_BLOCKS,
        rates: tuple[int, ...] = (2, 4, 6),
    ) -> None:
        super().__init__()
        w = width
        self.stem = nn.Sequential(
            nn.Conv2d(cin, w // 2, 3, 2, 1, bias=False), _norm(w // 2), nn.ReLU()
        )
        layers = [ResBlock(w // 2, w, stride=2), ResBlock(w, 2 * w, stride=2)]
        layers += [ResBlock(2 * w, 2 * w, dilation=2) for _ in range(blocks)]
        self.backbone = nn.Sequential(*layers)
        self.aspp = ASPP(2 * w, w, rates)
        self.head = nn.Conv2d(w, cout, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h, w = x.shape[-2:]
        y = self.head(self.aspp(self.backbone(self.stem(x))))
        return F.interpolate(y, size=(h, w), mode="bilinear", align_corners=False)


def rotate(x: torch.Tensor, angles: torch.Tensor) -> torch.Tensor:
    """Rotate square images (B, C, H, W) about their centres by ``angles`` (B,) radians in the
    image's (u, v) frame: content at direction phi (atan2(dv, du)) moves to phi + angle.
    Outside the image reads 0."""
    c, s = torch.cos(angles), torch.sin(angles)
    zero = torch.zeros_like(c)
    # Output pixel p samples the input at R(-angle) p (normalised coordinates, u = x, v = y).
    theta = torch.stack([torch.stack([c, s, zero], 1), torch.stack([-s, c, zero], 1)], 1)
    grid = F.affine_grid(theta.to(x.dtype), list(x.shape), align_corners=False)
    return F.grid_sample(x, grid, mode="bilinear", padding_mode="zeros", align_corners=False)


@dataclass(frozen=True)
class NetConfig:
    """Size of a rotated value net."""

    rotations: int = 8
    channels: int = 1
    """Values per pixel and rotation (FlingBot: one per grasp width)."""
    span: float = math.pi
    """Angles k * span / rotations, k < rotations (pi: a grasp line; 2 pi: a drag direction)."""
    width: int = DEFAULT_WIDTH
    blocks: int = DEFAULT_BLOCKS
    image: int = 256
    """Side of the square input image in pixels."""

    def __post_init__(self) -> None:
        check_range("NetConfig.rotations", self.rotations, lo=1, hi=64)
        check_range("NetConfig.channels", self.channels, lo=1, hi=64)
        check_range("NetConfig.width", self.width, lo=8, hi=512)
        check_range("NetConfig.blocks", self.blocks, lo=0, hi=32)
        check_range("NetConfig.image", self.image, lo=16, hi=2048)
        if self.width % 2:
            raise ValueError(f"NetConfig.width = {self.width}: expected an even number")


class RotatedValueNet(nn.Module):
    """Values per (rotation, channel, pixel) from one FCN shared by all rotations."""

    def __init__(self, config: NetConfig | None = None) -> None:
        super().__init__()
        self.config = config or NetConfig()
        c = self.config
        self.fcn = ValueFCN(3, c.channels, c.width, c.blocks)

    def angles(self) -> torch.Tensor:
        c = self.config
        return torch.arange(c.rotations, dtype=torch.float32) * (c.span / c.rotations)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        """(B, 3, H, W) -> (B, R, H, W) for one channel, else (B, R, C, H, W)."""
        b, _, h, w = images.shape
        r, ch = self.config.rotations, self.config.channels
        a = self.angles().to(images.device).repeat(b)
        x = images.repeat_interleave(r, dim=0)
        y = rotate(self.fcn(rotate(x, -a)), a).reshape(b, r, ch, h, w)
        return y[:, :, 0] if ch == 1 else y

    def value_at(
        self, images: torch.Tensor, k: torch.Tensor, u: torch.Tensor, v: torch.Tensor
    ) -> torch.Tensor:
        """Values (B, C) of rotation k[i] at pixel (u[i], v[i]) of image i: one FCN pass per
        image (what training needs)."""
        a = self.angles().to(images.device)[k]
        y = rotate(self.fcn(rotate(images, -a)), a)
        return y[torch.arange(len(k)), :, v, u]


class GraspNet(RotatedValueNet):
    """DextAIRity's grasp value: predicted coverage after the step (the grasp, its blows and
    the place), per pixel C and angle theta of the edge-coincident grasp (8 rotations over
    [0, pi))."""

    def __init__(
        self, width: int = DEFAULT_WIDTH, blocks: int = DEFAULT_BLOCKS, image: int = 256
    ) -> None:
        super().__init__(NetConfig(8, 1, math.pi, width, blocks, image))


FLING_WIDTHS = tuple(0.2 + 0.1 * i for i in range(8))
"""FlingBot's grasp widths in m, one per scale channel (0.2 ... 0.9)."""


class FlingNet(RotatedValueNet):
    """FlingBot's grasp value: per pixel (the grasp centre), 12 rotations over [0, pi) and 8
    scales (the scale sets the grasp width: FLING_WIDTHS), on a 64 x 64 image."""

    def __init__(
        self, width: int = DEFAULT_WIDTH, blocks: int = DEFAULT_BLOCKS, image: int = 64
    ) -> None:
        super().__init__(NetConfig(12, len(FLING_WIDTHS), math.pi, width, blocks, image))


PICK_DISTANCE = 0.2
"""How far the pick-and-place primitive drags the picked point, m."""


class PickPlaceNet(RotatedValueNet):
    """Pick-and-place value (Lee et al. 2020): per pick pixel and 8 drag directions over
    [0, 2 pi); the place point is PICK_DISTANCE away along the direction."""

    def __init__(
        self, width: int = DEFAULT_WIDTH, blocks: int = DEFAULT_BLOCKS, image: int = 256
    ) -> None:
        super().__init__(NetConfig(8, 1, 2 * math.pi, width, blocks, image))


class BlowNet(nn.Module):
    """DextAIRity's blow value: the coverage after a blow step, from the top-down image and the
    blow action (p_x, r_z normalised to [-1, 1]). The image encoder has normalisation and
    nonlinearities (the original's had none); M candidate actions are scored in one batch.
    The bag task's network is the same with ``channels=1`` (a depth image) and ``actions=3``
    (p_y, p_z, r_x), its output a logit of the bag being open after the blow."""

    def __init__(
        self, image: int = 128, width: int = 16, embed: int = 256, channels: int = 3,
        actions: int = 2,
    ) -> None:  # fmt: skip
        super().__init__()
        check_range("BlowNet.image", image, lo=16, hi=1024)
        check_range("BlowNet.channels", channels, lo=1, hi=16)
        check_range("BlowNet.actions", actions, lo=1, hi=16)
        self.image, self.channels, self.actions = image, channels, actions
        layers: list[nn.Module] = []
        c, cin, side = width, channels, image
        while side > 4:
            layers += [nn.Conv2d(cin, c, 3, 2, 1, bias=False), _norm(c), nn.ReLU()]
            cin, c, side = c, min(2 * c, 128), (side + 1) // 2
        self.encoder = nn.Sequential(*layers, nn.Flatten(), nn.Linear(cin * side * side, embed))
        self.action = nn.Sequential(
            nn.Linear(actions, 128), nn.ReLU(), nn.Linear(128, 128), nn.ReLU(), nn.Linear(128, 128)
        )
        self.head = nn.Sequential(
            nn.ReLU(),
            nn.Linear(embed + 128, 512),
            nn.ReLU(),
            nn.Linear(512, 512),
            nn.ReLU(),
            nn.Linear(512, 1),
        )

    def forward(self, images: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """images (B, C, S, S) and actions (B, A) -> (B,); or one image (1, ...) and M actions
        (M, A) -> (M,), the image encoded once."""
        z = self.encoder(images)
        if z.shape[0] == 1 and actions.shape[0] != 1:
            z = z.expand(actions.shape[0], -1)
        return self.head(torch.cat([z, self.action(actions)], dim=1))[:, 0]

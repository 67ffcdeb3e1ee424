"""Camera frames of a simulated bag for the bridge's bag tests: the simulator's bag
(``shared.sim.bag.BagScene``) hung at a seed's grip, blown at, and rendered through pinhole
camera models placed in a cell (``Cameras.pinhole``): a top RealSense looking down (colour and
depth) and a side camera looking along -x (colour), over a textured table and backdrop; with
what the simulator itself measured at the same moments (the side area, the heights)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from shared.envs.bag import FPS, MEASURE_S, TOP_VIEW, heights
from shared.sim.bag import BagScene, BlowAction, bag_spec
from shared.sim.render import Cameras

ORIGIN = (0.0, 0.05, 0.0)
"""The bag frame's origin in the test cell."""
TOP_K, TOP_SIZE = (600.0, 600.0, 320.0, 240.0), (640, 480)
SIDE_K, SIDE_SIZE = (900.0, 900.0, 320.0, 240.0), (640, 480)
TOP_HEIGHT = 1.8
SIDE_DISTANCE = 2.0


def top_extrinsics() -> np.ndarray:
    """The top camera to the cell: TOP_HEIGHT above the bag frame's origin, looking down (its
    x along the cell's x, its y along -y)."""
    t = np.eye(4)
    t[:3, :3] = np.diag([1.0, -1.0, -1.0])
    t[:3, 3] = (ORIGIN[0], ORIGIN[1], TOP_HEIGHT)
    return t


def side_extrinsics() -> np.ndarray:
    """The side camera to the cell: SIDE_DISTANCE along +x of the bag, 0.45 m up, looking
    along -x (its x along the cell's y, its y down)."""
    t = np.eye(4)
    t[:3, :3] = np.array([[0.0, 0.0, -1.0], [1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    t[:3, 3] = (ORIGIN[0] + SIDE_DISTANCE, ORIGIN[1], 0.45)
    return t


def _pixels(size):
    w, h = size
    return np.meshgrid(np.arange(w), np.arange(h))


def _backdrop(size, rng, tint) -> np.ndarray:
    u, v = _pixels(size)
    shade = 80 + 12 * np.sin(u * 0.05) + 8 * np.cos(v * 0.07)
    img = shade[..., None] * np.asarray(tint)[None, None, :]
    return np.clip(img + rng.normal(0, 2.0, img.shape), 0, 255)


_CAMS = Cameras()


def render_top(x: np.ndarray | None, tri, color, rng) -> tuple[np.ndarray, np.ndarray]:
    """(rgb, depth m) of the top camera: the table (at TOP_HEIGHT along the axis) and the
    bag's mesh ``x`` (cell frame; None: no bag)."""
    img = _backdrop(TOP_SIZE, rng, (1.0, 0.95, 0.8))
    depth = np.full(TOP_SIZE[::-1], TOP_HEIGHT, np.float32)
    if x is not None:
        v = _CAMS.pinhole(x, tri, color, TOP_K, top_extrinsics(), TOP_SIZE)
        img[v.mask] = v.rgb[v.mask]
        depth[v.mask] = v.depth[v.mask]
    return np.clip(img, 0, 255).astype(np.uint8), depth


def render_side(x: np.ndarray | None, tri, color, rng) -> np.ndarray:
    """The side camera's rgb: a backdrop and the bag's mesh ``x`` (cell frame; None: none)."""
    img = _backdrop(SIDE_SIZE, rng, (0.25, 0.75, 0.3))  # a green backdrop behind the bag
    if x is not None:
        v = _CAMS.pinhole(x, tri, color, SIDE_K, side_extrinsics(), SIDE_SIZE)
        img[v.mask] = v.rgb[v.mask]
    return np.clip(img, 0, 255).astype(np.uint8)


@dataclass
class BagRecording:
    """Frames of one episode, in the order the bridge reads them, and the simulator's own
    measurements."""

    seed: int
    side: list[np.ndarray] = field(default_factory=list)
    top: list[tuple[np.ndarray, np.ndarray]] = field(default_factory=list)
    closed_area: float = 0.0
    blow_areas: list[list[float]] = field(default_factory=list)
    """The simulator's side area at every measured frame of each blow, m^2."""
    heights: np.ndarray | None = None
    """The simulator's top heights of the closed bag (``shared.envs.bag.heights``)."""


def record(seed: int, blows: list[BlowAction], bag: str = "bag-train",
           rng_seed: int = 0) -> BagRecording:  # fmt: skip
    """The bag of ``seed`` closed, then each blow of ``blows`` (2 s on, then MEASURE_S at FPS),
    rendered: side frames [no bag, closed, the measured frames of each blow], top frames
    [no bag, closed]."""
    rng = np.random.default_rng(rng_seed)
    sc = BagScene(bag_spec(bag), seed=seed)
    tri, color = sc.sim.triangles(0), sc.spec.color
    o = np.asarray(ORIGIN)
    out = BagRecording(seed)
    out.side.append(render_side(None, tri, color, rng))
    out.side.append(render_side(sc.sim.positions(0) + o, tri, color, rng))
    out.closed_area = sc.side_area()
    out.top = [render_top(None, tri, color, rng), render_top(sc.sim.positions(0) + o, tri, color,
                                                             rng)]  # fmt: skip
    top = Cameras(TOP_VIEW)
    v = top.top(sc.sim.positions(0), tri, color)
    from shared.envs.contract import Observation

    out.heights = heights(Observation(v.rgb, v.depth, v.mask, 0.0), top)
    every = max(1, int(round(1.0 / (FPS * sc.sim.config.dt))))
    for b in blows:
        sc.set_blower(b)
        sc.run(2.0)
        areas = []
        for _ in range(int(round(MEASURE_S * FPS))):
            sc.step(every)
            areas.append(sc.side_area())
            out.side.append(render_side(sc.sim.positions(0) + o, tri, color, rng))
        sc.set_blower(None)
        out.blow_areas.append(areas)
    return out

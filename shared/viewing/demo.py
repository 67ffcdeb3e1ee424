"""``dextairity demo``: one cloth, crumpled, grasped, lifted, stretched, blown flat and placed.

Usage::

    result = run_demo(DemoConfig(asset="xlarge-rect", seed=3, out="demo_out"), progress=True)
    result.coverage          # {"crumpled": 0.41, "lifted": ..., "blow 1": ..., "placed": 0.9}

Writes ``out/frames/NNNNN.png`` (top-down view with the air particles, beside the front view)
every ``frame_every`` physics frames, ``out/demo.gif``, and ``out/coverage.json``. The grasp is
the paper's heuristic (the farthest of 100 random pairs of cloth pixels); stretching uses only
the front camera (widen until the held edge is straight), as the real robot does; the blower
stays in the middle facing forward (the paper's fixed blow).
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw
from tqdm import tqdm

from shared.envs.cell import GRIPPER_LINE_Y
from shared.envs.episode import NUM_BLOWS
from shared.envs.sensing import heuristic_grasp_points, top_edge_sag
from shared.envs.unfold import ARM_SPEED, BLOW_FRAMES, HOLD_HEIGHT, LIFT_HEIGHT, MAX_WIDTH
from shared.sim import scenes
from shared.sim.catalog import ASSET_KINDS, CONTACT_AUTO, named_asset, task_contact
from shared.sim.cloth import ClothSim
from shared.sim.config import AirConfig, SimConfig
from shared.sim.coverage import CoverageMeter
from shared.sim.crumple import crumple
from shared.sim.render import Cameras
from shared.validation import check_range


@dataclass(frozen=True)
class DemoConfig:
    """What the demo runs."""

    asset: str = "xlarge-rect"
    """One of ASSET_KINDS."""
    seed: int = 0
    """Seed of the cloth's size, fabric and colour and of its crumpling."""
    out: str = "demo_out"
    """Output folder."""
    resolution: int = 40
    """Particles along the cloth's longest edge."""
    thrust_n: float | None = None
    """Jet thrust in N (None: AirConfig's default)."""
    gif: bool = True
    """Also write demo.gif."""
    frame_every: int = 5
    """Physics frames between written images (5 = 20 images per simulated second)."""
    contact: str = CONTACT_AUTO
    """The simulator's self-collision model (SimConfig.contact); ``"auto"``: the asset's
    (``task_contact``), stored resolved."""

    def __post_init__(self) -> None:
        if self.asset not in ASSET_KINDS:
            raise ValueError(f"asset = {self.asset!r}: expected one of {list(ASSET_KINDS)}")
        check_range("resolution", self.resolution, lo=16, hi=200)
        check_range("frame_every", self.frame_every, lo=1, hi=1000)
        if self.thrust_n is not None:
            check_range("thrust_n", self.thrust_n, lo=0.0, hi=1000.0)
        object.__setattr__(self, "contact", task_contact(self.asset, self.contact))


@dataclass
class DemoResult:
    """What the demo did."""

    config: DemoConfig
    coverage: dict[str, float] = field(default_factory=dict)
    """Coverage after each phase, in order."""
    frames: int = 0
    """Images written."""
    sim_seconds: float = 0.0
    out: str = ""

    def summary(self) -> dict[str, object]:
        return {
            "asset": self.config.asset,
            "seed": self.config.seed,
            "out": self.out,
            "frames": self.frames,
            "sim_seconds": round(self.sim_seconds, 2),
            "coverage": {k: round(v, 3) for k, v in self.coverage.items()},
        }


class _Film:
    """Writes an image every few physics frames and keeps small copies for the GIF."""

    def __init__(self, sim: ClothSim, out: Path, every: int, keep_gif: bool) -> None:
        self.sim, self.every, self.keep_gif = sim, every, keep_gif
        self.cams = Cameras()
        self.dir = out / "frames"
        self.dir.mkdir(parents=True, exist_ok=True)
        for old in self.dir.glob("*.png"):
            old.unlink()
        self.count = 0
        self.tick = 0
        self.caption = ""
        self.gif: list[Image.Image] = []

    def __call__(self) -> None:
        self.tick += 1
        if self.tick % self.every == 0:
            self.shoot()

    def shoot(self) -> None:
        sim = self.sim
        x, tri, color = sim.positions(0), sim.triangles(0), sim.assets[0].color
        top = self.cams.top(x, tri, color).rgb.copy()
        air = sim.air_particles(0)
        if len(air):
            uv = self.cams.world_to_top_pixel(air[:, :2]).astype(int)
            ok = (
                (uv[:, 0] >= 0)
                & (uv[:, 0] < top.shape[1])
                & (uv[:, 1] >= 0)
                & (uv[:, 1] < top.shape[0])
            )
            top[uv[ok, 1], uv[ok, 0]] = (150, 220, 255)
        front = self.cams.front(x, tri, color).rgb
        canvas = np.zeros((top.shape[0], top.shape[1] + front.shape[1], 3), np.uint8)
        canvas[:, : top.shape[1]] = top
        canvas[: front.shape[0], top.shape[1] :] = front
        img = Image.fromarray(canvas)
        ImageDraw.Draw(img).text((4, 4), self.caption, fill=(255, 255, 255))
        self.count += 1
        img.save(self.dir / f"{self.count:05d}.png")
        if self.keep_gif and self.count % 2 == 0:
            self.gif.append(img.resize((img.width // 2, img.height // 2)))


def run_demo(cfg: DemoConfig, progress: bool = True) -> DemoResult:
    """Run the demo (see the module docstring); returns the coverage after each phase."""
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    asset = named_asset(cfg.asset, cfg.seed, cfg.resolution)
    air = AirConfig() if cfg.thrust_n is None else AirConfig(thrust_n=cfg.thrust_n)
    sim = ClothSim([asset], SimConfig(contact=cfg.contact), air, seeds=[cfg.seed])
    film = _Film(sim, out, cfg.frame_every, cfg.gif)
    meter = CoverageMeter()
    result = DemoResult(config=cfg, out=str(out))
    rng = np.random.default_rng(cfg.seed + 1)
    steps = (
        ["crumple", "grasp", "lift", "stretch", "lower"]
        + [f"blow {k + 1}" for k in range(NUM_BLOWS)]
        + ["place"]
    )
    bar = tqdm(steps, desc="demo", unit="phase", disable=not progress)

    def mark(name: str) -> None:
        cov = meter.coverage(sim.positions(0), sim.triangles(0), asset.flat_area)
        result.coverage[name] = cov
        film.caption = f"{asset.name} seed {cfg.seed} | {name}: coverage {cov:.2f}"
        film.shoot()
        bar.set_postfix_str(f"{name} {cov:.2f}")
        bar.update(1)

    try:
        crumple(sim, [cfg.seed])
        mark("crumpled")
        pts = heuristic_grasp_points(film.cams, sim, rng)
        held = [sim.grasp(0, g, p, radius=0.03) for g, p in enumerate(pts or [])]
        if pts is None or min(held, default=0) == 0:
            raise RuntimeError("demo: the grasp missed the cloth")
        mark("grasped")
        # Lift both points straight up, then carry them onto the grippers' line.
        up = {
            g: sim.gripper_position(0, g) + (0, 0, LIFT_HEIGHT - sim.gripper_position(0, g)[2])
            for g in range(2)
        }
        scenes.move_grippers(sim, 0, up, ARM_SPEED, film)
        p0, p1 = sim.gripper_position(0, 0), sim.gripper_position(0, 1)
        half = 0.5 * min(float(np.linalg.norm((p1 - p0)[:2])), MAX_WIDTH)
        left, right = (0, 1) if p0[0] <= p1[0] else (1, 0)

        def hold_at(half: float, y: float, z: float, speed: float) -> None:
            """Both grippers to (+-half, y, z), symmetric about x = 0."""
            scenes.move_grippers(sim, 0, {left: (-half, y, z), right: (half, y, z)}, speed, film)

        hold_at(half, GRIPPER_LINE_Y, LIFT_HEIGHT, ARM_SPEED)
        mark("lifted")
        # Stretch with the front camera: widen 2 cm at a time until the top edge is straight.
        while half < 0.5 * MAX_WIDTH and top_edge_sag(film.cams, sim) > 0.015:
            half = min(half + 0.01, 0.5 * MAX_WIDTH)
            hold_at(half, GRIPPER_LINE_Y, LIFT_HEIGHT, 0.2)
        sim.step(20)
        mark("stretched")
        hold_at(half, GRIPPER_LINE_Y, HOLD_HEIGHT, ARM_SPEED)
        mark("lowered")
        scenes.aim_blower(sim, 0, x=0.0, yaw=0.0)
        for k in range(NUM_BLOWS):
            for _ in range(BLOW_FRAMES):
                sim.step()
                film()
            mark(f"blow {k + 1}")
        sim.set_blower(0, on=False)
        # Place: lower to 2 cm while moving 5 cm forward, release, settle.
        hold_at(half, GRIPPER_LINE_Y + 0.05, 0.02, ARM_SPEED)
        for g in range(2):
            sim.release(0, g)
        for _ in range(300):
            sim.step()
            film()
            if sim.kinetic_speed(0) < 0.01:
                break
        mark("placed")
    finally:
        bar.close()
    result.frames = film.count
    result.sim_seconds = float(sim.frame[0]) * sim.config.dt
    if cfg.gif and film.gif:
        film.gif[0].save(
            out / "demo.gif",
            save_all=True,
            append_images=film.gif[1:],
            duration=int(1000 * cfg.frame_every * 2 * sim.config.dt),
            loop=0,
        )
    (out / "coverage.json").write_text(
        json.dumps(
            {
                "config": asdict(cfg),
                "coverage": result.coverage,
                "flat_area_m2": asset.flat_area,
                "mass_kg": asset.mass,
                "sim_seconds": result.sim_seconds,
            },
            indent=2,
        )
    )
    return result

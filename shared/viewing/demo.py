"""``dextairity demo``: one cloth, crumpled, grasped, lifted, stretched, blown flat and placed.

Usage::

    result = run_demo(DemoConfig(env=EnvConfig(task="xlarge-rect"), seed=3, out="demo_out"))
    result.coverage          # {"crumpled": 0.41, "grasped": ..., "blow 1": ..., "placed": 0.9}

One interaction step of ``dextairity-fixed`` on the simulated cell (``UnfoldEnv``), filmed:
writes ``out/frames/NNNNN.png`` (top-down view with the air particles, beside the front view)
every ``frame_every`` physics frames, ``out/demo.gif``, and ``out/coverage.json``. The grasp is
the paper's heuristic (the farthest of 100 random pairs of cloth pixels that the arms can
reach); stretching uses only the front camera (widen until the held edge is straight), as the
real robot does; the blower stays in the middle facing forward (the paper's fixed blow).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw
from tqdm import tqdm

from shared.envs.config import NUM_BLOWS, EnvConfig
from shared.envs.contract import Blow, Place
from shared.options import Command, config_dict, nested, opt, quiet_flag
from shared.sim.cloth import ClothSim
from shared.sim.render import Cameras
from shared.validation import ConfigError, check_range


@dataclass(frozen=True)
class DemoConfig:
    """What the demo runs."""

    env: EnvConfig = nested(EnvConfig, task="xlarge-rect")
    seed: int = opt(0)
    """Seed of the cloth's size, fabric and colour and of its crumpling."""
    out: str = opt("demo_out")
    """Output folder."""
    gif: bool = opt(True)
    """Also write demo.gif."""
    frame_every: int = opt(5)
    """Physics frames between written images (5 = 20 images per simulated second)."""

    def __post_init__(self) -> None:
        check_range("seed", self.seed, lo=0)
        check_range("frame_every", self.frame_every, lo=1, hi=1000)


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
            "task": self.config.env.task,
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
    from shared.envs.unfold import UnfoldEnv
    from shared.policies.heuristic import HeuristicPolicy

    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    env = UnfoldEnv(cfg.env)
    film: _Film | None = None
    result = DemoResult(config=cfg, out=str(out))
    phases = ["crumpled", "grasped"] + [f"blow {k + 1}" for k in range(NUM_BLOWS)] + ["placed"]
    bar = tqdm(phases, desc="demo", unit="phase", disable=not progress)

    def mark(name: str, cov: float) -> None:
        result.coverage[name] = cov
        film.caption = f"{cfg.env.task} seed {cfg.seed} | {name}: coverage {cov:.2f}"
        film.shoot()
        bar.set_postfix_str(f"{name} {cov:.2f}")
        bar.update(1)

    try:
        obs = env.reset(cfg.seed)
        film = _Film(env.sim, out, cfg.frame_every, cfg.gif)
        env.on_frame = film
        mark("crumpled", obs.coverage)
        d = HeuristicPolicy("dextairity-fixed").grasp(env, obs, np.random.default_rng(cfg.seed + 1))
        if d is None:
            raise ConfigError(f"demo: no grasp the arms can reach on seed {cfg.seed}; try another")
        film.caption = f"{cfg.env.task} seed {cfg.seed} | grasp, lift, stretch"
        res = env.step(d.action)
        if not res.ok:
            raise ConfigError(f"demo: the grasp was refused ({res.refused}); try another seed")
        mark("grasped", res.coverage)
        for k in range(NUM_BLOWS):
            mark(f"blow {k + 1}", env.step(Blow(0.0, 0.0)).coverage)
        mark("placed", env.step(Place()).coverage)
        result.sim_seconds = float(env.sim.frame[0]) * env.sim.config.dt
        flat_area, mass = env.asset.flat_area, env.asset.mass
    finally:
        bar.close()
        env.close()
    result.frames = film.count
    if cfg.gif and film.gif:
        film.gif[0].save(
            out / "demo.gif",
            save_all=True,
            append_images=film.gif[1:],
            duration=int(1000 * cfg.frame_every * 2 * 0.01),
            loop=0,
        )
    (out / "coverage.json").write_text(
        json.dumps(
            {
                "config": config_dict(cfg),
                "coverage": result.coverage,
                "flat_area_m2": flat_area,
                "mass_kg": mass,
                "sim_seconds": result.sim_seconds,
            },
            indent=2,
        )
    )
    return result


def main(cfg: DemoConfig, args) -> int:
    result = run_demo(cfg, progress=not args.quiet)
    print(json.dumps(result.summary(), indent=2))
    return 0


COMMAND = Command(
    "demo",
    "crumple a cloth, grasp it, blow it flat, place it; writes frames and coverage",
    DemoConfig,
    main,
    description="Crumple a cloth, grasp two points, lift and stretch it, blow at it, place it; "
    "write top-down PNG frames, a GIF and the coverage after each phase.",
    extra=quiet_flag,
)

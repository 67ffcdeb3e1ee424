"""A second implementation of the environment contract: a cloth that plays back recorded
observations (no simulator). It shows the contract is all a policy and the actor loop need.

Usage::

    frames = recorded_frames(path)                       # or synthetic_frames()
    env = ScriptedCloth(frames)                          # cell=Cell() checks the arms' reach
    obs = env.reset(seed=0)

Each executed action moves to the next recorded observation (the last one repeats); a refused
one changes nothing. Grasps are checked on the current observation's mask and depth like the
simulated cell's (edge-coincident points, the arms' reach when a cell is given).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from shared.envs.contract import (
    Action,
    ActionSpec,
    ArraySpec,
    Blow,
    Environment,
    Fling,
    Grasp,
    Observation,
    ObservationSpec,
    PickPlace,
    Place,
    StepResult,
)
from shared.envs.grasp import edge_coincident_grasp
from shared.sim.render import Cameras

SIDE = 256


def synthetic_frames(n: int = 8, seed: int = 0) -> list[Observation]:
    """``n`` top images of a grey-blue cloth, a rectangle that grows toward fully spread."""
    cams = Cameras()
    rng = np.random.default_rng(seed)
    vv, uu = np.mgrid[0:SIDE, 0:SIDE]
    xy = cams.top_pixel_to_world(np.stack([uu, vv], axis=-1))
    frames = []
    for i in range(n):
        half = 0.15 + 0.2 * i / max(1, n - 1)
        cx, cy = rng.uniform(-0.05, 0.05, 2)
        mask = (np.abs(xy[..., 0] - cx) <= half) & (np.abs(xy[..., 1] - cy) <= 0.7 * half)
        depth = np.where(mask, cams.config.camera_height - 0.01, cams.config.camera_height)
        rgb = np.full((SIDE, SIDE, 3), cams.config.table_rgb, np.uint8)
        rgb[mask] = (60, 90, 200)
        coverage = float(mask.sum()) * cams.top_pixel_size**2 / (0.35 * 0.7 * 0.35 * 4)
        frames.append(Observation(rgb, depth.astype(np.float32), mask, min(coverage, 1.0)))
    return frames


def save_frames(path: Path, frames: list[Observation]) -> None:
    np.savez_compressed(
        path,
        rgb=np.stack([f.rgb for f in frames]),
        depth=np.stack([f.depth for f in frames]),
        mask=np.stack([f.mask for f in frames]),
        coverage=np.array([f.coverage for f in frames]),
    )


def recorded_frames(path: Path) -> list[Observation]:
    d = np.load(path)
    return [
        Observation(d["rgb"][i], d["depth"][i], d["mask"][i], float(d["coverage"][i]))
        for i in range(len(d["coverage"]))
    ]


class ScriptedCloth(Environment):
    def __init__(self, frames: list[Observation], cell=None, task: str = "scripted") -> None:
        self.frames, self.cell, self._task = frames, cell, task
        self.cams = Cameras()
        self._i = 0
        self._holding = False
        self._closed = False
        self._started = False
        self.closes = 0

    @property
    def task(self) -> str:
        return self._task

    @property
    def camera(self) -> Cameras:
        return self.cams

    @property
    def holding(self) -> bool:
        return self._holding

    def observation_spec(self) -> ObservationSpec:
        return ObservationSpec(
            ArraySpec((SIDE, SIDE, 3), np.uint8),
            ArraySpec((SIDE, SIDE), np.float32),
            ArraySpec((SIDE, SIDE), bool),
        )

    def action_spec(self) -> ActionSpec:
        return ActionSpec((SIDE, SIDE), 0.1, np.radians(30.0))

    def reset(self, seed: int) -> Observation:
        if self._closed:
            raise RuntimeError("reset: the environment is closed")
        self._i, self._holding, self._started = 0, False, True
        return self.observe()

    def observe(self) -> Observation:
        if not self._started:
            raise RuntimeError("no cloth yet: call reset(seed)")
        return self.frames[min(self._i, len(self.frames) - 1)]

    def _refusal(self, action: Action) -> str:
        if isinstance(action, Grasp | Fling | PickPlace) and self._holding:
            return "the cloth is already held; place it first"
        if isinstance(action, Blow | Place) and not self._holding:
            return "no cloth is held; grasp first"
        obs = self.observe()
        if isinstance(action, Grasp | Fling):
            g = edge_coincident_grasp(obs.mask, obs.depth, self.cams, action.pixel, action.angle)
            if not g.ok:
                return g.reason
            return self.cell.check_grasp(*g.points) if self.cell is not None else ""
        if isinstance(action, PickPlace):
            u, v = (int(a) for a in action.pick)
            return "" if obs.mask[v, u] else f"pick pixel ({u}, {v}) is not on the cloth"
        return ""

    def check(self, action: Action) -> str | None:
        self.action_spec().validate(action)
        return self._refusal(action) or None

    def step(self, action: Action) -> StepResult:
        self.action_spec().validate(action)
        why = self._refusal(action)
        if why:
            return StepResult(self.observe(), refused=why)
        executed = {}
        if isinstance(action, Grasp | Fling):
            obs = self.observe()
            g = edge_coincident_grasp(obs.mask, obs.depth, self.cams, action.pixel, action.angle)
            executed = {"points": g.points, "width": g.width}
            self._holding = isinstance(action, Grasp)
        elif isinstance(action, Place):
            self._holding = False
        self._i += 1
        obs = self.observe()
        return StepResult(obs, executed=executed, coverage=obs.coverage, flat_area=1.0, seconds=1.0)

    def close(self) -> None:
        self._closed = True
        self.closes += 1

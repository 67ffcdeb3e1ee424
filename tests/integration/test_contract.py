"""The environment contract's suite run against the simulated cell and a scripted cloth."""

from __future__ import annotations

import pytest

from shared.envs.cell import Cell
from shared.envs.config import EnvConfig
from shared.envs.unfold import UnfoldEnv
from tests.support.contract import EnvironmentContract
from tests.support.scripted import ScriptedCloth, recorded_frames, save_frames, synthetic_frames

pytestmark = pytest.mark.integration


class TestSimulatedCell(EnvironmentContract):
    def make_env(self) -> UnfoldEnv:
        return UnfoldEnv(EnvConfig(task="normal-rect", resolution=16))


class TestScriptedCloth(EnvironmentContract):
    @pytest.fixture(autouse=True)
    def _recording(self, tmp_path) -> None:
        save_frames(tmp_path / "frames.npz", synthetic_frames())
        self.frames = recorded_frames(tmp_path / "frames.npz")

    def make_env(self) -> ScriptedCloth:
        return ScriptedCloth(self.frames, cell=Cell())

"""The environment contract's suite run against the simulated cell and a scripted cloth."""

from __future__ import annotations

import pytest

from shared.envs.bag import BagEnv
from shared.envs.cell import Cell
from shared.envs.config import EnvConfig
from shared.envs.unfold import UnfoldEnv
from shared.validation import ConfigError
from tests.support.contract import BagEnvironmentContract, EnvironmentContract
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


class TestBagCell(BagEnvironmentContract):
    def make_env(self) -> BagEnv:
        return BagEnv("bag-train")


def test_the_unfolding_cell_refuses_a_bag_task_naming_where_bags_go() -> None:
    with pytest.raises(ConfigError, match="'bag-train' is a bag"):
        UnfoldEnv(EnvConfig(task="bag-train"))
    assert EnvConfig(task="bag-blue").contact == "triangle"
    # A bag task learns the bag network (the default stage becomes bag); a cloth cannot.
    from shared.envs.config import bag_stage

    assert bag_stage(EnvConfig(task="bag-blue"), "both") == "bag"
    assert bag_stage(EnvConfig(task="shirt"), "blow") == "blow"
    with pytest.raises(ValueError, match="stage = 'grasp' with task = 'bag-train'"):
        bag_stage(EnvConfig(task="bag-train"), "grasp")
    with pytest.raises(ValueError, match="stage 'bag' needs a bag task"):
        bag_stage(EnvConfig(task="shirt"), "bag")

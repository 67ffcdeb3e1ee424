"""`dextairity bench profile`: the kernels' section clock (off in the simulator, on in a
compiled copy) accounts for an episode's physics time, section by section."""

from __future__ import annotations

import numpy as np
import pytest

from shared.benchmarks.profile import ProfileBenchConfig, profiled_source, run_profile_bench
from shared.sim import kernels as K
from shared.sim.assets import rectangle
from shared.sim.cloth import ClothSim
from shared.sim.config import SimConfig


def test_the_profiled_copy_needs_the_flag_line_exactly_once():
    with pytest.raises(ValueError, match="PROFILE = False"):
        profiled_source("x = 1\n")
    with pytest.raises(ValueError, match="holds 2 lines"):
        profiled_source("PROFILE = False\nPROFILE = False\n")
    assert profiled_source("a\nPROFILE = False\nb\n") == "a\nPROFILE = True\nb\n"


def test_the_simulator_runs_without_the_clock():
    assert K.PROFILE is False
    sim = ClothSim([rectangle(0.4, 0.4, resolution=16)])
    sim.set_blower(0, on=True, position=(0, -0.3, 0.05), pitch=-0.2, snap=True)
    sim.step(20)
    assert not sim.stats[:, K.ST_PROFILE :].any()


def test_the_sections_account_for_the_physics():
    r = run_profile_bench(ProfileBenchConfig(task="normal-rect", max_steps=1))
    assert r["interaction_steps"] == 1
    sections = r["sections"]
    assert tuple(sections) == K.PROFILE_SECTIONS
    assert all(s["cpu_s"] >= 0.0 for s in sections.values())
    # An episode grasps, blows and places: the air, the solver and the contacts all ran.
    for name in ("air", "predict", "constraints", "contacts", "table_velocity"):
        assert sections[name]["cpu_s"] > 0.0, name
    assert sum(s["share"] for s in sections.values()) == pytest.approx(1.0)
    assert r["frames"] > 100
    # Self-collision is on: the candidate list was rebuilt, at most once per substep.
    assert 0 < r["rebuilds"] <= SimConfig().substeps * r["frames"]
    assert r["rebuilds_per_frame"] == pytest.approx(r["rebuilds"] / r["frames"])
    # The sections are the frame's work: most of the physics, never more than all of it.
    assert 0.6 < r["coverage_of_physics"] < 1.1
    assert np.isclose(r["sections_cpu_s"], sum(s["cpu_s"] for s in sections.values()))


def test_the_profiled_episode_takes_the_cells_model() -> None:
    """--spacing and --bending reach the profiled episode's cell; a bad one is refused at
    once, naming the field."""
    env = ProfileBenchConfig(task="large-rect", spacing=0.02, bending=5e-6).env()
    assert (env.task, env.spacing, env.bending) == ("large-rect", 0.02, 5e-6)
    with pytest.raises(ValueError, match=r"spacing = 0\.01 with task = 'shirt'"):
        ProfileBenchConfig(task="shirt", spacing=0.01)
    with pytest.raises(ValueError, match="bending = 0"):
        ProfileBenchConfig(bending=0.0)

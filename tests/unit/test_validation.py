"""Bad input fails loudly: a ValueError that names the field and the value."""

from __future__ import annotations

import math

import numpy as np
import pytest

from shared.sim.assets import rectangle
from shared.sim.cloth import ClothAsset, ClothSim
from shared.sim.config import AirConfig, RenderConfig, SimConfig
from shared.sim.mesh import ClothMesh, grid_mesh


@pytest.fixture(scope="module")
def sim() -> ClothSim:
    return ClothSim([rectangle(0.4, 0.4, resolution=16)])


@pytest.mark.parametrize(
    ("make", "field", "value"),
    [
        (lambda: SimConfig(substeps=0), "SimConfig.substeps", "0"),
        (lambda: SimConfig(dt=float("nan")), "SimConfig.dt", "nan"),
        (lambda: SimConfig(bending_rigidity=-1.0), "SimConfig.bending_rigidity", "-1.0"),
        (lambda: SimConfig(contact="sphere"), "SimConfig.contact", "'sphere'"),
        (lambda: SimConfig(grip="fist"), "SimConfig.grip", "'fist'"),
        (
            lambda: SimConfig(contact="particle", particle_contact=0.5),
            "SimConfig.particle_contact",
            "0.5",
        ),
        (lambda: AirConfig(thrust_n=-2.0), "AirConfig.thrust_n", "-2.0"),
        (lambda: AirConfig(exit_speed=float("inf")), "AirConfig.exit_speed", "inf"),
        (lambda: RenderConfig(resolution=8), "RenderConfig.resolution", "8"),
        (lambda: rectangle(0.5, 0.5, resolution=8), "resolution", "8"),
        (lambda: rectangle(0.5, 0.5, areal_density=-0.2), "areal_density", "-0.2"),
    ],
)
def test_config_errors_name_field_and_value(make, field: str, value: str) -> None:
    with pytest.raises(ValueError) as err:
        make()
    assert field in str(err.value) and value in str(err.value)


def test_negative_mass_rejected() -> None:
    mesh = grid_mesh(np.ones((4, 4), bool), 0.05)
    with pytest.raises(ValueError, match=r"areal_density = -0\.1"):
        ClothAsset("rect", mesh, areal_density=-0.1)


def test_degenerate_mesh_rejected() -> None:
    v = np.array([[0, 0], [1, 0], [0, 1], [2, 0]], float) * 0.1  # 0, 1, 3 are collinear
    with pytest.raises(ValueError, match=r"mesh\.triangles\[1\] = \[0, 1, 3\] has area 0"):
        ClothMesh.from_triangles(v, [[0, 1, 2], [0, 1, 3]])
    with pytest.raises(ValueError, match=r"repeats a vertex"):
        ClothMesh.from_triangles(v, [[0, 1, 1]])
    with pytest.raises(ValueError, match=r"refers to particle 7"):
        ClothMesh.from_triangles(v, [[0, 1, 7]])
    bad = v.copy()
    bad[2, 1] = np.nan
    with pytest.raises(ValueError, match=r"vertices\[2, 1\] = nan"):
        ClothMesh.from_triangles(bad, [[0, 1, 2]])


def test_general_mesh_builds_constraints() -> None:
    v = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float) * 0.1
    mesh = ClothMesh.from_triangles(v, [[0, 1, 2], [0, 2, 3]])
    assert len(mesh.stretch) == 5 and mesh.bend.tolist() == [[1, 3]]
    assert mesh.flat_area == pytest.approx(0.01)


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_forces_and_poses_rejected(sim: ClothSim, bad: float) -> None:
    n = sim.positions(0).shape[0]
    f = np.zeros((n, 3))
    f[5, 2] = bad
    with pytest.raises(ValueError, match=rf"force\[5, 2\] = {bad}"):
        sim.set_external_force(0, f)
    with pytest.raises(ValueError, match=r"position\[1\]"):
        sim.set_blower(0, position=(0.0, bad, 0.03))
    with pytest.raises(ValueError, match=r"yaw"):
        sim.set_blower(0, yaw=bad)
    with pytest.raises(ValueError, match=r"target\[0\]"):
        sim.move_gripper(0, 0, (bad, 0.0, 0.1))
    with pytest.raises(ValueError, match=r"point\[2\]"):
        sim.grasp(0, 0, (0.0, 0.0, bad))
    x = sim.positions(0).copy()
    x[3, 0] = bad
    with pytest.raises(ValueError, match=r"positions\[3, 0\]"):
        sim.set_positions(0, x)
    assert np.isfinite(sim.positions(0)).all()  # nothing was written


def test_bad_indices_and_shapes(sim: ClothSim) -> None:
    with pytest.raises(ValueError, match=r"cloth = 3"):
        sim.positions(3)
    with pytest.raises(ValueError, match=r"gripper = 9"):
        sim.grasp(0, 9, (0, 0, 0))
    with pytest.raises(ValueError, match=r"force has shape \(2, 3\)"):
        sim.set_external_force(0, np.zeros((2, 3)))
    with pytest.raises(ValueError, match=r"pitch = 2.0"):
        sim.set_blower(0, pitch=2.0)
    assert math.isfinite(sim.kinetic_speed(0))


def test_a_diverged_cloth_raises_at_once_and_is_frozen() -> None:
    import numpy as np

    from shared.sim.catalog import named_asset
    from shared.sim.cloth import ClothSim, SimulationDiverged

    sim = ClothSim([named_asset("normal-rect", 0, 16)])
    sim.step(2)
    sim.x[3, 2] = np.nan  # what a solver blow-up leaves behind
    with pytest.raises(
        SimulationDiverged, match=r"cloth 0 diverged at frame 3: \d+ of \d+ particles"
    ):
        sim.step()
    assert not sim.active[0]
    sim.set_active(0, True)
    sim.x[3] = (0.0, 0.0, 50.0)  # flung out
    with pytest.raises(SimulationDiverged, match=r"beyond 10\.0 m"):
        sim.step()


def test_a_pair_list_overflow_counts_as_divergence() -> None:
    from shared.sim import kernels as K
    from shared.sim.catalog import named_asset
    from shared.sim.cloth import ClothSim, SimulationDiverged

    sim = ClothSim([named_asset("normal-rect", 0, 16)])
    sim.step()
    sim.stats[0, K.ST_OVERFLOW] += 1  # what the broad phase counts when the list is full
    with pytest.raises(SimulationDiverged, match="pairs overflowed the list"):
        sim.step()
    sim.stats[:] = 0  # a caller resetting the counters is not an overflow
    sim.set_active(0, True)
    sim.step()

"""Reference timing of PyBullet 3.2.7's deformable (mass-spring) cloth: drop and settle.

Usage::

    from shared.sim.pybullet_ref import pybullet_drop_and_settle

    r = pybullet_drop_and_settle(40)                 # 40 x 40 nodes, 0.25 s simulated
    print(f"{r.ms_per_frame:.1f} ms/frame, {r.cpu_s_per_sim_s:.2f} CPU-s per sim-s")

    python -m shared.sim.pybullet_ref                # runs 40 x 40 and 64 x 64, prints both

A square cloth of ``edge`` metres, a regular ``resolution`` x ``resolution`` grid of nodes
(two triangles per cell), lies flat at ``drop_height`` above the ground plane (z = 0), centred
at the origin, and is released at t = 0 to fall and settle. PyBullet's soft bodies are only
stable with small internal steps, so each ``frame_dt`` frame is one ``p.stepSimulation()`` of
``round(frame_dt / internal_dt)`` sub-steps of ``internal_dt``. Only the stepping is timed
(``time.process_time()``, i.e. process CPU time over all threads); loading is not. The cloth
lands at ~0.14 s, so the default 0.25 s averages cheap free fall (~5 ms/frame at 40 x 40) with
contact (~80-120 ms/frame at 40 x 40, ~400 ms at 64 x 64), on a 2-core machine.

This is a speed reference for the simulator benchmark, not a physics reference: the spring
stiffnesses below are chosen to be stable at the default steps, not to match our cloth model.
"""

from __future__ import annotations

import math
import os
import tempfile
import time
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import pybullet as p
import pybullet_data

# Mass-spring settings (PyBullet units: N/m-ish per spring, mass-scaled internally).
SPRING_ELASTIC_STIFFNESS = 40.0
SPRING_DAMPING_STIFFNESS = 0.1
SPRING_BENDING_STIFFNESS = 2.0
COLLISION_MARGIN = 0.006  # m, capped at MARGIN_PER_SPACING x the node spacing (see below)
# Self-collision keeps faces 2 x margin apart; once that nears the node spacing the cloth fights
# itself on landing (64 x 64 at 0.006 m: sinks 2 cm through the ground and crumples; 0.0036 m:
# settles flat). 0.25 x spacing leaves 40 x 40 at ~0.0058 m and 64 x 64 at ~0.0036 m.
MARGIN_PER_SPACING = 0.25
FRICTION_COEFF = 0.5

# Instability limits, relative to the drop: above ``drop_height + EXPLODE_MARGIN`` or below
# ``-EXPLODE_MARGIN`` (through the ground) counts as an explosion.
EXPLODE_MARGIN = 0.05
CHECK_EVERY = 12  # frames between (untimed) stability checks, so a blow-up stops the run early


@dataclass(frozen=True)
class PyBulletResult:
    """One timed PyBullet drop-and-settle run."""

    resolution: int
    num_particles: int
    sim_seconds: float  # simulated time actually stepped
    cpu_seconds: float  # process CPU time spent in p.stepSimulation() only
    cpu_s_per_sim_s: float
    ms_per_frame: float  # CPU milliseconds per frame_dt frame
    final_max_height: float  # m, highest node z at the end
    final_min_height: float  # m, lowest node z at the end
    nodes_moved: bool  # whether any node z changed vs the start (sanity check)


def _write_grid_obj(path: str, resolution: int, edge: float, height: float) -> None:
    """Write a flat square ``resolution`` x ``resolution`` triangulated grid as a .obj."""
    coords = np.linspace(-edge / 2.0, edge / 2.0, resolution)
    lines: list[str] = []
    for j in range(resolution):
        for i in range(resolution):
            lines.append(f"v {coords[i]:.6f} {coords[j]:.6f} {height:.6f}")
    for j in range(resolution - 1):
        for i in range(resolution - 1):
            a = j * resolution + i + 1  # .obj indices are 1-based
            b, c, d = a + 1, a + resolution, a + resolution + 1
            if (i + j) % 2 == 0:  # alternate the diagonal so the grid has no bias
                lines.append(f"f {a} {b} {d}")
                lines.append(f"f {a} {d} {c}")
            else:
                lines.append(f"f {a} {b} {c}")
                lines.append(f"f {b} {d} {c}")
    with open(path, "w", encoding="ascii") as f:
        f.write("\n".join(lines) + "\n")


def _node_heights(client: int, body: int) -> npt.NDArray[np.float64]:
    """z of every simulated node of soft body ``body``."""
    _, verts = p.getMeshData(body, -1, flags=p.MESH_DATA_SIMULATION_MESH, physicsClientId=client)
    return np.asarray(verts, dtype=np.float64).reshape(-1, 3)[:, 2]


def _check_stable(
    z: npt.NDArray[np.float64], drop_height: float, resolution: int, t: float
) -> None:
    """Raise ``RuntimeError`` if node heights ``z`` are NaN or beyond the explosion limits."""
    if not np.all(np.isfinite(z)):
        raise RuntimeError(
            f"PyBullet cloth went unstable (NaN/inf node positions) at "
            f"resolution {resolution} after {t:.3f} s simulated"
        )
    z_max, z_min = float(z.max()), float(z.min())
    if z_max >= drop_height + EXPLODE_MARGIN or z_min <= -EXPLODE_MARGIN:
        raise RuntimeError(
            f"PyBullet cloth exploded at resolution {resolution} after "
            f"{t:.3f} s simulated: node z in [{z_min:.3f}, {z_max:.3f}] m, "
            f"allowed ({-EXPLODE_MARGIN:.3f}, "
            f"{drop_height + EXPLODE_MARGIN:.3f}) m"
        )


def pybullet_drop_and_settle(
    resolution: int,
    edge: float = 0.9,
    sim_seconds: float = 0.25,
    drop_height: float = 0.10,
    mass: float = 0.17,
    internal_dt: float = 1 / 480,
    frame_dt: float = 1 / 240,
) -> PyBulletResult:
    """Drop a flat ``resolution`` x ``resolution`` cloth onto a plane in PyBullet and time it.

    Raises ``RuntimeError`` if the cloth goes unstable (NaN, or nodes beyond the explosion
    limits) or if PyBullet's node count differs from ``resolution ** 2``.
    """
    if resolution < 2:
        raise ValueError(f"resolution must be >= 2, got {resolution}")
    if internal_dt <= 0 or frame_dt < internal_dt:
        raise ValueError(f"need 0 < internal_dt <= frame_dt, got {internal_dt}, {frame_dt}")
    sub_steps = max(1, round(frame_dt / internal_dt))
    margin = min(COLLISION_MARGIN, MARGIN_PER_SPACING * edge / (resolution - 1))
    num_frames = max(1, math.ceil(sim_seconds / frame_dt - 1e-9))

    client = p.connect(p.DIRECT)
    try:
        with tempfile.TemporaryDirectory(prefix="pybullet_cloth_") as tmp:
            p.resetSimulation(p.RESET_USE_DEFORMABLE_WORLD, physicsClientId=client)
            p.setGravity(0, 0, -9.81, physicsClientId=client)
            # fixedTimeStep is what ONE p.stepSimulation() advances; numSubSteps splits it.
            # (fixedTimeStep=internal_dt would advance only internal_dt per call: measured.)
            p.setPhysicsEngineParameter(
                fixedTimeStep=frame_dt, numSubSteps=sub_steps, physicsClientId=client
            )
            p.setAdditionalSearchPath(pybullet_data.getDataPath(), physicsClientId=client)
            p.loadURDF("plane.urdf", [0, 0, 0], useFixedBase=True, physicsClientId=client)

            obj_path = os.path.join(tmp, f"cloth_{resolution}.obj")
            _write_grid_obj(obj_path, resolution, edge, 0.0)
            body = p.loadSoftBody(
                obj_path,
                basePosition=[0, 0, drop_height],
                scale=1.0,
                mass=mass,
                useNeoHookean=0,
                useMassSpring=1,
                useBendingSprings=1,
                springElasticStiffness=SPRING_ELASTIC_STIFFNESS,
                springDampingStiffness=SPRING_DAMPING_STIFFNESS,
                springBendingStiffness=SPRING_BENDING_STIFFNESS,
                springDampingAllDirections=1,
                useSelfCollision=1,
                collisionMargin=margin,
                frictionCoeff=FRICTION_COEFF,
                useFaceContact=1,
                physicsClientId=client,
            )
            if body < 0:
                raise RuntimeError(f"p.loadSoftBody failed for {obj_path}")

        z0 = _node_heights(client, body)
        num_particles = int(z0.size)
        if num_particles != resolution * resolution:
            raise RuntimeError(
                f"PyBullet cloth has {num_particles} nodes, expected "
                f"{resolution * resolution} (resolution {resolution})"
            )

        cpu_seconds = 0.0
        z = z0
        for frame in range(1, num_frames + 1):
            cpu_start = time.process_time()
            p.stepSimulation(physicsClientId=client)
            cpu_seconds += time.process_time() - cpu_start
            if frame % CHECK_EVERY == 0 or frame == num_frames:  # untimed stability check
                z = _node_heights(client, body)
                _check_stable(z, drop_height, resolution, frame * frame_dt)
    finally:
        p.disconnect(physicsClientId=client)

    stepped = num_frames * frame_dt
    z_max, z_min = float(z.max()), float(z.min())
    return PyBulletResult(
        resolution=resolution,
        num_particles=num_particles,
        sim_seconds=stepped,
        cpu_seconds=cpu_seconds,
        cpu_s_per_sim_s=cpu_seconds / stepped,
        ms_per_frame=1000.0 * cpu_seconds / num_frames,
        final_max_height=z_max,
        final_min_height=z_min,
        nodes_moved=bool(np.any(np.abs(z - z0) > 1e-9)),
    )


def _print(r: PyBulletResult) -> None:
    print(
        f"PyBullet {r.resolution}x{r.resolution} ({r.num_particles} nodes): "
        f"{r.sim_seconds:.3f} sim-s in {r.cpu_seconds:.2f} CPU-s = "
        f"{r.cpu_s_per_sim_s:.2f} CPU-s/sim-s, {r.ms_per_frame:.1f} ms/frame; "
        f"final z in [{r.final_min_height:.4f}, {r.final_max_height:.4f}] m, "
        f"moved={r.nodes_moved}"
    )


if __name__ == "__main__":
    _print(pybullet_drop_and_settle(40))
    # 0.25 s, not less: the cloth lands at ~0.14 s, and free fall costs ~20x less than contact.
    _print(pybullet_drop_and_settle(64))

"""A whole simulated cell for the bridge: three simulated UR controllers, a simulated WSG50,
the RG2 on the right arm's tool output, the pump on the blower arm's DO5, and a top camera
that is a recorded image sequence; with the cell file that describes them.

Usage::

    with SimulatedCell(folder, frames=[empty_table, cloth, ...], intrinsics=K,
                       extrinsics=T) as sim:
        cell = load_cell_file(sim.cell_path)     # dextairity bridge check/run --cell that
        sim.controllers["blower"].fault("state")

Each arm starts at its home (the cell file's default ``home``), the grippers' tool pointing
down, the blower's nozzle level ahead (``shared.envs.cell.nozzle_rotation(0)``), its joints
found by the simulated controller's own inverse kinematics. Loopback addresses 127.0.0.X, X
from ``first_host`` (one per arm: a controller listens on the UR ports of its own address).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import numpy.typing as npt

from services.robot_bridge.cell_file import _DEFAULT_BASES, _DEFAULT_HOME, _DEFAULT_YAW
from services.robot_bridge.simulated.ur_controller import (
    ControllerProcess,
    pose_to_matrix,
    solve_ik,
)
from services.robot_bridge.simulated.wsg50 import SimWSG50
from shared.envs.cell import TOOL_LENGTH, nozzle_rotation

TOOL = (0.0, 0.0, TOOL_LENGTH, 0.0, 0.0, 0.0)


def joints_for(base: Sequence[float], yaw_deg: float, tip: Sequence[float],
               rotation: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:  # fmt: skip
    """Joint angles that put the tool tip (TOOL) at cell-frame ``tip`` with its axes
    ``rotation`` (3 x 3, cell frame), for an arm whose base is at ``base`` turned ``yaw_deg``."""
    c, s = math.cos(math.radians(yaw_deg)), math.sin(math.radians(yaw_deg))
    to_base = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])
    goal = np.eye(4)
    goal[:3, :3] = to_base @ rotation
    goal[:3, 3] = to_base @ (np.asarray(tip, np.float64) - np.asarray(base, np.float64))
    rng = np.random.default_rng(0)
    half = math.pi / 2
    for k in range(200):
        seed = (math.pi, -half, half, -half, -half, -half) if k == 0 else rng.uniform(-3, 3, 6)
        q = solve_ik(goal, seed, pose_to_matrix(TOOL), iterations=300)
        if q is not None:
            return q
    raise ValueError(f"no joint solution puts the tool at {list(tip)} (base {list(base)})")


def tool_down(tool_yaw_deg: float) -> npt.NDArray[np.float64]:
    """The tool pointing down, its x at ``tool_yaw_deg`` from the cell's x."""
    c, s = math.cos(math.radians(tool_yaw_deg)), math.sin(math.radians(tool_yaw_deg))
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ np.diag([1.0, -1.0, -1.0])


class SimulatedCell:
    def __init__(
        self,
        folder: str | Path,
        frames: Sequence[npt.NDArray[np.uint8]],
        intrinsics: Sequence[float],
        extrinsics: npt.NDArray[np.float64],
        first_host: int = 61,
        cloths: dict[str, tuple[float, float]] | None = None,
        extra: str = "",
        motion_speedup: float = 1.0,
        bases: dict[str, Sequence[float]] | None = None,
        homes: dict[str, Sequence[float]] | None = None,
        cameras: str | None = None,
    ) -> None:
        """``bases`` and ``homes`` move arms from the paper's cell (the bag cell raises them);
        ``cameras`` replaces the ``[cameras.top]`` section of recorded ``frames`` (cell file
        text: a RealSense recording, a side camera)."""
        import cv2

        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        for i, f in enumerate(frames):
            cv2.imwrite(str(self.folder / f"top_{i:03d}.png"), np.ascontiguousarray(f[..., ::-1]))
        self.hosts = {n: f"127.0.0.{first_host + i}" for i, n in
                      enumerate(("left", "right", "blower"))}  # fmt: skip
        self.controllers: dict[str, ControllerProcess] = {}
        self.wsg: SimWSG50 | None = None
        self.bases = {n: tuple(_DEFAULT_BASES[n]) for n in self.hosts} | dict(bases or {})
        self.homes = {n: tuple(_DEFAULT_HOME[n]) for n in self.hosts} | dict(homes or {})
        try:
            for n, host in self.hosts.items():
                rot = nozzle_rotation(0.0) if n == "blower" else tool_down(_DEFAULT_YAW[n])
                q0 = joints_for(self.bases[n], _DEFAULT_YAW[n], self.homes[n], rot)
                self.controllers[n] = ControllerProcess(
                    host, q0=q0, unlock_delay=0.3, motion_speedup=motion_speedup
                )
            self.wsg = SimWSG50(host="127.0.0.1", port=0, default_speed=400.0).start()
        except BaseException:
            self.stop()
            raise
        ext = [[float(x) for x in row] for row in np.asarray(extrinsics, np.float64)]
        cloths = cloths or {"towel": (0.7, 0.5)}
        lines = [
            f'[arms.{n}]\nhost = "{h}"\nbase = {[float(v) for v in self.bases[n]]}\n'
            f"home = {[float(v) for v in self.homes[n]]}"
            for n, h in self.hosts.items()
        ]
        lines += [
            f'[grippers.left]\nkind = "wsg50"\nhost = "127.0.0.1"\nport = {self.wsg.address[1]}',
            '[grippers.right]\nkind = "rg2"\ntool_output = 0\nactuation_s = 0.2',
            "[limits]\nmax_state_age = 0.3  # shared cores: the simulated controllers' state "
            "may be a little late\nwatchdog_hz = 0.25  # and the heartbeat thread too",
            cameras
            or f'[cameras.top]\nkind = "opencv"\ndevice = "{self.folder / "top_%03d.png"}"'
            f"\nintrinsics = {[float(x) for x in intrinsics]}\nextrinsics = {ext}",
            "[cloths]\n" + "\n".join(f"{k} = [{w}, {h}]" for k, (w, h) in cloths.items()),
        ]
        self.cell_path = self.folder / "cell.toml"
        self._cell = None
        """The cell file, read when first needed (``tool``)."""
        self.cell_path.write_text("\n".join(lines) + "\n" + extra)

    def tool(self, arm: str, state: dict | None = None):
        """Arm ``arm``'s tool tip and axes (3 x 3) in the cell frame, from its simulated
        controller's own state (``state``: one already read, ``fault("state")``)."""
        from services.robot_bridge.backends.ur5 import BaseFrame
        from services.robot_bridge.cell_file import load_cell_file

        if self._cell is None:
            self._cell = load_cell_file(self.cell_path)
        spec = self._cell.arms[arm]
        st = state if state is not None else self.controllers[arm].fault("state")
        yaw = math.radians(spec.yaw_deg)
        rz = np.array([[math.cos(yaw), -math.sin(yaw), 0.0], [math.sin(yaw), math.cos(yaw), 0.0],
                       [0.0, 0.0, 1.0]])  # fmt: skip
        return BaseFrame.of(spec).to_cell(st["tcp"][:3]), rz @ pose_to_matrix(st["tcp"])[:3, :3]

    def stop(self) -> None:
        if self.wsg is not None:
            self.wsg.stop()
        for c in self.controllers.values():
            c.stop()

    def __enter__(self) -> SimulatedCell:
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

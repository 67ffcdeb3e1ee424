"""The cell's devices from its cell file, behind the safety supervisor.

Usage::

    with connect_cell(cell, dry_run=False) as dev:     # NotConnected naming what failed
        dev.supervisor.move_linear("left", [...], 0.2, 1.0); dev.cameras["top"].frame()

The arms through ur-rtde with their tool offsets and tool yaw from the cell file, the WSG50 over
its socket, the RG2 on its arm's tool output, the pump on the blower arm's output, each
camera. Whatever opened is closed again when a later device fails. ``watchdog_hz``: the
controllers' RTDE watchdog (none: the cell file's ``limits.watchdog_hz``; 0 off): each
controller stops its arm when the bridge falls silent for a period, and the supervisor's
heartbeat thread kicks every arm meanwhile, waiting or moving; closing stops the thread
first. A dry run sets no watchdog (it sends nothing that would need kicking).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from services.robot_bridge.backends import open_camera
from services.robot_bridge.cell_file import CellFile
from services.robot_bridge.devices import Arm, Blower, Camera, Gripper
from services.robot_bridge.safety import Supervisor


@dataclass
class Devices:
    supervisor: Supervisor
    arms: dict[str, Arm]
    grippers: dict[str, Gripper]
    pump: Blower
    cameras: dict[str, Camera] = field(default_factory=dict)

    def close(self) -> None:
        if self.supervisor is not None:
            self.supervisor.stop_heartbeat()
        for c in self.cameras.values():
            c.close()
        for g in self.grippers.values():
            disconnect = getattr(g, "disconnect", None)
            if disconnect is not None:
                disconnect()
        for a in self.arms.values():
            a.close()

    def __enter__(self) -> Devices:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def connect_cell(
    cell: CellFile,
    dry_run: bool = False,
    connect_timeout: float = 10.0,
    watchdog_hz: float | None = None,
) -> Devices:
    from services.robot_bridge.backends.pump import ArmPump
    from services.robot_bridge.backends.rg2 import RG2Gripper
    from services.robot_bridge.backends.ur5 import UR5Arm
    from services.robot_bridge.backends.wsg50 import WSG50Gripper

    hz = cell.limits.watchdog_hz if watchdog_hz is None else watchdog_hz
    hz = None if dry_run or not hz else float(hz)
    arms: dict = {}
    grippers: dict = {}
    cameras: dict = {}
    try:
        for name, spec in cell.arms.items():
            arms[name] = UR5Arm(name, spec, tcp_offset=spec.tcp_offset,
                                tool_yaw_deg=spec.tool_yaw_deg, watchdog_hz=hz,
                                connect_timeout=connect_timeout)  # fmt: skip
        for name, spec in cell.grippers.items():
            if spec.kind == "wsg50":
                grippers[name] = WSG50Gripper.from_spec(name, spec, force=spec.force,
                                                        timeout=connect_timeout)  # fmt: skip
            else:
                grippers[name] = RG2Gripper.from_spec(name, spec, arms[name],
                                                      actuation_s=spec.actuation_s)  # fmt: skip
        pump = ArmPump(arms["blower"], cell.pump.output)
        for name, spec in cell.cameras.items():
            cameras[name] = open_camera(name, spec, timeout=connect_timeout)
    except BaseException:
        Devices(None, arms, grippers, None, cameras).close()  # type: ignore[arg-type]
        raise
    sup = Supervisor(cell, arms, grippers, pump, dry_run=dry_run)
    if hz:
        sup.start_heartbeat(hz)
    return Devices(sup, arms, grippers, pump, cameras)

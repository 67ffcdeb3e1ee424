"""``dextairity bridge check``: connect to every device a cell file names, read its state,
move nothing, and say what is wrong where.

Usage::

    reports = check_cell(load_cell_file("cell.toml"))
    print(format_reports(reports)); ok = all(r.ok for r in reports)

The arms are opened read-only (ur_rtde's receive interface: state and outputs; the control
interface is not opened, so the program on the pendant keeps running); the WSG50 is asked its
width and grip state (no fast-stop acknowledgement, no motion); the RG2's tool output and the
pump's digital output are read from their arms; each camera gives one frame. A device that
fails is reported with its typed error and the others are still checked.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from services.robot_bridge.cell_file import CellFile
from services.robot_bridge.devices import DeviceError


@dataclass(frozen=True)
class DeviceReport:
    device: str
    """"arm left", "gripper right", "pump", "camera top"."""
    address: str
    ok: bool
    state: dict[str, Any] = field(default_factory=dict)
    error: str | None = None
    """The failure: its type (NotConnected, EmergencyStop, ...) and message."""

    def as_json(self) -> dict[str, Any]:
        return {
            "device": self.device,
            "address": self.address,
            "ok": self.ok,
            "state": self.state,
            "error": self.error,
        }


def _error(e: BaseException) -> str:
    return f"{type(e).__name__}: {e}"


def _probe(device: str, address: str, read: Callable[[], dict[str, Any]]) -> DeviceReport:
    """``read()``'s state, or the error it raised (DeviceError, ImportError of a driver)."""
    try:
        st = read()
    except ImportError as e:
        return DeviceReport(
            device,
            address,
            False,
            error=f'{_error(e)} (the real backends install with pip install -e ".[robot]")',
        )
    except (DeviceError, OSError) as e:
        return DeviceReport(device, address, False, error=_error(e))
    problems = st.pop("problems", [])
    return DeviceReport(device, address, not problems, st, "; ".join(problems) or None)


def check_cell(cell: CellFile, *, connect_timeout: float = 5.0) -> list[DeviceReport]:
    """One report per device of ``cell`` (arms, grippers, pump, cameras), in that order."""
    arms: dict[str, Any] = {}
    reports: list[DeviceReport] = []
    try:
        for name, spec in cell.arms.items():
            reports.append(
                _probe(
                    f"arm {name}",
                    spec.host,
                    lambda n=name, s=spec: _arm(n, s, arms, connect_timeout),
                )
            )
        for name, spec in cell.grippers.items():
            if spec.kind == "wsg50":
                reports.append(
                    _probe(
                        f"gripper {name}",
                        f"{spec.host}:{spec.port} (WSG50)",
                        lambda n=name, s=spec: _wsg50(n, s, connect_timeout),
                    )
                )
            else:
                where = f"tool output {spec.tool_output} of arm {name} (RG2)"
                reports.append(
                    _probe(f"gripper {name}", where, lambda n=name, s=spec: _rg2(n, s, arms))
                )
        pump = cell.pump
        reports.append(
            _probe(
                "pump",
                f"digital output {pump.output} of arm blower",
                lambda: _pump(pump.output, arms),
            )
        )
        for name, spec in cell.cameras.items():
            where = spec.device if spec.kind == "opencv" else f"RealSense {spec.serial or '?'}"
            reports.append(
                _probe(
                    f"camera {name}", where, lambda n=name, s=spec: _camera(n, s, connect_timeout)
                )
            )
    finally:
        for arm in arms.values():
            arm.close()
    return reports


def _arm(name: str, spec, arms: dict, timeout: float) -> dict[str, Any]:
    from services.robot_bridge.backends.ur5 import UR5Arm

    arm = UR5Arm(name, spec, connect_timeout=timeout, read_only=True)
    arms[name] = arm
    st = arm.state()
    problems = []
    if not st.connected:
        problems.append("connected, but no live state from the controller")
    if st.emergency_stop:
        problems.append("emergency stop: reset it on the cell, power on, release the brakes")
    if st.protective_stop:
        problems.append("protective stop: clear its cause and unlock it")
    if math.dist(st.tcp, spec.base) > 1.2:
        problems.append(
            f"its tool is {math.dist(st.tcp, spec.base):.2f} m from the base the "
            "cell file gives: check base and yaw_deg"
        )
    return {
        "connected": st.connected,
        "mode": arm.robot_mode(),
        "q_deg": [round(math.degrees(q), 2) for q in st.q],
        "tcp_cell_m": [round(x, 4) for x in st.tcp],
        "protective_stop": st.protective_stop,
        "emergency_stop": st.emergency_stop,
        "program_running": st.program_running,
        "problems": problems,
    }


def _wsg50(name: str, spec, timeout: float) -> dict[str, Any]:
    from services.robot_bridge.backends.wsg50 import ERROR, GRIP_STATES, WSG50Gripper

    g = WSG50Gripper.from_spec(name, spec, timeout=timeout)
    try:
        st = g.refresh()
    finally:
        g.disconnect()
    gs = st.grip_state
    return {
        "width_mm": st.width,
        "grip_state": GRIP_STATES[gs] if gs is not None else None,
        "problems": ["the gripper reports an error state"] if gs == ERROR else [],
    }


def _rg2(name: str, spec, arms: dict) -> dict[str, Any]:
    arm = arms.get(name)
    if arm is None:
        return {"problems": [f"arm {name}, whose tool output switches it, is not connected"]}
    on = arm.tool_digital_out(spec.tool_output)
    return {"tool_output_on": on, "fingers": "closed" if on else "open", "problems": []}


def _pump(output: int, arms: dict) -> dict[str, Any]:
    arm = arms.get("blower")
    if arm is None:
        return {"problems": ["arm blower, whose output switches it, is not connected"]}
    on = arm.digital_out(output)
    problems = ["the pump is ON: switch it off (the bridge starts with it off)"] if on else []
    return {"on": on, "problems": problems}


def _camera(name: str, spec, timeout: float) -> dict[str, Any]:
    from services.robot_bridge.backends import open_camera

    cam = open_camera(name, spec, timeout)
    try:
        f = cam.frame()
    finally:
        cam.close()
    h, w = f.rgb.shape[:2]
    mean = float(f.rgb.mean())
    problems = [f"the image is black (mean {mean:.1f}): lens cap, exposure?"] if mean < 3 else []
    st: dict[str, Any] = {
        "size": [w, h],
        "mean": round(mean, 1),
        "depth": f.depth is not None,
        "calibrated": spec.extrinsics is not None,
    }
    if spec.extrinsics is None:
        st["note"] = "not calibrated: run dextairity bridge calibrate"
    return st | {"problems": problems}


def format_reports(reports: list[DeviceReport]) -> str:
    """One line a device (OK or FAIL, its address, its state or error)."""
    lines = []
    for r in reports:
        state = ", ".join(f"{k} {v}" for k, v in r.state.items())
        tail = state if r.ok else (f"{r.error}" + (f" [{state}]" if state else ""))
        lines.append(f"{'OK  ' if r.ok else 'FAIL'} {r.device:<15} {r.address:<32} {tail}")
    bad = sum(not r.ok for r in reports)
    lines.append(
        f"{len(reports) - bad} of {len(reports)} devices OK"
        + (f"; {bad} need attention" if bad else "")
    )
    return "\n".join(lines)

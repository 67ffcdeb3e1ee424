"""The real cell's description: a TOML file with the arms' addresses and placement, the soft
safety limits, the grippers, the pump output, the cameras and the cloths.

Usage::

    cell = load_cell_file("cell.toml")        # CellFileError naming the field on a bad file
    cell.arms["blower"].host, cell.pump.output, cell.limits.max_tcp_speed

A minimal file (every other field has the default of the paper's cell, ``shared.envs.cell``)::

    [arms.left]
    host = "192.168.1.11"
    [arms.right]
    host = "192.168.1.12"
    [arms.blower]
    host = "192.168.1.13"

Sections: ``[arms.NAME]`` for left, right and blower (host, base position in the cell frame
in m, base yaw in degrees, workspace box ``box_min``/``box_max`` of the tool tip in the cell
frame); ``[limits]`` (table floor, clearance between arms, reach from each base, speed and
acceleration caps, the fling profile's caps, how old state may be); ``[grippers.left]`` (a
WSG50: host, port) and ``[grippers.right]`` (an RG2 on the right arm's tool output);
``[pump]`` (the blower arm's standard digital output, maximum on-time, the blow zone's box);
``[cameras.top|front|side]`` (kind realsense or opencv, serial or device, ``intrinsics`` and
``distortion``, an optional 4 x 4 camera-to-cell ``extrinsics``); ``[cloths]`` (names and flat
sizes in m); ``[bag]`` (where the bag cell's frame lies in the cell frame: the bag task's grips
and blows, ``shared.sim.bag``, are given in it) and ``[bags]`` (the bags' names, a simulated
bag's name such as bag-train, and each one's open threshold: m^2 of side-camera area,
the paper's A-hat, measured on the fully opened bag); ``[board]`` (the ChArUco board of
``bridge calibrate``: squares, sizes, where it lies on the table). Unknown keys are refused (a
typo must not silently keep a default).
"""

from __future__ import annotations

import ipaddress
import math
import tomllib
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import numpy as np

from shared.envs.cell import BLOWER_BASE, LEFT_BASE, RIGHT_BASE
from shared.validation import ConfigError

ARMS = ("left", "right", "blower")
CAMERAS = ("top", "front", "side")


class CellFileError(ConfigError):
    """A cell file that cannot be used: the message names the file, the field, the value and
    what was expected."""


Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class ArmSpec:
    host: str
    """The controller's address (RTDE on 30004, dashboard on 29999)."""
    base: Vec3 = (0.0, 0.0, 0.0)
    """The arm's base in the cell frame, m."""
    yaw_deg: float = 0.0
    """The base's rotation about z from the cell frame, degrees."""
    box_min: Vec3 = (-1.2, -1.2, 0.0)
    """The workspace box of the tool tip, cell frame, m: lower corner."""
    box_max: Vec3 = (1.2, 1.2, 1.6)
    """Upper corner."""
    tool_yaw_deg: float = 0.0
    """The tool's x axis when it points down, degrees about z from the cell's x (default: the
    base's yaw, so the wrist keeps the pose it has at the base's zero)."""
    tcp_offset: tuple[float, ...] = (0.0, 0.0, 0.15, 0.0, 0.0, 0.0)
    """The tool tip on the flange, a UR pose [x, y, z, rx, ry, rz] (m, rad): a WSG50 with
    fingers, an RG2, the nozzle on its bracket (``shared.envs.cell.TOOL_LENGTH``)."""
    home: Vec3 = (0.0, 0.0, 0.35)
    """Where the tool waits between primitives, cell frame, m: out of the top camera's view
    (the defaults: left (-0.45, 0.6, 0.3), right (0.45, 0.6, 0.3), blower (0, -0.7, 0.3))."""


@dataclass(frozen=True)
class Limits:
    table_z: float = 0.005
    """No tool tip below this height above the table, m."""
    min_clearance: float = 0.15
    """The least distance between any two tool tips, m."""
    reach_min: float = 0.15
    """The least distance of a target from its arm's base, m."""
    reach_max: float = 0.9
    """The greatest, m (the UR5 reaches 0.85 with margin for the tool)."""
    max_tcp_speed: float = 0.5
    """Tool speed cap of ordinary moves, m/s (the driver allows 3.0)."""
    max_tcp_acc: float = 1.2
    """Tool acceleration cap, m/s^2."""
    move_tcp_speed: float = 0.25
    """The tool speed the bridge's ordinary moves are made at, m/s (at most max_tcp_speed;
    half the simulator's for a first real cell: raise it once the cell is trusted)."""
    move_tcp_acc: float = 1.0
    """Their acceleration, m/s^2 (at most max_tcp_acc)."""
    fling_tcp_speed: float = 1.6
    """Tool speed cap of the fling profile, m/s."""
    fling_tcp_acc: float = 8.0
    """Tool acceleration cap of the fling profile, m/s^2."""
    max_joint_speed: float = 1.5
    """Joint speed cap, rad/s (the driver allows 3.14)."""
    max_state_age: float = 0.05
    """Motion is refused when an arm's state is older than this, s (ur_rtde keeps returning the
    last state after the controller disappears)."""
    path_step: float = 0.02
    """Path points are sampled every this many m along a move and checked too."""
    watchdog_hz: float = 1.0
    """The controllers' RTDE watchdog, Hz (0: off): each controller stops its arm's program
    when the bridge has not kicked it for 1 / watchdog_hz s; the supervisor's heartbeat thread
    kicks every arm four times a period, moving or waiting."""


@dataclass(frozen=True)
class GripperSpec:
    kind: str = "wsg50"
    """wsg50 (TCP text protocol) or rg2 (the arm's tool digital output)."""
    host: str = ""
    """The WSG50's address."""
    port: int = 1000
    """The WSG50's port."""
    tool_output: int = 0
    """The RG2's tool digital output on its arm."""
    force: float = 40.0
    """The WSG50's grip force, N (5-80)."""
    actuation_s: float = 1.0
    """How long the RG2's fingers take to close or open, s (it reports nothing back)."""


@dataclass(frozen=True)
class PumpSpec:
    output: int = 5
    """The blower arm's standard digital output that switches the pump (the original: DO5)."""
    max_on_s: float = 20.0
    """The pump switches off after this long on, s."""
    zone_min: Vec3 = (-0.2, -0.7, 0.0)
    """The blow zone (the nozzle tip must be inside it for the pump to run): lower corner."""
    zone_max: Vec3 = (0.2, -0.3, 0.2)
    """Upper corner."""


@dataclass(frozen=True)
class CameraSpec:
    kind: str = "realsense"
    """realsense (pyrealsense2), opencv (any VideoCapture source) or simulated (a simulated
    world's frames, ``simulated.camera``: the bridge's tests)."""
    serial: str = ""
    """The RealSense's serial number."""
    device: str = ""
    """The OpenCV source (an index such as "0", a file, a stream URL)."""
    extrinsics: tuple[tuple[float, ...], ...] | None = None
    """Camera-to-cell transform, 4 x 4 rows (none: not calibrated yet; ``dextairity bridge
    calibrate`` writes it)."""
    intrinsics: tuple[float, ...] | None = None
    """The colour image's pinhole model [fx, fy, cx, cy] in pixels (an OpenCV camera's from
    its own calibration; calibrate needs it)."""
    distortion: tuple[float, ...] | None = None
    """OpenCV's distortion coefficients [k1, k2, p1, p2, k3] (none: no distortion)."""


@dataclass(frozen=True)
class BoardSpec:
    """The ChArUco board ``bridge calibrate`` finds, lying face up on the table."""

    squares_x: int = 7
    """Squares along the board's x (its first side)."""
    squares_y: int = 5
    """Squares along its y."""
    square_m: float = 0.04
    """A square's side, m (measure the printed board)."""
    marker_m: float = 0.03
    """A marker's side, m."""
    dictionary: str = "DICT_5X5_100"
    """The ArUco dictionary (cv2.aruco's name)."""
    origin: Vec3 = (0.0, 0.0, 0.0)
    """Where the board's corner 0 (OpenCV's object-point origin: the top-left corner of the
    generated image) lies in the cell frame, m."""
    yaw_deg: float = 0.0
    """The direction of the board's x axis in the cell frame, degrees about z (its y axis
    then points 90 degrees clockwise of it, seen from above: the board lies face up)."""


@dataclass(frozen=True)
class BagCellSpec:
    """The bag cell (``bridge run --task bag-...``): the simulator's bag frame in the cell."""

    origin: Vec3 = (0.0, 0.0, 0.0)
    """Where the bag frame's origin lies in the cell frame, m (its axes are the cell's): the
    grasp box (mouth centres in y -0.1-0.1, z 0.53-0.67), the blow box (p_y -0.55 to -0.25,
    p_z 0.35-0.95) and the side camera's plane (x = 0) are in that frame."""
    hang_s: float = 1.0
    """Seconds the bag is left to stop swinging once the grippers hold it, before the first
    observation."""


@dataclass(frozen=True)
class CellFile:
    arms: dict[str, ArmSpec]
    limits: Limits = field(default_factory=Limits)
    grippers: dict[str, GripperSpec] = field(default_factory=dict)
    pump: PumpSpec = field(default_factory=PumpSpec)
    cameras: dict[str, CameraSpec] = field(default_factory=dict)
    cloths: dict[str, tuple[float, float]] = field(default_factory=dict)
    board: BoardSpec = field(default_factory=BoardSpec)
    path: str = ""
    bag: BagCellSpec = field(default_factory=BagCellSpec)
    bags: dict[str, float] = field(default_factory=dict)
    """Bag name -> open threshold, m^2 of side-camera area."""


_DEFAULT_BASES = {"left": LEFT_BASE, "right": RIGHT_BASE, "blower": BLOWER_BASE}
_DEFAULT_YAW = {"left": 0.0, "right": 180.0, "blower": 90.0}
_DEFAULT_HOME = {"left": (-0.45, 0.6, 0.3), "right": (0.45, 0.6, 0.3), "blower": (0.0, -0.6, 0.3)}


def _fail(where: str, msg: str) -> CellFileError:
    return CellFileError(f"{where}: {msg}")


def _number(where: str, v: Any) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        raise _fail(where, f"{v!r}: expected a finite number")
    return float(v)


def _vec3(where: str, v: Any) -> Vec3:
    if not isinstance(v, list | tuple) or len(v) != 3:
        raise _fail(where, f"{v!r}: expected [x, y, z] in m")
    return tuple(_number(f"{where}[{i}]", x) for i, x in enumerate(v))  # type: ignore[return-value]


def _section(cls, where: str, raw: Any, defaults: dict[str, Any] | None = None):
    """``cls`` from a TOML table: known keys only, each converted to its field's type."""
    if not isinstance(raw, dict):
        raise _fail(where, f"{raw!r}: expected a table")
    known = {f.name: f for f in fields(cls)}
    for k in raw:
        if k not in known:
            raise _fail(f"{where}.{k}", f"unknown key: expected one of {sorted(known)}")
    kw: dict[str, Any] = dict(defaults or {})
    for k, v in raw.items():
        f, at = known[k], f"{where}.{k}"
        t = str(f.type)
        if t == "Vec3":
            kw[k] = _vec3(at, v)
        elif t == "float":
            kw[k] = _number(at, v)
        elif t == "int":
            if isinstance(v, bool) or not isinstance(v, int):
                raise _fail(at, f"{v!r}: expected an integer")
            kw[k] = v
        elif t == "str":
            if not isinstance(v, str):
                raise _fail(at, f"{v!r}: expected a string")
            kw[k] = v
        elif k == "extrinsics":
            kw[k] = _matrix(at, v)
        else:  # intrinsics, distortion: a list of numbers
            n = {"intrinsics": 4, "distortion": 5, "tcp_offset": 6}[k]
            if not isinstance(v, list) or len(v) != n:
                raise _fail(at, f"{v!r}: expected a list of {n} numbers")
            kw[k] = tuple(_number(f"{at}[{i}]", x) for i, x in enumerate(v))
    try:
        return cls(**kw)
    except TypeError as e:  # a required field left out
        missing = [n for n, f in known.items() if n not in kw and _required(f)]
        raise _fail(where, f"missing {missing[0]!r}" if missing else str(e)) from None


def _required(f) -> bool:
    from dataclasses import MISSING

    return f.default is MISSING and f.default_factory is MISSING


def _matrix(where: str, v: Any) -> tuple[tuple[float, ...], ...]:
    if not isinstance(v, list) or len(v) != 4 or any(not isinstance(r, list) or len(r) != 4
                                                      for r in v):  # fmt: skip
        raise _fail(where, "expected a 4 x 4 matrix (four rows of four numbers)")
    m = tuple(tuple(_number(f"{where}[{i}][{j}]", x) for j, x in enumerate(r))
              for i, r in enumerate(v))  # fmt: skip
    if m[3] != (0.0, 0.0, 0.0, 1.0):
        raise _fail(where, f"last row {list(m[3])}: expected [0, 0, 0, 1] (a rigid transform)")
    return m


def _host(where: str, host: str) -> None:
    try:
        ipaddress.ip_address(host)
        return
    except ValueError:
        pass
    ok = host and all(c.isalnum() or c in "-." for c in host) and len(host) <= 253
    if not ok:
        raise _fail(where, f"{host!r}: expected an IP address or a host name")


def parse_cell(raw: dict[str, Any], path: str = "cell file") -> CellFile:
    """A CellFile from a parsed TOML document (see the module docstring)."""
    top = {"arms", "limits", "grippers", "pump", "cameras", "cloths", "board", "bag", "bags"}
    for k in raw:
        if k not in top:
            raise _fail(f"{path}: {k}", f"unknown section: expected one of {sorted(top)}")
    arms_raw = raw.get("arms")
    if not isinstance(arms_raw, dict):
        raise _fail(f"{path}: arms", f"missing: expected [arms.{ARMS[0]}], [arms.{ARMS[1]}] "
                    f"and [arms.{ARMS[2]}], each with a host")  # fmt: skip
    arms = {}
    for name in ARMS:
        if name not in arms_raw:
            raise _fail(f"{path}: arms.{name}", "missing: expected a table with its host")
        spec = _section(ArmSpec, f"{path}: arms.{name}", arms_raw[name],
                        {"base": _DEFAULT_BASES[name], "yaw_deg": _DEFAULT_YAW[name],
                         "home": _DEFAULT_HOME[name]})  # fmt: skip
        if "tool_yaw_deg" not in arms_raw[name]:
            spec = replace(spec, tool_yaw_deg=spec.yaw_deg)
        if np.linalg.norm(spec.tcp_offset[:3]) > 0.5:
            raise _fail(f"{path}: arms.{name}.tcp_offset", f"{list(spec.tcp_offset)}: expected "
                        "the tool tip within 0.5 m of the flange")  # fmt: skip
        _host(f"{path}: arms.{name}.host", spec.host)
        for i in range(3):
            if spec.box_min[i] >= spec.box_max[i]:
                raise _fail(f"{path}: arms.{name}.box_min[{i}]",
                            f"{spec.box_min[i]} >= box_max[{i}] = {spec.box_max[i]}: expected "
                            "a box with box_min below box_max")  # fmt: skip
        arms[name] = spec
    for k in arms_raw:
        if k not in ARMS:
            raise _fail(f"{path}: arms.{k}", f"unknown arm: expected one of {list(ARMS)}")
    hosts = [a.host for a in arms.values()]
    if len(set(hosts)) != len(hosts):
        raise _fail(f"{path}: arms", f"hosts {hosts}: expected one controller per arm")
    limits = _section(Limits, f"{path}: limits", raw.get("limits", {}))
    for name in ("min_clearance", "reach_max", "max_tcp_speed", "max_tcp_acc", "fling_tcp_speed",
                 "fling_tcp_acc", "max_joint_speed", "max_state_age", "path_step",
                 "move_tcp_speed", "move_tcp_acc"):  # fmt: skip
        if getattr(limits, name) <= 0:
            raise _fail(f"{path}: limits.{name}", f"{getattr(limits, name)}: expected > 0")
    for name, cap in (("move_tcp_speed", "max_tcp_speed"), ("move_tcp_acc", "max_tcp_acc")):
        if getattr(limits, name) > getattr(limits, cap):
            raise _fail(f"{path}: limits.{name}", f"{getattr(limits, name)}: expected at most "
                        f"limits.{cap} = {getattr(limits, cap)}")  # fmt: skip
    if not 0 <= limits.watchdog_hz <= 25.0:
        raise _fail(f"{path}: limits.watchdog_hz", f"{limits.watchdog_hz}: expected 0 (off) to "
                    "25 Hz (the heartbeat thread kicks at four times the rate)")  # fmt: skip
    if limits.max_tcp_speed > 3.0 or limits.fling_tcp_speed > 3.0:
        raise _fail(f"{path}: limits", "a tool speed cap above 3.0 m/s, the driver's limit")
    if limits.max_joint_speed > 3.14:
        raise _fail(f"{path}: limits.max_joint_speed", f"{limits.max_joint_speed}: expected "
                    "<= 3.14 rad/s, the driver's limit")  # fmt: skip
    if not limits.reach_min < limits.reach_max:
        raise _fail(f"{path}: limits.reach_min", f"{limits.reach_min}: expected below "
                    f"reach_max = {limits.reach_max}")  # fmt: skip
    grippers = {}
    for name, g in raw.get("grippers", {}).items():
        if name not in ("left", "right"):
            raise _fail(f"{path}: grippers.{name}", "unknown gripper: expected left or right")
        spec = _section(GripperSpec, f"{path}: grippers.{name}", g)
        if spec.kind not in ("wsg50", "rg2"):
            raise _fail(f"{path}: grippers.{name}.kind", f"{spec.kind!r}: expected wsg50 or rg2")
        if spec.kind == "wsg50":
            _host(f"{path}: grippers.{name}.host", spec.host)
        if not 5.0 <= spec.force <= 80.0:
            raise _fail(f"{path}: grippers.{name}.force", f"{spec.force}: expected 5-80 N (the "
                        "WSG50's range)")  # fmt: skip
        if not 0.0 <= spec.actuation_s <= 10.0:
            raise _fail(f"{path}: grippers.{name}.actuation_s", f"{spec.actuation_s}: expected "
                        "0-10 s")  # fmt: skip
        if not 0 <= spec.tool_output <= 1:
            raise _fail(f"{path}: grippers.{name}.tool_output", f"{spec.tool_output}: expected "
                        "0 or 1 (a UR tool output)")  # fmt: skip
        grippers[name] = spec
    pump = _section(PumpSpec, f"{path}: pump", raw.get("pump", {}))
    if not 0 <= pump.output <= 7:
        raise _fail(f"{path}: pump.output", f"{pump.output}: expected a standard digital output "
                    "0-7 of the blower arm")  # fmt: skip
    if pump.max_on_s <= 0:
        raise _fail(f"{path}: pump.max_on_s", f"{pump.max_on_s}: expected > 0")
    cameras = {}
    for name, c in raw.get("cameras", {}).items():
        if name not in CAMERAS:
            raise _fail(f"{path}: cameras.{name}", f"unknown camera: expected one of "
                        f"{list(CAMERAS)}")  # fmt: skip
        spec = _section(CameraSpec, f"{path}: cameras.{name}", c)
        if spec.kind not in ("realsense", "opencv", "simulated"):
            raise _fail(f"{path}: cameras.{name}.kind", f"{spec.kind!r}: expected realsense, "
                        "opencv or simulated (a simulated world's camera)")  # fmt: skip
        if spec.kind == "opencv" and not spec.device:
            raise _fail(f"{path}: cameras.{name}.device", "missing: an opencv camera needs its "
                        "source (an index, a file or a URL)")  # fmt: skip
        if spec.kind == "simulated" and ":" not in spec.device:
            raise _fail(f"{path}: cameras.{name}.device", f"{spec.device!r}: a simulated camera "
                        "needs its world's frame server, HOST:PORT")  # fmt: skip
        if spec.intrinsics is not None and (min(spec.intrinsics[:2]) <= 0
                                            or min(spec.intrinsics[2:]) < 0):  # fmt: skip
            raise _fail(f"{path}: cameras.{name}.intrinsics", f"{list(spec.intrinsics)}: "
                        "expected fx, fy > 0 and cx, cy >= 0 in pixels")  # fmt: skip
        cameras[name] = spec
    cloths = {}
    for name, size in raw.get("cloths", {}).items():
        at = f"{path}: cloths.{name}"
        if not isinstance(size, list) or len(size) != 2:
            raise _fail(at, f"{size!r}: expected [width, length] in m")
        w, h = (_number(f"{at}[{i}]", x) for i, x in enumerate(size))
        if not (0.05 <= w <= 3.0 and 0.05 <= h <= 3.0):
            raise _fail(at, f"{size!r}: expected sides of 0.05-3.0 m")
        cloths[name] = (w, h)
    board = _section(BoardSpec, f"{path}: board", raw.get("board", {}))
    for name in ("squares_x", "squares_y"):
        if not 3 <= getattr(board, name) <= 30:
            raise _fail(f"{path}: board.{name}", f"{getattr(board, name)}: expected 3-30")
    if not 0 < board.marker_m < board.square_m <= 0.5:
        raise _fail(f"{path}: board.marker_m", f"{board.marker_m} with square_m = "
                    f"{board.square_m}: expected 0 < marker_m < square_m <= 0.5 m")  # fmt: skip
    bag = _section(BagCellSpec, f"{path}: bag", raw.get("bag", {}))
    if not 0.0 <= bag.hang_s <= 60.0:
        raise _fail(f"{path}: bag.hang_s", f"{bag.hang_s}: expected 0-60 s")
    bags = {}
    for name, threshold in raw.get("bags", {}).items():
        at = f"{path}: bags.{name}"
        a = _number(at, threshold)
        if not 0.001 <= a <= 1.0:
            raise _fail(at, f"{threshold!r}: expected the bag's open threshold, 0.001-1.0 m^2 of "
                        "side-camera area")  # fmt: skip
        bags[name] = a
    return CellFile(arms, limits, grippers, pump, cameras, cloths, board, path, bag, bags)


def load_cell_file(path: str | Path) -> CellFile:
    """Read and check a cell file (TOML)."""
    p = Path(path)
    try:
        raw = tomllib.loads(p.read_text())
    except FileNotFoundError:
        raise CellFileError(f"cell file {str(p)!r}: not found") from None
    except tomllib.TOMLDecodeError as e:
        raise CellFileError(f"cell file {str(p)!r}: not valid TOML ({e})") from None
    return parse_cell(raw, str(p))

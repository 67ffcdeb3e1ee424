"""The robot cell: where the three UR5s stand and whether an action's poses are reachable.

Usage::

    cell = Cell()
    why = cell.check_grasp(left_point, right_point)      # "" when both arms can grasp
    why = cell.check_hold(half_width=0.45, height=0.3)   # lift / stretch / hold poses
    why = cell.check_blower(x=0.05, yaw=np.radians(20))

Placement (derived from the paper's numbers; its Fig. 2 images are not in the text): the two
gripper arms face each other across the workspace like FlingBot's, bases 1.5 m apart on the
x axis at (-0.75, 0, 0) and (0.75, 0, 0), so each reaches its own half of the 1.1 m workspace
and the grippers' line (y = -0.40) with the cloth held up to 1.0 m wide. The blower arm stands
in front of that line at (0, -0.95, 0): the nozzle 5 cm in front of the grippers' line, 3 cm
above the table, pitch -10 deg, sweeping p_x in [-0.1, 0.1] m and yaw in [-30, 30] deg, is
0.45-0.6 m from its base. Grippers and the nozzle are modelled as a tool 0.15 m long along the
flange axis (a WSG50 with fingers; a nozzle on a bracket). A pose is reachable when the UR5
model's IK lands within 5 mm and 3 deg of it (``ur5.UR5Kinematics.reach``).
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from shared.envs.ur5 import UR5Kinematics
from shared.sim.scenes import NOZZLE_BEHIND, NOZZLE_HEIGHT, NOZZLE_PITCH

LEFT_BASE = (-0.75, 0.0, 0.0)
RIGHT_BASE = (0.75, 0.0, 0.0)
BLOWER_BASE = (0.0, -0.95, 0.0)
TOOL_LENGTH = 0.15
"""Flange to gripper fingertip / nozzle tip, m."""
GRIPPER_LINE_Y = -0.40


class Cell:
    """The three arms' kinematic models (one PyBullet DIRECT world each)."""

    def __init__(self) -> None:
        self.left = UR5Kinematics("left", LEFT_BASE)
        self.right = UR5Kinematics("right", RIGHT_BASE)
        self.blower = UR5Kinematics("blower", BLOWER_BASE)

    def close(self) -> None:
        for arm in (self.left, self.right, self.blower):
            arm.close()

    def _down(self, arm: UR5Kinematics, tip: npt.ArrayLike, what: str) -> str:
        tip = np.asarray(tip, np.float64)
        r = arm.reach(tip + (0.0, 0.0, TOOL_LENGTH), down=True)
        return "" if r.ok else f"{what}: {r.reason}"

    def check_grasp(self, left_point: npt.ArrayLike, right_point: npt.ArrayLike) -> str:
        """Why the left / right arm cannot grasp these points from above ("" if both can)."""
        return self._down(self.left, left_point, "left grasp") or self._down(
            self.right, right_point, "right grasp"
        )

    def check_pick(self, point: npt.ArrayLike) -> str:
        """Single-arm pick or place at ``point``: either arm ("" if one can)."""
        a = self._down(self.left, point, "pick")
        return "" if not a else self._down(self.right, point, "pick")

    def check_hold(self, half_width: float, height: float, y: float = GRIPPER_LINE_Y) -> str:
        """Both grippers at (-+half_width, y, height), fingers down."""
        return self._down(self.left, (-half_width, y, height), "left hold") or self._down(
            self.right, (half_width, y, height), "right hold"
        )

    def check_blower(self, x: float, yaw: float, y_line: float = GRIPPER_LINE_Y) -> str:
        """The nozzle at the paper's pose, offset x and turned by yaw ("" if reachable)."""
        tip = np.array([x, y_line - NOZZLE_BEHIND, NOZZLE_HEIGHT])
        rot = nozzle_rotation(yaw)
        flange = tip - TOOL_LENGTH * rot[:, 2]  # the flange sits behind the tip
        r = self.blower.reach(flange, orientation=_quaternion(rot))
        return "" if r.ok else f"blower pose: {r.reason}"


def nozzle_rotation(yaw: float, pitch: float = NOZZLE_PITCH) -> npt.NDArray[np.float64]:
    """The nozzle's axes in the cell frame (3 x 3, columns x, y, z) at blow yaw ``yaw``: its z
    (the jet) along +y turned by yaw toward -x and pitched by ``pitch`` (negative: down; the
    cloth task's NOZZLE_PITCH, the bag task's r_x); the rotation taking z to the jet about the
    horizontal axis z x jet."""
    d = np.array(
        [-math.sin(yaw) * math.cos(pitch), math.cos(yaw) * math.cos(pitch), math.sin(pitch)]
    )
    z = np.array([0.0, 0.0, 1.0])
    axis = np.cross(z, d)
    s, c = float(np.linalg.norm(axis)), float(np.dot(z, d))
    k = axis / s
    kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + s * kx + (1 - c) * kx @ kx  # Rodrigues: angle atan2(s, c) about k


def _quaternion(r: npt.NDArray[np.float64]) -> tuple[float, float, float, float]:
    """(x, y, z, w) of a rotation matrix (its angle below pi)."""
    w = math.sqrt(max(0.0, 1.0 + r[0, 0] + r[1, 1] + r[2, 2])) / 2
    return ((r[2, 1] - r[1, 2]) / (4 * w), (r[0, 2] - r[2, 0]) / (4 * w),
            (r[1, 0] - r[0, 1]) / (4 * w), w)  # fmt: skip

"""A UR5 kinematic model in PyBullet, written from the published DH parameters, and the cell's
reach checks.

Usage::

    arm = UR5Kinematics("left", base=(-0.75, 0.0, 0.0), base_yaw=0.0)
    ok = arm.reach((-0.2, -0.4, 0.3), down=True)    # Reach(ok=True, error_m=0.0004, ...)
    if not ok.ok:
        print(ok.reason)

The URDF is generated from Universal Robots' DH table for the UR5 (d1 0.089159, a2 -0.425,
a3 -0.39225, d4 0.10915, d5 0.09465, d6 0.0823 m; alpha pi/2, 0, 0, pi/2, -pi/2, 0): each joint's
origin is the fixed part of the previous DH transform, so PyBullet's forward kinematics equal
the DH product exactly (a test checks it). Reach is checked by PyBullet's damped least-squares
IK from several seeds, verified by forward kinematics: a pose is reachable when some solution
lands within 5 mm and 3 degrees of it.
"""

from __future__ import annotations

import math
import os
import tempfile
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from shared.validation import check_finite, check_shape

DH_D = (0.089159, 0.0, 0.0, 0.10915, 0.09465, 0.0823)
DH_A = (0.0, -0.425, -0.39225, 0.0, 0.0, 0.0)
DH_ALPHA = (math.pi / 2, 0.0, 0.0, math.pi / 2, -math.pi / 2, 0.0)
MAX_REACH = 0.85
"""Universal Robots' stated UR5 reach (m, from the base axis to the flange)."""
JOINT_SPEED = math.pi
"""UR5 joint speed limit, rad/s (180 deg/s on every joint)."""
TOOL_SPEED = 1.0
"""Tool speed limit used for every primitive, m/s."""


def _vec(field: str, value: npt.ArrayLike, n: int) -> npt.NDArray[np.float64]:
    arr = np.asarray(value, np.float64)
    check_shape(field, arr, (n,))
    check_finite(field, arr)
    return arr


def dh_forward(q: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """Flange pose (4 x 4) in the base frame from the DH table (the reference for the URDF)."""
    q = np.asarray(q, np.float64)
    t = np.eye(4)
    for i in range(6):
        ct, st = math.cos(q[i]), math.sin(q[i])
        ca, sa = math.cos(DH_ALPHA[i]), math.sin(DH_ALPHA[i])
        t = t @ np.array(
            [
                [ct, -st * ca, st * sa, DH_A[i] * ct],
                [st, ct * ca, -ct * sa, DH_A[i] * st],
                [0.0, sa, ca, DH_D[i]],
                [0.0, 0.0, 0.0, 1.0],
            ]
        )
    return t


def ur5_urdf() -> str:
    """The UR5's kinematic chain as URDF text (links with small inertias, no meshes)."""
    joints = []
    prev_a, prev_alpha = 0.0, 0.0
    for i in range(6):
        d = DH_D[i]
        # Tx(a_{i-1}) Rx(alpha_{i-1}) Tz(d_i) = T(a, -sin(alpha) d, cos(alpha) d) Rx(alpha).
        xyz = (prev_a, -math.sin(prev_alpha) * d, math.cos(prev_alpha) * d)
        joints.append((xyz, (prev_alpha, 0.0, 0.0)))
        prev_a, prev_alpha = DH_A[i], DH_ALPHA[i]
    link = (
        '<link name="{n}"><inertial><mass value="{m}"/><origin xyz="0 0 0"/>'
        '<inertia ixx="0.01" iyy="0.01" izz="0.01" ixy="0" ixz="0" iyz="0"/></inertial></link>'
    )
    parts = ['<?xml version="1.0"?>', '<robot name="ur5">', link.format(n="base_link", m=4.0)]
    names = ["shoulder", "upper_arm", "forearm", "wrist_1", "wrist_2", "wrist_3"]
    parent = "base_link"
    for i, ((x, y, z), (r, p, yw)) in enumerate(joints):
        child = f"{names[i]}_link"
        parts.append(link.format(n=child, m=1.0))
        parts.append(
            f'<joint name="{names[i]}_joint" type="revolute"><parent link="{parent}"/>'
            f'<child link="{child}"/><origin xyz="{x:.6f} {y:.6f} {z:.6f}" '
            f'rpy="{r:.9f} {p:.9f} {yw:.9f}"/><axis xyz="0 0 1"/>'
            f'<limit lower="{-2 * math.pi:.6f}" upper="{2 * math.pi:.6f}" effort="150" '
            f'velocity="{JOINT_SPEED:.6f}"/></joint>'
        )
        parent = child
    parts.append(link.format(n="flange", m=0.1))
    parts.append(
        '<joint name="flange_joint" type="fixed"><parent link="wrist_3_link"/>'
        '<child link="flange"/><origin xyz="0 0 0" rpy="0 0 0"/></joint>'
    )
    parts.append("</robot>")
    return "\n".join(parts)


@dataclass(frozen=True)
class Reach:
    """The outcome of a reach check."""

    ok: bool
    error_m: float
    """Position error of the best IK solution, m."""
    joints: tuple[float, ...]
    """That solution's joint angles, rad."""
    reason: str = ""
    """Why the pose is not reachable (empty when it is)."""


def _down_quat(yaw: float) -> tuple[float, float, float, float]:
    """Tool z pointing down (-z world), rotated by ``yaw`` about the vertical."""
    import pybullet as pb

    return tuple(pb.getQuaternionFromEuler((math.pi, 0.0, yaw)))  # type: ignore[return-value]


class UR5Kinematics:
    """One UR5 at a base pose in the cell, in its own PyBullet DIRECT world."""

    SEEDS = (
        (0.0, -1.57, 1.57, -1.57, -1.57, 0.0),
        (3.14, -1.57, 1.57, -1.57, -1.57, 0.0),
        (0.0, -1.0, 2.0, -2.5, -1.57, 0.0),
        (1.57, -1.2, 1.8, -2.2, -1.57, 0.0),
        (-1.57, -1.2, 1.8, -2.2, -1.57, 0.0),
    )

    def __init__(self, name: str, base: npt.ArrayLike, base_yaw: float = 0.0) -> None:
        import pybullet as pb

        self.name = name
        self.base = _vec(f"{name}.base", base, 3)
        self.base_yaw = float(base_yaw)
        self._pb = pb
        self._cid = pb.connect(pb.DIRECT)
        fd, path = tempfile.mkstemp(suffix=".urdf")
        try:
            with os.fdopen(fd, "w") as f:
                f.write(ur5_urdf())
            self._robot = pb.loadURDF(
                path,
                basePosition=self.base.tolist(),
                baseOrientation=pb.getQuaternionFromEuler((0, 0, self.base_yaw)),
                useFixedBase=True,
                physicsClientId=self._cid,
            )
        finally:
            os.unlink(path)
        self._flange = 6

    def close(self) -> None:
        if self._cid is not None:
            self._pb.disconnect(physicsClientId=self._cid)
            self._cid = None

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:
            pass

    def forward(self, q: npt.ArrayLike) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
        """Flange position and quaternion (x, y, z, w) in the world for joint angles q."""
        pb = self._pb
        for j, a in enumerate(np.asarray(q, np.float64)):
            pb.resetJointState(self._robot, j, float(a), physicsClientId=self._cid)
        st = pb.getLinkState(
            self._robot, self._flange, computeForwardKinematics=True, physicsClientId=self._cid
        )
        return np.array(st[4]), np.array(st[5])

    def reach(
        self,
        position: npt.ArrayLike,
        orientation: npt.ArrayLike | None = None,
        down: bool = False,
        yaw: float = 0.0,
        tol_m: float = 0.005,
        tol_deg: float = 3.0,
    ) -> Reach:
        """Whether the flange can be at ``position`` (world, m) with ``orientation``
        (quaternion x, y, z, w), or pointing down with ``yaw`` when ``down``, or any
        orientation when neither is given."""
        pb = self._pb
        p = _vec(f"{self.name} target position", position, 3)
        quat = None
        if orientation is not None:
            quat = _vec(f"{self.name} target orientation", orientation, 4)
            quat = quat / np.linalg.norm(quat)
        elif down:
            quat = np.array(_down_quat(yaw))
        dist = float(np.linalg.norm(p - self.base - (0, 0, DH_D[0])))
        if dist > MAX_REACH + 0.05:
            return Reach(
                False,
                dist - MAX_REACH,
                (),
                f"{self.name}: ({p[0]:.3f}, {p[1]:.3f}, {p[2]:.3f}) is {dist:.2f} m from the "
                f"shoulder, beyond the UR5's {MAX_REACH} m reach",
            )
        best: Reach | None = None
        for seed in self.SEEDS:
            for j, a in enumerate(seed):
                pb.resetJointState(self._robot, j, a, physicsClientId=self._cid)
            kwargs = {"targetOrientation": quat.tolist()} if quat is not None else {}
            q = pb.calculateInverseKinematics(
                self._robot,
                self._flange,
                p.tolist(),
                maxNumIterations=200,
                residualThreshold=1e-5,
                physicsClientId=self._cid,
                **kwargs,
            )
            pos, rot = self.forward(q)
            err = float(np.linalg.norm(pos - p))
            ang = 0.0
            if quat is not None:
                dot = min(1.0, abs(float(np.dot(rot, quat))))
                ang = math.degrees(2 * math.acos(dot))
            ok = err <= tol_m and ang <= tol_deg
            if ok:
                return Reach(True, err, tuple(float(a) for a in q))
            if best is None or err < best.error_m:
                best = Reach(
                    False,
                    err,
                    tuple(float(a) for a in q),
                    f"{self.name}: no joint solution reaches ({p[0]:.3f}, {p[1]:.3f}, "
                    f"{p[2]:.3f}) within {tol_m * 1e3:.0f} mm / {tol_deg:.0f} deg "
                    f"(best: {err * 1e3:.0f} mm, {ang:.0f} deg)",
                )
        assert best is not None
        return best

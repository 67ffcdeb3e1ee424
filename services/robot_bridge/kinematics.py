"""The UR5's kinematics from its DH table (``shared.envs.ur5``): UR poses and rotation
vectors, forward kinematics through a TCP offset, and the inverse kinematics a UR controller's
linear move solves from the arm's current joints. The simulated controller moves with them;
the safety supervisor checks with them that a target can be reached before it is sent.

Usage::

    goal = pose_to_matrix([0.3, -0.2, 0.4, 3.14, 0.0, 0.0])        # base frame
    q = solve_ik(goal, seed=current_q, tcp=pose_to_matrix(tcp_offset))  # None: unreachable
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

from shared.envs.ur5 import DH_A, DH_ALPHA, DH_D, dh_forward


def rotvec_to_matrix(r: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """Rotation matrix of a rotation vector (axis times angle, rad), as UR poses carry it."""
    r = np.asarray(r, np.float64)
    th = float(np.linalg.norm(r))
    if th < 1e-12:
        return np.eye(3)
    kx, ky, kz = r / th
    k = np.array([[0.0, -kz, ky], [kz, 0.0, -kx], [-ky, kx, 0.0]])
    return np.eye(3) + math.sin(th) * k + (1.0 - math.cos(th)) * (k @ k)


def matrix_to_rotvec(m: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """Rotation vector of a rotation matrix (through the quaternion: exact near pi too)."""
    m = np.asarray(m, np.float64)
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    if tr > max(m[0, 0], m[1, 1], m[2, 2]):
        w = math.sqrt(1.0 + tr) / 2
        v = np.array([m[2, 1] - m[1, 2], m[0, 2] - m[2, 0], m[1, 0] - m[0, 1]]) / (4 * w)
    else:
        i = int(np.argmax(np.diag(m)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = math.sqrt(max(1.0 + m[i, i] - m[j, j] - m[k, k], 1e-300)) * 2
        v = np.zeros(3)
        v[i], v[j], v[k] = s / 4, (m[j, i] + m[i, j]) / s, (m[k, i] + m[i, k]) / s
        w = (m[k, j] - m[j, k]) / s
    if w < 0:
        v, w = -v, -w
    n = float(np.linalg.norm(v))
    return v * (2 * math.atan2(n, w) / n) if n > 1e-12 else np.zeros(3)


def pose_to_matrix(pose: Sequence[float]) -> npt.NDArray[np.float64]:
    """4 x 4 transform of a UR pose [x, y, z, rx, ry, rz]."""
    t = np.eye(4)
    t[:3, :3] = rotvec_to_matrix(pose[3:6])
    t[:3, 3] = pose[:3]
    return t


def matrix_to_pose(t: npt.NDArray[np.float64]) -> tuple[float, ...]:
    """UR pose [x, y, z, rx, ry, rz] of a 4 x 4 transform."""
    return (*(float(x) for x in t[:3, 3]), *(float(x) for x in matrix_to_rotvec(t[:3, :3])))


def tcp_matrix(q: Sequence[float], tcp: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """The TCP in the base frame: the flange (``dh_forward``) through the TCP offset."""
    return dh_forward(q) @ tcp


def _frames(q: Sequence[float]) -> list[npt.NDArray[np.float64]]:
    """The base, each joint's frame and the flange: ``dh_forward``'s product of the same DH
    table, every partial product kept (for the Jacobian)."""
    out = [np.eye(4)]
    for i in range(6):
        ct, st = math.cos(q[i]), math.sin(q[i])
        ca, sa = math.cos(DH_ALPHA[i]), math.sin(DH_ALPHA[i])
        link = np.array([[ct, -st * ca, st * sa, DH_A[i] * ct],
                         [st, ct * ca, -ct * sa, DH_A[i] * st],
                         [0.0, sa, ca, DH_D[i]],
                         [0.0, 0.0, 0.0, 1.0]])  # fmt: skip
        out.append(out[-1] @ link)
    return out


def _pose_error(goal: npt.NDArray[np.float64], t: npt.NDArray[np.float64]):
    return np.concatenate([goal[:3, 3] - t[:3, 3], matrix_to_rotvec(goal[:3, :3] @ t[:3, :3].T)])


def solve_ik(
    goal: npt.NDArray[np.float64],
    seed: Sequence[float],
    tcp: npt.NDArray[np.float64],
    iterations: int = 80,
) -> npt.NDArray[np.float64] | None:
    """Joint angles near ``seed`` that put the TCP at ``goal`` (4 x 4, base frame): damped
    least squares on the geometric Jacobian, steps limited to 5 cm / 0.3 rad; None when it
    does not converge to 1e-7 m / 1e-6 rad or leaves the joints' +-360 deg."""
    q = np.array(seed, np.float64)
    jac = np.empty((6, 6))
    for _ in range(iterations):
        frames = _frames(q)
        t = frames[6] @ tcp
        err = _pose_error(goal, t)
        ep, er = float(np.linalg.norm(err[:3])), float(np.linalg.norm(err[3:]))
        if ep < 1e-7 and er < 1e-6:
            return q if np.all(np.abs(q) <= 2 * math.pi) else None
        err *= min(1.0, 0.05 / max(ep, 1e-12), 0.3 / max(er, 1e-12))
        axes = np.stack(frames[:6])  # joint j turns about frame j's z axis, through its origin
        jac[:3], jac[3:] = np.cross(axes[:, :3, 2], t[:3, 3] - axes[:, :3, 3]).T, axes[:, :3, 2].T
        q = q + jac.T @ np.linalg.solve(jac @ jac.T + 1e-6 * np.eye(6), err)
    return None

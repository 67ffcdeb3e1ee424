"""The edge-coincident grasp on synthetic masks, and the UR5 model against its DH table."""

from __future__ import annotations

import math

import numpy as np
import pybullet as pb
import pytest

from shared.envs.contract import Observation
from shared.envs.grasp import edge_coincident_grasp
from shared.envs.ur5 import MAX_REACH, UR5Kinematics, dh_forward
from shared.policies.heuristic import heuristic_grasp_points
from shared.sim.render import Cameras


def _rect_mask(cams: Cameras, x0: float, x1: float, y0: float, y1: float, z: float = 0.02):
    r = cams.config.resolution
    vv, uu = np.mgrid[0:r, 0:r]
    xy = cams.top_pixel_to_world(np.stack([uu, vv], axis=-1))
    mask = (xy[..., 0] >= x0) & (xy[..., 0] <= x1) & (xy[..., 1] >= y0) & (xy[..., 1] <= y1)
    depth = np.where(mask, cams.config.camera_height - z, cams.config.camera_height)
    return mask, depth


def test_grasp_line_ends_at_the_mask_edges() -> None:
    cams = Cameras()
    mask, depth = _rect_mask(cams, -0.3, 0.2, -0.1, 0.25)
    c = cams.world_to_top_pixel([0.0, 0.1])
    g = edge_coincident_grasp(mask, depth, cams, (c[0], c[1]), angle=0.0)
    assert g.ok
    left, right = g.points
    px = cams.top_pixel_size
    assert left[0] == pytest.approx(-0.3, abs=px) and right[0] == pytest.approx(0.2, abs=px)
    assert left[1] == pytest.approx(0.1, abs=px) and right[1] == pytest.approx(0.1, abs=px)
    assert left[2] == pytest.approx(0.02) and right[2] == pytest.approx(0.02)
    # A diagonal line (image angle 45 deg: +u and +v, i.e. +x and -y) ends on the edges too:
    # at the top edge going left, at the bottom-right corner going right.
    g = edge_coincident_grasp(mask, depth, cams, (c[0], c[1]), angle=math.pi / 4)
    assert g.ok
    left, right = g.points
    assert left[0] == pytest.approx(-0.15, abs=2 * px) and left[1] == pytest.approx(
        0.25, abs=2 * px
    )
    assert right[0] == pytest.approx(0.2, abs=2 * px) and right[1] == pytest.approx(
        -0.1, abs=2 * px
    )


def test_grasp_rejections() -> None:
    cams = Cameras()
    mask, depth = _rect_mask(cams, -0.3, 0.2, -0.1, 0.25)
    off = cams.world_to_top_pixel([0.4, 0.4])
    g = edge_coincident_grasp(mask, depth, cams, (off[0], off[1]), angle=0.0)
    assert not g.ok and "not on the cloth" in g.reason
    narrow, ndepth = _rect_mask(cams, -0.02, 0.04, -0.3, 0.3)
    c = cams.world_to_top_pixel([0.0, 0.0])
    g = edge_coincident_grasp(narrow, ndepth, cams, (c[0], c[1]), angle=0.0)
    assert not g.ok and "closer than 0.1 m" in g.reason
    # Along the long side the same strip is a valid grasp.
    assert edge_coincident_grasp(narrow, ndepth, cams, (c[0], c[1]), angle=math.pi / 2).ok
    with pytest.raises(ValueError, match="angle"):
        edge_coincident_grasp(mask, depth, cams, (c[0], c[1]), angle=float("nan"))
    with pytest.raises(ValueError, match=r"pixel = \(300"):
        edge_coincident_grasp(mask, depth, cams, (300, 10), angle=0.0)


class _FlatCloth:
    """One flat cloth, 0.5 x 0.35 m, as the top camera sees it (``obs``)."""

    def __init__(self) -> None:
        gx, gy = np.meshgrid(np.linspace(-0.3, 0.2, 11), np.linspace(-0.1, 0.25, 8))
        self.x = np.stack([gx.ravel(), gy.ravel(), np.full(gx.size, 0.02)], axis=1)
        tri = []
        for j in range(7):
            for i in range(10):
                k = j * 11 + i
                tri += [(k, k + 1, k + 12), (k, k + 12, k + 11)]
        self.tri = np.array(tri, np.int64)

    def obs(self, cams: Cameras) -> Observation:
        v = cams.top(self.x, self.tri, (200, 60, 60))
        return Observation(v.rgb, v.depth, v.mask, 0.5)


def test_heuristic_pair_is_the_farthest_sampled_pair_accepted() -> None:
    cams, sim = Cameras(), _FlatCloth()
    obs = sim.obs(cams)
    tried: list = []
    assert heuristic_grasp_points(obs, cams, np.random.default_rng(4), accept=tried.append) is None
    assert len(tried) == 100
    # The sampled pairs, drawn as the heuristic draws them: tried farthest first.
    view = cams.top(sim.x, sim.tri, (200, 60, 60))
    vs, us = np.nonzero(view.mask)
    rng = np.random.default_rng(4)
    a, b = rng.integers(len(us), size=100), rng.integers(len(us), size=100)
    d2 = (us[a] - us[b]) ** 2 + (vs[a] - vs[b]) ** 2
    assert sorted(d2.tolist(), reverse=True) == [
        round(float(np.sum((p[:2] - q[:2]) ** 2)) / cams.top_pixel_size**2) for p, q in tried
    ]
    # Without a test it is the paper's pick, the farthest pair.
    far = heuristic_grasp_points(obs, cams, np.random.default_rng(4))
    k = int(np.argmax(d2))
    assert np.array_equal(far[0], tried[0][0]) and np.array_equal(far[1], tried[0][1])
    assert np.allclose(far[0][:2], cams.top_pixel_to_world([us[a[k]], vs[a[k]]]))

    # With one, the farthest pair it accepts (here: both points left of x = 0).
    def left(pts) -> bool:
        return pts[0][0] < 0 and pts[1][0] < 0

    got = heuristic_grasp_points(obs, cams, np.random.default_rng(4), accept=left)
    ok = [p for p in tried if left(p)]
    assert ok and not left(tried[0])
    assert np.array_equal(got[0], ok[0][0]) and np.array_equal(got[1], ok[0][1])
    width = [float(np.linalg.norm(p[:2] - q[:2])) for p, q in ok]
    assert float(np.linalg.norm(got[0][:2] - got[1][:2])) == max(width)


def test_urdf_forward_kinematics_equal_the_dh_table() -> None:
    arm = UR5Kinematics("test", base=(0.0, 0.0, 0.0))
    rng = np.random.default_rng(3)
    for _ in range(5):
        q = rng.uniform(-math.pi, math.pi, 6)
        pos, quat = arm.forward(q)
        ref = dh_forward(q)
        rot = np.array(pb.getMatrixFromQuaternion(quat.tolist())).reshape(3, 3)
        assert np.abs(pos - ref[:3, 3]).max() < 1e-6
        assert np.abs(rot - ref[:3, :3]).max() < 1e-6
    arm.close()


def test_reach_accepts_near_and_rejects_far_with_the_reason() -> None:
    arm = UR5Kinematics("left", base=(-0.75, 0.0, 0.0))
    near = arm.reach((-0.35, -0.2, 0.2), down=True)
    assert near.ok, near.reason
    pos, _ = arm.forward(near.joints)
    assert np.linalg.norm(pos - (-0.35, -0.2, 0.2)) < 0.005
    far = arm.reach((0.5, 0.5, 0.05), down=True)
    assert not far.ok
    assert "left" in far.reason and f"{MAX_REACH} m reach" in far.reason
    with pytest.raises(ValueError, match="target position"):
        arm.reach((0.0, float("inf"), 0.0))
    arm.close()


@pytest.mark.parametrize(
    ("q", "tool0"),
    [
        ((0, 0, 0, 0, 0, 0), (-0.81725, -0.19145, -0.00549)),
        ((0, -math.pi / 2, 0, -math.pi / 2, 0, 0), (0.0, -0.19145, 1.00106)),
    ],
)
def test_model_matches_the_published_forward_kinematics(q, tool0) -> None:
    arm = UR5Kinematics("test", base=(0.0, 0.0, 0.0))
    pos, _ = arm.forward(q)
    assert np.allclose(pos, tool0, atol=2e-5)
    arm.close()


def test_cell_reach_rejects_with_the_arm_and_the_reason() -> None:
    from shared.envs.cell import Cell

    cell = Cell()
    ok = cell.check_grasp(np.array([-0.3, -0.1, 0.01]), np.array([0.3, 0.1, 0.01]))
    assert ok == ""
    # Both points far in one corner: the arm on the other side cannot get there.
    bad = cell.check_grasp(np.array([0.35, 0.5, 0.01]), np.array([0.5, 0.5, 0.01]))
    assert "left" in bad and "reach" in bad
    assert cell.check_blower(x=0.0, yaw=0.0) == ""
    assert cell.check_hold(half_width=0.5, height=0.3) == ""
    assert "reach" in cell.check_hold(half_width=0.05, height=1.2)

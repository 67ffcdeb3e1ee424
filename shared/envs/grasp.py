"""The edge-coincident dual-arm grasp (DextAIRity and FlingBot+) from a pixel and an angle.

Usage::

    g = edge_coincident_grasp(view.mask, view.depth, cams, pixel=(130, 90), angle=0.4)
    if g.ok:
        left, right = g.points          # world (x, y, z), left has the smaller x
    else:
        print(g.reason)                 # the episode ends

The line through pixel C = (u, v) at ``angle`` (radians, in the image: 0 = along +u) is
extended in both directions to the cloth mask: the grasp points are the cloth pixels on it
farthest from C on either side, their height read from the depth image. No grasp when C is not
on the cloth or the two points are closer than ``min_width`` (0.1 m).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from shared.sim.render import Cameras
from shared.validation import check_finite, check_shape

MIN_WIDTH = 0.1
"""The paper: no grasp when the two points are closer than 0.1 m."""


@dataclass(frozen=True)
class Grasp:
    """An edge-coincident grasp, or why there is none."""

    ok: bool
    points: tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]] | None = None
    """World (x, y, z) of the two grasp points, the one with the smaller x first."""
    pixels: tuple[tuple[int, int], tuple[int, int]] | None = None
    """Their (u, v) pixels, in the same order."""
    reason: str = ""

    @property
    def width(self) -> float:
        """Distance between the two points in the table plane, m (0 without a grasp)."""
        if self.points is None:
            return 0.0
        return float(np.linalg.norm(self.points[1][:2] - self.points[0][:2]))


def edge_coincident_grasp(
    mask: npt.NDArray[np.bool_],
    depth: npt.NDArray[np.float64],
    cams: Cameras,
    pixel: tuple[float, float],
    angle: float,
    min_width: float = MIN_WIDTH,
) -> Grasp:
    """The grasp of the module docstring."""
    mask = np.asarray(mask, bool)
    h, w = mask.shape
    check_shape("depth", np.asarray(depth), (h, w))
    check_finite("pixel", pixel)
    check_finite("angle", angle)
    u0, v0 = float(pixel[0]), float(pixel[1])
    if not (0 <= u0 < w and 0 <= v0 < h):
        raise ValueError(f"pixel = ({u0}, {v0}): expected inside the {w} x {h} image")
    if not mask[int(v0), int(u0)]:
        return Grasp(False, reason=f"pixel ({int(u0)}, {int(v0)}) is not on the cloth")
    du, dv = math.cos(angle), math.sin(angle)
    # Half-pixel steps along the line, both ways, to the image border.
    n = int(2 * math.hypot(w, h)) + 2
    t = np.arange(-n, n + 1) * 0.5
    uu = np.floor(u0 + t * du).astype(int)
    vv = np.floor(v0 + t * dv).astype(int)
    inside = (uu >= 0) & (uu < w) & (vv >= 0) & (vv < h)
    on = np.zeros_like(inside)
    on[inside] = mask[vv[inside], uu[inside]]
    k = np.nonzero(on)[0]
    ends = []
    for j in (k.min(), k.max()):
        u, v = int(uu[j]), int(vv[j])
        ends.append(((u, v), cams.top_pixel_to_point(u, v, depth)))
    ends.sort(key=lambda e: e[1][0])
    (pa, a), (pb, b) = ends
    width = float(np.linalg.norm(b[:2] - a[:2]))
    if width < min_width:
        return Grasp(
            False,
            reason=f"grasp points are {width:.3f} m apart: closer than {min_width} m",
        )
    return Grasp(True, points=(a, b), pixels=(pa, pb))

"""What the cell senses of a held cloth beyond the top image: the sag of its top edge, seen by
the front camera (used to stretch a cloth the way the real robot does: widen until the top
edge is straight).

Usage::

    sag = top_edge_sag(front_mask, grips, side_extent=(1.4, 0.7))   # m below the grippers
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

STRAIGHT = 0.015
"""A top edge sagging less than this (m) below the grippers is straight: stop stretching."""


def top_edge_sag(
    front_mask: npt.NDArray[np.bool_],
    grips: list[npt.NDArray[np.float64]],
    side_extent: tuple[float, float],
) -> float:
    """How far (m) the held edge sags below the grippers, from the front camera's cloth mask
    alone (an orthographic view along +y of ``side_extent`` metres: u grows with x, v with -z)
    and the grippers' positions (which the arms know)."""
    h, w = front_mask.shape
    ew, eh = side_extent
    u = sorted(int((p[0] + 0.5 * ew) * w / ew) for p in grips)
    inner = u[0] + (u[1] - u[0]) // 10, u[1] - (u[1] - u[0]) // 10
    if inner[1] <= inner[0]:
        return 0.0
    cols = front_mask[:, inner[0] : inner[1]]
    top_rows = np.where(cols.any(axis=0), cols.argmax(axis=0), h)
    z_top = eh - (top_rows.max() + 0.5) * eh / h  # the lowest point of the top edge
    return max(0.0, float(np.mean([p[2] for p in grips])) - z_top)

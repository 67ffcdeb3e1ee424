"""What a robot can sense of the cloth: the paper's heuristic grasp from the top-down image, and
the sag of the held edge from the front camera (used to stretch a cloth the way the real robot
does: widen until the top edge is straight).

Usage::

    pts = heuristic_grasp_points(cams, sim, rng)      # two world points, or None
    pts = heuristic_grasp_points(cams, sim, rng, accept=ok)   # the farthest pair ok() accepts
    sag = top_edge_sag(cams, sim)                     # m below the grippers
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import numpy.typing as npt

from shared.sim.cloth import ClothSim
from shared.sim.render import Cameras

PointPair = tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]


def top_edge_sag(cams: Cameras, sim: ClothSim) -> float:
    """How far (m) the held edge sags below the grippers, seen by the front camera alone."""
    view = cams.front(sim.positions(0), sim.triangles(0), sim.assets[0].color)
    (ew, eh), (w, h) = cams.config.side_extent, cams.config.side_resolution
    grips = [sim.gripper_position(0, g) for g in range(2)]
    u = sorted(int((p[0] + 0.5 * ew) * w / ew) for p in grips)
    inner = u[0] + (u[1] - u[0]) // 10, u[1] - (u[1] - u[0]) // 10
    if inner[1] <= inner[0]:
        return 0.0
    cols = view.mask[:, inner[0] : inner[1]]
    top_rows = np.where(cols.any(axis=0), cols.argmax(axis=0), h)
    z_top = eh - (top_rows.max() + 0.5) * eh / h  # the lowest point of the top edge
    return max(0.0, float(np.mean([p[2] for p in grips])) - z_top)


def heuristic_grasp_points(
    cams: Cameras,
    sim: ClothSim,
    rng: np.random.Generator,
    pairs: int = 100,
    accept: Callable[[PointPair], bool] | None = None,
) -> PointPair | None:
    """The paper's heuristic: the farthest apart of ``pairs`` random pairs of cloth pixels, as
    two world points. With ``accept`` (a test of a pair, e.g. whether the robot can execute the
    grasp it makes), the farthest apart of the pairs it accepts: they are tried farthest first
    (ties in sampling order), so ``accept`` runs only until one passes. None when there is no
    cloth or ``accept`` refuses every pair. The random draws do not depend on ``accept``."""
    view = cams.top(sim.positions(0), sim.triangles(0), sim.assets[0].color)
    vs, us = np.nonzero(view.mask)
    if len(us) < 2:
        return None
    a = rng.integers(len(us), size=pairs)
    b = rng.integers(len(us), size=pairs)
    d = (us[a] - us[b]) ** 2 + (vs[a] - vs[b]) ** 2
    for k in np.argsort(-d, kind="stable"):  # the first is np.argmax(d): the paper's choice
        p, q = (cams.top_pixel_to_point(int(us[i]), int(vs[i]), view.depth) for i in (a[k], b[k]))
        if accept is None or accept((p, q)):
            return p, q
    return None

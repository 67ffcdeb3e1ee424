"""Coverage: the cloth's area on the table, seen from above, over its flat area.

Usage::

    mask = cams.table(sim.positions(0), sim.triangles(0))       # the top camera's table image
    cov = coverage_from_mask(mask, cams.table_cell**2, asset.flat_area)   # 1.0 = flat
    check = CoverageMeter(CoverageConfig(cell=0.002)).coverage(x, tri, asset.flat_area)

``coverage_from_mask`` is the one definition, for the simulator and the robot alike: cloth
cells of the top camera's image of the table plane (a fixed world grid, ``CoverageConfig``:
2 m x 2 m of 4 mm cells, the real robot's heightmap resolution), times a cell's area, over the
cloth's flat area. The simulator's top camera draws that image by rasterising the mesh
(``Cameras.table``); a robot projects its top camera's cloth pixels onto the table plane.
``CoverageMeter`` measures the same from the mesh on a grid of its own, a check of the image
(at 2 mm cells the two agree within the 4 mm cells' edge quantisation, tested).

The grid is fixed in the world (unlike the original code's grid over the cloth's own bounding
box, whose resolution changed as the cloth spread), and triangles are rasterised, not particles
splatted, so a flat cloth reads 1.00 whatever its size or resolution.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from shared.sim.config import CoverageConfig
from shared.sim.render import table_mask
from shared.validation import check_range


def coverage_from_mask(mask: npt.NDArray[np.bool_], cell_area: float, flat_area: float) -> float:
    """Cloth cells x ``cell_area`` (m^2) / ``flat_area`` (m^2): the normalised coverage."""
    check_range("cell_area", cell_area, lo=0.0, lo_open=True)
    check_range("flat_area", flat_area, lo=0.0, lo_open=True)
    return float(np.count_nonzero(mask)) * cell_area / flat_area


class CoverageMeter:
    """Coverage measured from the mesh on a grid of its own (see the module docstring)."""

    def __init__(self, config: CoverageConfig | None = None) -> None:
        self.config = config or CoverageConfig()
        self.cells = int(round(self.config.extent / self.config.cell))

    def mask(self, x: npt.NDArray[np.float64], tri: npt.NDArray[np.int64]) -> npt.NDArray[np.bool_]:
        """(cells, cells) occupancy of the top-down projection; row 0 is the far edge (+y)."""
        return table_mask(x, tri, self.config)

    def area(self, x: npt.NDArray[np.float64], tri: npt.NDArray[np.int64]) -> float:
        """Projected area in m^2."""
        return float(self.mask(x, tri).sum()) * self.config.cell**2

    def coverage(
        self, x: npt.NDArray[np.float64], tri: npt.NDArray[np.int64], flat_area: float
    ) -> float:
        """Projected area divided by the cloth's flat area (1.0 = fully unfolded)."""
        return coverage_from_mask(self.mask(x, tri), self.config.cell**2, flat_area)


ORIGINAL_RADIUS = 0.01
"""The original code's cloth particle radius (= its particle spacing), in m."""


def original_cover_area(x: npt.NDArray[np.float64], radius: float = ORIGINAL_RADIUS) -> float:
    """The original code's covered area (m^2), for comparing with the paper's numbers only:
    every particle splatted as a square of +-``radius`` on a 100 x 100 grid over the particles'
    own bounding box (``get_current_cover_area``: cells from round((offset - r) / span) to one
    before round((offset + r) / span), at least one; the original's flattened index wraps a cell
    100 into the next row, which only a radius under half a cell reaches). The squares are clipped
    to the box, so a simple shape reads its box; the inner outline (notches, holes, folds' edges)
    grows by about ``radius``, so it reads a crumpled pile (all outline) higher than it covers;
    a ``radius`` under half the spacing leaves gaps between the particles."""
    check_range("radius", radius, lo=0.0, lo_open=True)
    p = np.asarray(x, np.float64)[:, :2]
    lo = p.min(axis=0)
    span = np.maximum(p.max(axis=0) - lo, 1e-9) / 100.0
    off = p - lo
    low = np.clip(np.round((off - radius) / span).astype(np.int64), 0, 99)
    high = np.minimum(np.round((off + radius) / span).astype(np.int64), 100)
    high = np.maximum(high, low + 1)
    grid = np.zeros((101, 101), np.int64)  # a 2-D difference array of the squares
    np.add.at(grid, (low[:, 0], low[:, 1]), 1)
    np.add.at(grid, (high[:, 0], low[:, 1]), -1)
    np.add.at(grid, (low[:, 0], high[:, 1]), -1)
    np.add.at(grid, (high[:, 0], high[:, 1]), 1)
    covered = np.cumsum(np.cumsum(grid, axis=0), axis=1)[:100, :100] > 0
    return float(covered.sum() * span[0] * span[1])

"""Coverage: the cloth's top-down projection on a fixed world grid over its flat area.

Usage::

    meter = CoverageMeter()                                  # 2 m x 2 m grid of 4 mm cells
    cov = meter.coverage(sim.positions(0), sim.triangles(0), asset.flat_area)   # 1.0 = flat

The grid is fixed in the world (unlike the original code's grid over the cloth's own bounding
box, whose resolution changed as the cloth spread), and triangles are rasterised, not particles
splatted, so a flat cloth reads 1.00 whatever its size or resolution.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from shared.sim.config import CoverageConfig
from shared.sim.render import rasterize_mask
from shared.validation import check_range


class CoverageMeter:
    """Measures projected area on a fixed grid (see CoverageConfig)."""

    def __init__(self, config: CoverageConfig | None = None) -> None:
        self.config = config or CoverageConfig()
        self.cells = int(round(self.config.extent / self.config.cell))

    def mask(self, x: npt.NDArray[np.float64], tri: npt.NDArray[np.int64]) -> npt.NDArray[np.bool_]:
        """(cells, cells) occupancy of the top-down projection; row 0 is the far edge (+y)."""
        half, s = 0.5 * self.config.extent, self.config.cell
        uv = np.stack([(x[:, 0] + half) / s, (half - x[:, 1]) / s], axis=1)
        out = np.zeros((self.cells, self.cells), np.bool_)
        rasterize_mask(
            np.ascontiguousarray(uv),
            np.ascontiguousarray(tri, dtype=np.int64),
            self.cells,
            self.cells,
            out,
        )
        return out

    def area(self, x: npt.NDArray[np.float64], tri: npt.NDArray[np.int64]) -> float:
        """Projected area in m^2."""
        return float(self.mask(x, tri).sum()) * self.config.cell**2

    def coverage(
        self, x: npt.NDArray[np.float64], tri: npt.NDArray[np.int64], flat_area: float
    ) -> float:
        """Projected area divided by the cloth's flat area (1.0 = fully unfolded)."""
        check_range("flat_area", flat_area, lo=0.0, lo_open=True)
        return self.area(x, tri) / flat_area

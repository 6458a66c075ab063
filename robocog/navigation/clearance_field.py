"""A grid of exact wall distances that settles most straight-motion checks without the walls.

Whether the robot's disc can slide along a straight motion is the planner's inner question:
the PRM build, the line-of-sight shortcut and the tightening ask it for hundreds of motions
per query. The exact answer (swept segment against the map's segments, through the segment
index) costs a dozen numpy passes over (motion, nearby segment) pairs; on a building's map
that is most of a query. Yet most motions are far from any wall, or plainly through one.

:class:`ClearanceField` stores, once per map, the exact distance from every cell centre of a
fine grid (``resolution`` metres) to the nearest segment, up to ``reach``. Distance to a set
is 1-Lipschitz, so for any point ``x`` in a cell with centre distance ``d``:
``d - h <= D(x) <= d + h`` with ``h`` half the cell's diagonal. A motion sampled every ``s``
metres has each of its points within ``s / 2`` of a sample, so

- it is *free* when every sample's ``d - h - s/2`` reaches the needed clearance, and
- it is *blocked* when any sample's ``d + h`` falls short of it.

Both are proofs, not estimates; the motions in the band between go to the exact test. The
answers are therefore the exact test's answers, only cheaper. Frames: world, metres.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from robocog.geometry import Array, Points2, Segments, complex_points
from robocog.mapping.segment_grid import SegmentGrid

__all__ = ["ClearanceField"]

Bools = NDArray[np.bool_]

_BUILD_CHUNK = 20_000  # cell centres per distance query while building


class ClearanceField:
    """Exact distances to ``segments`` (M, 4) metres on cell centres over ``bounds``.

    bounds: (4,) xmin, ymin, xmax, ymax metres, the area covered (points outside are clipped
    to the border cells, so callers keep their queries inside). reach: distances beyond it are
    stored as ``reach`` (only "at least reach" is known), so it must exceed every clearance
    asked by ``h + step / 2``; :meth:`classify` refuses a need that does not leave that room.
    resolution: cell size, m.
    """

    def __init__(
        self, segments: Segments, bounds: Array, reach: float, resolution: float = 0.05
    ) -> None:
        if resolution <= 0.0 or reach <= 0.0:
            raise ValueError("ClearanceField needs a positive resolution and reach")
        segs = np.asarray(segments, dtype=float).reshape(-1, 4)
        self.resolution = float(resolution)
        self.reach = float(reach)
        self.half_diagonal = 0.5 * math.sqrt(2.0) * self.resolution
        lo = np.asarray(bounds[:2], dtype=float)
        hi = np.asarray(bounds[2:], dtype=float)
        self.origin = lo - self.resolution
        self.shape = tuple(
            (np.ceil((hi - self.origin) / self.resolution).astype(int) + 2).tolist()
        )  # columns (x), rows (y)
        nx, ny = self.shape
        xs = self.origin[0] + (np.arange(nx) + 0.5) * self.resolution
        ys = self.origin[1] + (np.arange(ny) + 0.5) * self.resolution
        centres = np.column_stack([np.repeat(xs, ny), np.tile(ys, nx)])  # x-major, like cells
        index = SegmentGrid(segs, cell_m=max(1.0, 2.0 * self.reach))
        values = np.empty(len(centres), dtype=np.float32)
        for lo_row in range(0, len(centres), _BUILD_CHUNK):
            chunk = centres[lo_row : lo_row + _BUILD_CHUNK]
            values[lo_row : lo_row + _BUILD_CHUNK] = index.distance(chunk, self.reach)
        np.minimum(values, self.reach, out=values)  # beyond reach a value may not be the nearest
        self._values = values
        self._limit = np.array([nx - 1, ny - 1])
        self._stride = np.array([ny, 1], dtype=np.intp)  # flat index of a cell (x-major)
        self._per_m = 1.0 / self.resolution
        self._origin_c = complex(self.origin[0], self.origin[1])

    @property
    def nbytes(self) -> int:
        return int(self._values.nbytes)

    def at(self, points: Points2) -> Array:
        """(N,) the stored distance (metres, float32, at most reach) of each point's cell."""
        cell = ((np.asarray(points, dtype=float) - self.origin) * self._per_m).astype(np.intp)
        np.maximum(cell, 0, out=cell)  # (two ufuncs: np.clip's Python wrapper costs more)
        np.minimum(cell, self._limit, out=cell)
        return self._values[cell @ self._stride]

    def classify_points(self, points: Points2, need: float) -> tuple[Bools, Bools]:
        """(free, blocked) for points (N, 2) metres: surely at least / surely less than
        ``need`` metres from every segment; neither where the field cannot tell."""
        if need > self.reach - self.half_diagonal:
            raise ValueError(
                f"clearance {need:.3f} m is beyond the field's reach {self.reach:.3f} m"
            )
        d = self.at(np.asarray(points, dtype=float).reshape(-1, 2)).astype(float)
        slack = 1e-5  # float32 storage
        return d - self.half_diagonal - slack >= need, d + self.half_diagonal + slack < need

    def classify(
        self, a: Points2, b: Points2, need: Array, step: float
    ) -> tuple[Bools, Bools]:
        """(free, blocked) for the straight motions a[i] -> b[i] (N, 2) metres, world.

        free[i]: the motion surely keeps need[i] metres from every segment; blocked[i]: it
        surely does not. Neither: the field cannot tell. Samples every ``step`` metres at most.
        """
        a = np.asarray(a, dtype=float).reshape(-1, 2)
        b = np.asarray(b, dtype=float).reshape(-1, 2)
        return self.classify_complex(complex_points(a), complex_points(b), need, step)

    def classify_complex(
        self, a: NDArray[np.complex128], b: NDArray[np.complex128], need: Array, step: float
    ) -> tuple[Bools, Bools]:
        """:meth:`classify` for motions given as complex numbers x + iy (N,), metres."""
        need = np.asarray(need, dtype=float)
        if need.size and float(need.max()) > self.reach - self.half_diagonal - 0.5 * step:
            raise ValueError(
                f"clearance {float(need.max()):.3f} m is too close to the field's reach "
                f"{self.reach:.3f} m for samples every {step} m"
            )
        n = len(a)
        if n == 0:
            empty = np.zeros(0, dtype=bool)
            return empty, empty
        # Samples in cell units straight away (one pass: no world points, no clamping of
        # the low side: a point off the grid's low edge truncates to cell 0, as a clamp would).
        ua = (a - self._origin_c) * self._per_m
        along = (b - self._origin_c) * self._per_m - ua
        length = np.abs(along) * self.resolution
        counts = np.ceil(length / step).astype(np.intp) + 1
        np.maximum(counts, 2, out=counts)
        first = np.cumsum(counts) - counts
        owner = np.repeat(np.arange(n), counts)
        t = (np.arange(len(owner)) - first[owner]) / (counts - 1)[owner]
        sample = ua[owner] + along[owner] * t
        column = sample.real.astype(np.intp)
        row = sample.imag.astype(np.intp)
        np.minimum(column, self._limit[0], out=column)
        np.maximum(column, 0, out=column)
        np.minimum(row, self._limit[1], out=row)
        np.maximum(row, 0, out=row)
        column *= self._stride[0]
        column += row  # the flat cell index (x-major)
        low = np.minimum.reduceat(self._values[column], first).astype(float)
        spacing = length / (counts - 1)
        slack = 1e-5  # float32 storage
        free = low - self.half_diagonal - 0.5 * spacing - slack >= need
        blocked = low + self.half_diagonal + slack < need
        return free, blocked

"""The map's shortest path for a disc robot: the yardstick of the report's ``navigation`` block.

How long a drive *should* have been is measured on the map alone, the way a user would with a
ruler: the shortest collision-free path of the robot's disc among the map's wall segments.
It is computed on a fine grid (cells whose centre keeps ``clearance`` from every segment),
by Dijkstra over the 8-connected cells, and then pulled taut by line of sight (each vertex
jumps to the farthest later cell it sees with the clearance kept all along, then again
through points along the result, alternately from either end; checked on
the segments at 2 cm steps, not on the grid). The taut path's corners are cell centres, so
it overstates the any-angle shortest path by about a centimetre per corner it rounds (under
1 % on a flat); an 8-connected grid alone would overstate it by up to 8 %.

Distances to the walls go through a :class:`robocog.mapping.segment_grid.SegmentGrid`, so a
building's thousands of extracted segments (a ROS map) cost what each cell's neighbourhood
holds. Pure numpy/scipy; the grid and its graph are built once per map
(:class:`ShortestPaths`). Frames: world, metres.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

from robocog.geometry import Array, Points2, Segments
from robocog.mapping.segment_grid import SegmentGrid
from robocog.navigation.clearance_field import ClearanceField

__all__ = ["ShortestPaths"]

FIELD_MIN_SEGMENTS = 300  # maps with more segments check sight lines through a clearance field
TAUT_PASSES = 5  # line-of-sight pulls, alternately from either end (odd: ends forward)


class ShortestPaths:
    """Shortest paths of a disc among map segments.

    segments: (M, 4) metres, world, wall centre lines; clearance: metres the disc's centre
    keeps from every segment (robot radius + half the wall thickness); resolution: grid cell,
    metres. The grid spans the segments' bounding box; with no segments there is no map to
    measure on and every length is None.
    """

    def __init__(self, segments: Segments, clearance: float, resolution: float = 0.05) -> None:
        self.segments = np.asarray(segments, dtype=float).reshape(-1, 4)
        self.clearance = float(clearance)
        self.resolution = float(resolution)
        self.index = SegmentGrid(self.segments, cell_m=max(1.0, 2.0 * self.clearance))
        self.field = None  # a building's map: line-of-sight candidates settled in batches
        if len(self.segments) > FIELD_MIN_SEGMENTS:
            bounds = np.concatenate([self.segments.reshape(-1, 2).min(axis=0),
                                     self.segments.reshape(-1, 2).max(axis=0)])  # fmt: skip
            self.field = ClearanceField(self.segments, bounds, self.clearance + 0.2, resolution)
        points = self.segments.reshape(-1, 2)
        if len(points) == 0:
            points = np.zeros((1, 2))
        self.origin = points.min(axis=0)
        size = np.ceil((points.max(axis=0) - self.origin) / self.resolution).astype(int) + 1
        self.shape = (int(size[1]), int(size[0]))  # rows (y), columns (x)
        ys, xs = np.mgrid[0 : self.shape[0], 0 : self.shape[1]]
        self.centres = self.origin + self.resolution * np.column_stack([xs.ravel(), ys.ravel()])
        distance = np.full(len(self.centres), np.inf)
        for chunk in range(0, len(self.centres), 20000):
            block = self.centres[chunk : chunk + 20000]
            distance[chunk : chunk + 20000] = self.index.distance(block, self.clearance)
        self.free = (distance >= self.clearance) & (len(self.segments) > 0)
        self._graph = self._build_graph()

    def _build_graph(self) -> coo_matrix:
        rows, cols = self.shape
        free = self.free.reshape(rows, cols)
        index = np.arange(rows * cols).reshape(rows, cols)
        sources, targets, weights = [], [], []
        for dy, dx in ((0, 1), (1, 0), (1, 1), (1, -1)):
            r0, r1 = 0, rows - dy
            c0, c1 = max(0, -dx), cols - max(0, dx)
            a = index[r0:r1, c0:c1]
            b = index[r0 + dy : r1 + dy, c0 + dx : c1 + dx]
            ok = free[r0:r1, c0:c1] & free[r0 + dy : r1 + dy, c0 + dx : c1 + dx]
            sources.append(a[ok])
            targets.append(b[ok])
            weights.append(np.full(int(ok.sum()), self.resolution * math.hypot(dx, dy)))
        s, t, w = np.concatenate(sources), np.concatenate(targets), np.concatenate(weights)
        n = rows * cols
        return coo_matrix((np.concatenate([w, w]), (np.concatenate([s, t]), np.concatenate([t, s]))),
                          shape=(n, n)).tocsr()

    def _cell(self, point: Array) -> int | None:
        """The free cell nearest to point (2,), or None when no free cell is within 0.5 m."""
        near = np.linalg.norm(self.centres - point, axis=1)
        near[~self.free] = np.inf
        best = int(np.argmin(near))
        return best if near[best] <= 0.5 else None

    def path(self, start: Array, goal: Array) -> Points2 | None:
        """The taut shortest path (N, 2) from start to goal (metres, world), None if none."""
        start = np.asarray(start, dtype=float).reshape(2)
        goal = np.asarray(goal, dtype=float).reshape(2)
        a, b = self._cell(start), self._cell(goal)
        if a is None or b is None:
            return None
        _, predecessors = dijkstra(self._graph, indices=a, return_predecessors=True)
        if a != b and predecessors[b] < 0:
            return None
        cells = [b]
        while cells[-1] != a:
            cells.append(int(predecessors[cells[-1]]))
        path = self._taut(np.vstack([start, self.centres[cells[::-1]], goal]))
        for _ in range(TAUT_PASSES - 1):
            # pull again through points along the last result, from the other end: a
            # corner fixed by one pass is moved by the next
            path = self._taut(_densify(path[::-1], self.resolution))
        return path if TAUT_PASSES % 2 else path[::-1]

    def length(self, start: Array, goal: Array) -> float | None:
        """Length, metres, of :meth:`path` (None when there is no path)."""
        path = self.path(start, goal)
        if path is None:
            return None
        return float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum())

    def _visible(self, a: Array, b: Array) -> bool:
        """Whether the straight move a -> b keeps the clearance (1 mm tolerance)."""
        distance = float(np.hypot(*(b - a)))
        samples = max(2, int(math.ceil(distance / (0.4 * self.resolution))) + 1)
        t = np.linspace(0.0, 1.0, samples)[:, None]
        points = a + t * (b - a)
        return bool(self.index.distance(points, self.clearance).min() >= self.clearance - 1e-3)

    def _taut(self, raw: Points2) -> Points2:
        """Line-of-sight pulling: from each kept vertex, the farthest later one in sight.

        On a big map all candidates of a vertex first go through the clearance field in one
        call: the farthest one it proves free wins unless a farther one it cannot decide
        passes the sampled test; the ones it proves blocked are never sampled.
        """
        kept = [0]
        last = len(raw) - 1
        while kept[-1] != last:
            here = kept[-1]
            candidates = np.arange(last, here + 1, -1)  # farthest first
            if self.field is not None and len(candidates):
                free, blocked = self.field.classify(
                    np.repeat(raw[here][None], len(candidates), axis=0),
                    raw[candidates],
                    np.full(len(candidates), self.clearance - 1e-3),
                    step=0.25,
                )
            else:
                free = blocked = np.zeros(len(candidates), dtype=bool)
            chosen = here + 1
            for candidate, sure, never in zip(candidates.tolist(), free, blocked, strict=True):
                if sure or (not never and self._visible(raw[here], raw[candidate])):
                    chosen = candidate
                    break
            kept.append(chosen)
        return raw[kept]


def _densify(path: Points2, spacing: float) -> Points2:
    """The polyline (N, 2) with points inserted so no hop exceeds ``spacing`` metres."""
    out = [path[:1]]
    for a, b in zip(path[:-1], path[1:], strict=True):
        pieces = max(1, int(math.ceil(float(np.hypot(*(b - a))) / spacing)))
        t = np.arange(1, pieces + 1)[:, None] / pieces
        out.append(a + t * (b - a))
    return np.vstack(out)

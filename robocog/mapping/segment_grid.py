"""A uniform-grid index of 2D line segments, so a query costs what its neighbourhood holds.

A building's line map has thousands of segments, but a laser ray, a robot footprint or a
roadmap edge only ever meets the few near it. The index buckets every segment into the
square cells (``cell_m`` metres) it passes through, in compressed sparse rows (one sorted
array of segment ids and the start of each cell's run), so every query is a handful of numpy
gathers over (query, candidate) pairs instead of a (queries x all segments) block:

- :meth:`SegmentGrid.candidates` -- which segments lie in the cells an axis-aligned box covers;
- :meth:`SegmentGrid.corridor_candidates` -- which lie near a straight motion (a roadmap edge);
  :meth:`SegmentGrid.corridor_pairs` the same cells' segments for a collision test, leaner;
- :meth:`SegmentGrid.distance` -- distance from points to the nearest segment, up to a reach;
- :meth:`SegmentGrid.raycast` -- nearest hit of rays, marched outward in distance bands so a
  ray that hits a near wall stops gathering the cells behind it.

A segment is put into every cell its bounding box of each piece (of at most one cell's length)
touches: a superset of the cells it crosses, so no query misses a segment. Coordinates are
metres in the world frame; outside the grid's bounds there are no cells, hence no segments.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from robocog.geometry import Array, Points2, Segments

IntArray = NDArray[np.intp]

__all__ = ["SegmentGrid"]


class SegmentGrid:
    """Segments (M, 4) x1, y1, x2, y2 metres, world, bucketed into square cells of ``cell_m``."""

    def __init__(self, segments: Segments, cell_m: float = 1.0) -> None:
        segs = np.asarray(segments, dtype=float).reshape(-1, 4)
        if cell_m <= 0.0:
            raise ValueError(f"cell_m must be positive, got {cell_m}")
        self.segments: Segments = segs
        self.cell_m = float(cell_m)
        self._top = np.zeros(2, dtype=np.intp)  # the last cell's coordinates (set below)
        if segs.shape[0] == 0:
            self.origin = np.zeros(2)
            self.shape = (1, 1)
            self._start = np.zeros(2, dtype=np.intp)
            self._ids = np.zeros(0, dtype=np.intp)
            return
        points = segs.reshape(-1, 2)
        self.origin = points.min(axis=0) - 1e-6
        extent = points.max(axis=0) + 1e-6 - self.origin
        nx, ny = (np.floor(extent / cell_m).astype(int) + 1).tolist()
        self.shape = (int(nx), int(ny))
        self._top = np.array([nx - 1, ny - 1], dtype=np.intp)
        # Pieces of at most one cell's length; each piece's bounding box covers <= 2 x 2 cells.
        length = np.hypot(segs[:, 2] - segs[:, 0], segs[:, 3] - segs[:, 1])
        pieces = np.maximum(1, np.ceil(length / cell_m)).astype(np.intp)
        owner = np.repeat(np.arange(segs.shape[0]), pieces)
        first = np.cumsum(pieces) - pieces
        step = np.arange(owner.shape[0]) - first[owner]
        t0 = step / pieces[owner]
        t1 = (step + 1) / pieces[owner]
        a, b = segs[owner, 0:2], segs[owner, 2:4]
        p0 = a + (b - a) * t0[:, None]
        p1 = a + (b - a) * t1[:, None]
        lo = self._cell_of(np.minimum(p0, p1))
        hi = self._cell_of(np.maximum(p0, p1))
        cells, ids = [], []
        for dx in (0, 1):
            for dy in (0, 1):
                cx, cy = lo[:, 0] + dx, lo[:, 1] + dy
                keep = (cx <= hi[:, 0]) & (cy <= hi[:, 1])
                cells.append(cx[keep] * self.shape[1] + cy[keep])
                ids.append(owner[keep])
        pairs = np.unique(np.column_stack([np.concatenate(cells), np.concatenate(ids)]), axis=0)
        self._ids = pairs[:, 1].astype(np.intp)
        counts = np.bincount(pairs[:, 0], minlength=nx * ny)
        self._start = np.concatenate([[0], np.cumsum(counts)]).astype(np.intp)

    # -- cells -----------------------------------------------------------------------------

    def _cell_of(self, points: Points2) -> IntArray:
        """(N, 2) integer cell coordinates of points (N, 2), clipped to the grid."""
        cell = np.floor((points - self.origin) / self.cell_m).astype(np.intp)
        np.maximum(cell, 0, out=cell)  # (two ufuncs: np.clip's Python wrapper costs more)
        np.minimum(cell, self._top, out=cell)
        return cell

    def _gather(self, owner: IntArray, cells: IntArray) -> tuple[IntArray, IntArray]:
        """(query, segment) pairs for flat cell ids ``cells`` asked for by queries ``owner``."""
        start, stop = self._start[cells], self._start[cells + 1]
        counts = stop - start
        total = int(counts.sum())
        if total == 0:
            empty = np.zeros(0, dtype=np.intp)
            return empty, empty
        query = np.repeat(owner, counts)
        offset = np.arange(total) - np.repeat(np.cumsum(counts) - counts, counts)
        return query, self._ids[np.repeat(start, counts) + offset]

    def candidates(self, lo: Points2, hi: Points2) -> tuple[IntArray, IntArray]:
        """(query, segment) index pairs: segments in the cells the boxes lo[i]..hi[i] cover.

        lo, hi: (N, 2) box corners, metres, world. A segment may appear more than once per
        query (it lies in several of the box's cells); boxes outside the grid get nothing.
        """
        lo = np.asarray(lo, dtype=float).reshape(-1, 2)
        hi = np.asarray(hi, dtype=float).reshape(-1, 2)
        outside = np.any(hi < self.origin, axis=1) | np.any(
            lo > self.origin + self.cell_m * np.array(self.shape), axis=1
        )
        c0, c1 = self._cell_of(lo), self._cell_of(hi)
        span = c1 - c0 + 1
        n_cells = np.where(outside, 0, span[:, 0] * span[:, 1])
        owner = np.repeat(np.arange(lo.shape[0]), n_cells)
        k = np.arange(owner.shape[0]) - np.repeat(np.cumsum(n_cells) - n_cells, n_cells)
        cx = c0[owner, 0] + k // span[owner, 1]
        cy = c0[owner, 1] + k % span[owner, 1]
        return self._gather(owner, cx * self.shape[1] + cy)

    def corridor_candidates(
        self, a: Points2, b: Points2, reach: float
    ) -> tuple[IntArray, IntArray]:
        """(query, segment) index pairs, unique: segments in the cells within ``reach``
        metres of the straight motion a[i] -> b[i] (N, 2) metres, world.

        The motion is cut into pieces of at most one cell, and each piece's box grown by
        ``reach`` is looked up, so a long diagonal edge gathers the cells along it, not the
        whole of its bounding box (a roadmap shortcut across a warehouse would otherwise
        gather most of the building).
        """
        a = np.asarray(a, dtype=float).reshape(-1, 2)
        b = np.asarray(b, dtype=float).reshape(-1, 2)
        length = np.hypot(b[:, 0] - a[:, 0], b[:, 1] - a[:, 1])
        pieces = np.maximum(1, np.ceil(length / self.cell_m)).astype(np.intp)
        owner = np.repeat(np.arange(a.shape[0]), pieces)
        step = np.arange(owner.shape[0]) - np.repeat(np.cumsum(pieces) - pieces, pieces)
        t0 = (step / pieces[owner])[:, None]
        t1 = ((step + 1) / pieces[owner])[:, None]
        p0 = a[owner] + (b - a)[owner] * t0
        p1 = a[owner] + (b - a)[owner] * t1
        piece, seg = self.candidates(np.minimum(p0, p1) - reach, np.maximum(p0, p1) + reach)
        if piece.shape[0] == 0:
            return piece, seg
        key = np.unique(owner[piece] * self.segments.shape[0] + seg)
        return key // self.segments.shape[0], key % self.segments.shape[0]

    def corridor_pairs(
        self, a: NDArray[np.complex128], b: NDArray[np.complex128], reach: float
    ) -> tuple[IntArray, IntArray]:
        """(query, segment) index pairs holding every segment in the cells within ``reach``
        metres of the motion a[i] -> b[i], given as complex numbers x + iy (N,) metres,
        world; a pair may repeat.

        The same cells as :meth:`corridor_candidates` (pieces of at most one cell, each
        piece's box grown by ``reach``; a box off the grid is clamped to its border cells),
        in fewer numpy passes for the planner's few motions per call: a piece's box spans at
        most ``k`` cells a side, so its cells are a fixed k x k block masked to the box, not
        a variable-length enumeration, and only the (motion, cell) pairs are made unique.
        """
        delta = b - a
        cell_m = self.cell_m
        pieces = np.ceil(np.abs(delta) / cell_m).astype(np.intp)
        np.maximum(pieces, 1, out=pieces)
        owner = np.repeat(np.arange(a.shape[0]), pieces)
        first = np.cumsum(pieces) - pieces
        share = (1.0 / pieces)[owner]
        step = delta[owner]
        p0 = a[owner] + step * ((np.arange(owner.shape[0]) - first[owner]) * share)
        p1 = p0 + step * share
        top = self._top
        corner = []
        for low, coordinate in ((True, "real"), (False, "real"), (True, "imag"), (False, "imag")):
            u, v = getattr(p0, coordinate), getattr(p1, coordinate)
            origin = self.origin[0 if coordinate == "real" else 1]
            edge = (np.minimum(u, v) - reach) if low else (np.maximum(u, v) + reach)
            cell = np.floor((edge - origin) / cell_m).astype(np.intp)
            np.maximum(cell, 0, out=cell)
            np.minimum(cell, top[0 if coordinate == "real" else 1], out=cell)
            corner.append(cell)
        x0, x1, y0, y1 = corner
        k = int(np.ceil(1.0 + 2.0 * reach / cell_m)) + 1  # cells a piece's box may span
        offset = np.arange(k)
        cx = x0[:, None] + offset  # (P, k)
        cy = y0[:, None] + offset
        inside = (cx <= x1[:, None])[:, :, None] & (cy <= y1[:, None])[:, None, :]
        flat = cx[:, :, None] * self.shape[1] + cy[:, None, :]
        cells_total = self.shape[0] * self.shape[1]
        key = np.sort((owner[:, None, None] * cells_total + flat)[inside])
        if len(key):
            key = key[np.concatenate([[True], key[1:] != key[:-1]])]  # (np.unique costs more)
        return self._gather(key // cells_total, key % cells_total)

    def near(self, center: Array, radius: float) -> IntArray:
        """Sorted unique ids of the segments in the cells within ``radius`` m of ``center``."""
        center = np.asarray(center, dtype=float).reshape(1, 2)
        _, ids = self.candidates(center - radius, center + radius)
        return np.unique(ids)

    # -- queries ---------------------------------------------------------------------------

    def distance(self, points: Points2, reach: float) -> Array:
        """(N,) distance, metres, from points (N, 2) to the nearest segment; ``inf`` when no
        segment lies in the cells within ``reach`` metres (so any value <= reach is exact)."""
        points = np.asarray(points, dtype=float).reshape(-1, 2)
        out = np.full(points.shape[0], np.inf)
        query, seg = self.candidates(points - reach, points + reach)
        if query.shape[0] == 0:
            return out
        s = self.segments[seg]
        p = points[query]
        a, ab = s[:, 0:2], s[:, 2:4] - s[:, 0:2]
        length2 = np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-18)
        t = np.clip(np.einsum("ij,ij->i", p - a, ab) / length2, 0.0, 1.0)
        delta = p - (a + t[:, None] * ab)
        np.minimum.at(out, query, np.sqrt(np.einsum("ij,ij->i", delta, delta)))
        return out

    def raycast(
        self,
        origins: Points2,
        angles: Array,
        max_range: float,
        min_range: float = 0.0,
        bands: tuple[float, ...] = (1.5, 4.0),
    ) -> tuple[Array, IntArray]:
        """Nearest hit of each ray: ranges (N,) metres (``inf`` on a miss) and segment ids (N,).

        origins: (N, 2) metres, world; angles: (N,) radians, world; hits outside
        [min_range, max_range] are misses. Rays are marched outward band by band (``bands``
        metres, then ``max_range``): a ray whose nearest hit lies within the band walked so
        far is finished, so cells behind a near wall are never gathered.
        """
        origins = np.asarray(origins, dtype=float).reshape(-1, 2)
        angles = np.asarray(angles, dtype=float).reshape(-1)
        n = origins.shape[0]
        ranges = np.full(n, np.inf)
        index = np.full(n, -1, dtype=np.intp)
        if self.segments.shape[0] == 0 or n == 0:
            return ranges, index
        direction = np.column_stack([np.cos(angles), np.sin(angles)])
        edges = [b for b in bands if b < max_range] + [float(max_range)]
        active = np.arange(n)
        near = 0.0
        for far in edges:
            if active.shape[0] == 0:
                break
            hit_t, hit_id = self._cast_band(origins[active], direction[active], near, far,
                                            min_range)
            done = np.isfinite(hit_t)
            ranges[active[done]] = hit_t[done]
            index[active[done]] = hit_id[done]
            active = active[~done]
            near = far
        return ranges, index

    def _ray_cells(
        self, origins: Points2, direction: Points2, near: float, far: float
    ) -> tuple[IntArray, IntArray]:
        """(ray, flat cell) pairs: the cells each ray's stretch [near, far] passes through.

        Exact traversal (the cells between consecutive crossings of grid lines), vectorised
        over rays with a fixed number of crossings per axis; cells off the grid are dropped.
        """
        n = origins.shape[0]
        u = (origins - self.origin) / self.cell_m  # grid units
        t_near, t_far = near / self.cell_m, far / self.cell_m
        crossings = int(np.ceil(t_far - t_near)) + 1
        steps = np.arange(crossings)
        ts = [np.full((n, 1), t_near), np.full((n, 1), t_far)]
        for axis in (0, 1):
            d = direction[:, axis]
            start = u[:, axis] + t_near * d
            with np.errstate(divide="ignore", invalid="ignore"):
                line = np.where(
                    d[:, None] > 0,
                    np.floor(start)[:, None] + 1 + steps,
                    np.ceil(start)[:, None] - 1 - steps,
                )
                t = (line - u[:, axis : axis + 1]) / d[:, None]
            t[~((t > t_near) & (t < t_far))] = t_far
            ts.append(t)
        t = np.sort(np.concatenate(ts, axis=1), axis=1)
        mid = 0.5 * (t[:, :-1] + t[:, 1:])
        keep = t[:, 1:] - t[:, :-1] > 1e-9
        cx = np.floor(u[:, 0:1] + mid * direction[:, 0:1]).astype(np.intp)
        cy = np.floor(u[:, 1:2] + mid * direction[:, 1:2]).astype(np.intp)
        keep &= (cx >= 0) & (cx < self.shape[0]) & (cy >= 0) & (cy < self.shape[1])
        ray = np.broadcast_to(np.arange(n)[:, None], keep.shape)[keep]
        return ray, cx[keep] * self.shape[1] + cy[keep]

    def _cast_band(
        self, origins: Points2, direction: Points2, near: float, far: float, min_range: float
    ) -> tuple[Array, IntArray]:
        """Nearest hit with range in [max(near, min_range), far] among the band's cells."""
        n = origins.shape[0]
        best = np.full(n, np.inf)
        best_id = np.full(n, -1, dtype=np.intp)
        owner, cells = self._ray_cells(origins, direction, near, far)
        ray, seg = self._gather(owner, cells)
        if ray.shape[0] == 0:
            return best, best_id
        s = self.segments[seg]
        ox, oy = origins[ray, 0], origins[ray, 1]
        dx, dy = direction[ray, 0], direction[ray, 1]
        ex, ey = s[:, 2] - s[:, 0], s[:, 3] - s[:, 1]
        wx, wy = s[:, 0] - ox, s[:, 1] - oy
        denom = dx * ey - dy * ex
        with np.errstate(divide="ignore", invalid="ignore"):
            dist = (wx * ey - wy * ex) / denom
            u = (wx * dy - wy * dx) / denom
        ok = (np.abs(u - 0.5) <= 0.5) & (dist >= max(near, min_range)) & (dist <= far)
        if not np.any(ok):
            return best, best_id
        ray, seg, dist = ray[ok], seg[ok], dist[ok]
        np.minimum.at(best, ray, dist)
        winner = dist == best[ray]
        best_id[ray[winner]] = seg[winner]
        return best, best_id

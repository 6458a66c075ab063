"""Base free space G_B: collision checks on the segment map, the PRM roadmap, its file, learning.

The paper (2.3) builds a PRM over the base's free space B_f in R^2 (orientation ignored), keeps
it on disk so that the robot does not pay for it at every start, fills islands with RRT paths
and learns the paths the robot actually drove. This module holds everything about that graph
that is not a search:

- :class:`MapCollision` answers "is this point / this straight motion free?" for a disc robot
  against the map's 2D segments, vectorised over N queries, because every caller (PRM build,
  RRT, planner, shortcut) asks in batches. The segments sit in a uniform grid
  (:class:`robocog.mapping.segment_grid.SegmentGrid`), so a query measures only the segments
  near it and a building's map costs what a room's does.
- :func:`build_prm` samples the roadmap; nodes carry ``x, y`` (metres, world), edges ``length``.
- :func:`save_graph` / :func:`load_graph` persist it as GraphML. The write is atomic (temp file
  in the same directory, fsync, rename, fsync of the directory) so a killed writer never leaves a
  half file behind; the graph carries the ``map_key`` of the map it was built for, and loading
  it for another map is a typed error, never a silent rebuild that overwrites the file.
- :func:`resample_polyline` spaces driven or RRT-found paths for insertion; the sparse
  insertion and consolidation rules live in :mod:`robocog.navigation.learning`.

Long: the map collision model and the roadmap built on it share the segment
index; the roadmap's file format lives in ``roadmap_store.py``. The exact motion test works on
complex coordinates x + iy (:meth:`MapCollision.edges_free_complex`): at a query's few hundred
motions numpy's per-call cost and its slow (N, 2) row gathers, not the arithmetic, set the
price, and one complex product gives a projection and a side at once.
"""

from __future__ import annotations

import hashlib
import math
import os
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from xml.etree import ElementTree

import networkx as nx
import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from robocog.atomic import atomic_open
from robocog.geometry import (
    Array,
    Points2,
    Segments,
    complex_points,
    point_segment_distance,
)
from robocog.mapping.segment_grid import SegmentGrid
from robocog.navigation.clearance_field import ClearanceField
from robocog.navigation.graphml import graphml_text

Bools = NDArray[np.bool_]

FORMAT_VERSION = 1
"""GraphML layout version written by :func:`save_graph`; :func:`load_graph` reads only this."""

GRAPH_KIND = "robocog.base_roadmap"

_CHUNK = 2048  # queries per vectorised block: bounds the (chunk, M, 2) temporaries
GRID_MIN_SEGMENTS = 300  # maps with more segments are indexed; smaller ones checked whole
FIELD_RESOLUTION_M = 0.05  # the clearance field's cells (robocog.navigation.clearance_field)
FIELD_STEPS_M = (0.5, 0.1)  # motions are sampled this sparsely, then this densely, against it


class RoadmapError(Exception):
    """A roadmap file cannot be used; the message names the file and why."""


class RoadmapMissing(RoadmapError, FileNotFoundError):
    """The roadmap file does not exist."""


class RoadmapCorrupt(RoadmapError):
    """The file is not a readable roadmap (truncated, not GraphML, missing attributes)."""


class RoadmapMismatch(RoadmapError):
    """The file is a roadmap, but for another map, robot radius or file format."""


def map_key(segments: Segments, robot_radius: float, margin: float = 0.0) -> str:
    """Hash naming the free space a roadmap was built for: the map and the robot's clearance.

    segments: (M, 4) metres, world. The hash ignores the order of segments and of each
    segment's two endpoints, and rounds coordinates to the micrometre, so the same map read
    from another file gives the same key. robot_radius and margin: metres.
    """
    segs = np.round(np.atleast_2d(np.asarray(segments, dtype=float)).reshape(-1, 4), 6) + 0.0
    swap = (segs[:, 0] > segs[:, 2]) | ((segs[:, 0] == segs[:, 2]) & (segs[:, 1] > segs[:, 3]))
    segs[swap] = segs[swap][:, [2, 3, 0, 1]]
    segs = segs[np.lexsort(segs.T[::-1])]
    digest = hashlib.sha256()
    digest.update(segs.astype("<f8").tobytes())
    digest.update(f"radius={robot_radius:.6f};margin={margin:.6f}".encode())
    return digest.hexdigest()[:32]


@dataclass(frozen=True, eq=False)
class MapCollision:
    """A disc robot against the map's segments.

    A point is free when it lies inside the map's bounding box and its distance to every map
    segment is at least ``clearance = robot_radius + margin``; a straight motion between two
    points is free when the swept segment keeps that distance (segment-to-segment distance).

    segments: (M, 4) x1, y1, x2, y2 metres, world. robot_radius, margin: metres.
    free_region: optionally, which points (N, 2) lie in the map's free space at all (an
    occupancy grid's free cells): a point outside it is never free, however far from a
    segment (the inside of a shelf whose outline is in the map).

    On an indexed (large) map most motion checks are settled by a grid of exact wall distances
    (:class:`robocog.navigation.clearance_field.ClearanceField`, built on first use): it proves
    a motion free or blocked when it passes clearly far from or through a wall; only the rest
    get the exact test, so the answers are the exact test's, only cheaper. (On a flat's few
    dozen segments the exact test over all of them costs less than the sampling.)
    """

    segments: Segments
    robot_radius: float
    margin: float = 0.05
    free_region: Callable[[Points2], Bools] | None = None
    bounds: Array = field(init=False)
    """(4,) xmin, ymin, xmax, ymax metres: the bounding box of the segments."""
    grid: SegmentGrid | None = field(init=False, repr=False)
    """The segments' grid index; None for small maps, where one block over all is cheaper."""
    _boxes: Array = field(init=False, repr=False)
    """(4, M) the segments' bounding boxes, xmin, ymin, xmax, ymax rows (small maps' filter)."""

    def __post_init__(self) -> None:
        segs = np.atleast_2d(np.asarray(self.segments, dtype=float)).reshape(-1, 4)
        if segs.shape[0] == 0:
            raise ValueError("MapCollision needs at least one map segment")
        if not np.all(np.isfinite(segs)):
            raise ValueError("map segments must be finite")
        if self.robot_radius < 0.0 or self.margin < 0.0:
            raise ValueError("robot_radius and margin must be >= 0")
        segs.setflags(write=False)
        object.__setattr__(self, "segments", segs)
        xs, ys = segs[:, [0, 2]], segs[:, [1, 3]]
        bounds = np.array([xs.min(), ys.min(), xs.max(), ys.max()])
        bounds.setflags(write=False)
        object.__setattr__(self, "bounds", bounds)
        cell = max(1.0, 2.0 * (self.robot_radius + self.margin))
        grid = SegmentGrid(segs, cell_m=cell) if len(segs) > GRID_MIN_SEGMENTS else None
        object.__setattr__(self, "grid", grid)
        boxes = np.vstack([np.minimum(segs[:, :2], segs[:, 2:]).T, np.maximum(segs[:, :2], segs[:, 2:]).T])
        boxes.setflags(write=False)
        object.__setattr__(self, "_boxes", boxes)
        ends = np.ascontiguousarray(segs).view(np.complex128)  # (M, 2): x + iy of both ends
        along = ends[:, 1] - ends[:, 0]
        object.__setattr__(self, "_start_c", ends[:, 0].copy())
        object.__setattr__(self, "_along_c", along)
        object.__setattr__(self, "_inv_len2", 1.0 / np.maximum(_abs2(along), 1e-18))

    def clearance_field(self) -> ClearanceField:
        """The map's clearance field, built on first use (tens of ms for a flat, about a
        second for a 30 x 50 m building)."""
        built = self.__dict__.get("_field")
        if built is None:
            reach = self.clearance + FIELD_RESOLUTION_M + 0.5 * max(FIELD_STEPS_M) + 0.01
            built = ClearanceField(self.segments, self.bounds, reach, FIELD_RESOLUTION_M)
            object.__setattr__(self, "_field", built)
        return built

    @property
    def clearance(self) -> float:
        """Minimum distance, metres, from the robot centre to any map segment."""
        return self.robot_radius + self.margin

    @property
    def map_key(self) -> str:
        """:func:`map_key` of this map and clearance, stored in the roadmap file."""
        return map_key(self.segments, self.robot_radius, self.margin)

    def inside(self, points: Points2) -> Bools:
        """(N,) True where points (N, 2) metres lie inside the map's bounding box."""
        p = _as_points(points)
        b = self.bounds
        return (p[:, 0] >= b[0]) & (p[:, 0] <= b[2]) & (p[:, 1] >= b[1]) & (p[:, 1] <= b[3])

    def distance(self, points: Points2) -> Array:
        """(N,) distance, metres, from each point (N, 2) world to the nearest map segment."""
        p = _as_points(points)
        reach = max(self.clearance, self.grid.cell_m if self.grid is not None else 0.0)
        out = self._near_distance(p, reach)
        far = np.flatnonzero(~np.isfinite(out))
        for lo in range(0, len(far), _CHUNK):  # nothing within a cell: measure them all
            rows = far[lo : lo + _CHUNK]
            out[rows] = point_segment_distance(p[rows], self.segments).min(axis=1)
        return out

    def _near_distance(self, p: Points2, reach: float) -> Array:
        """(N,) distance to the nearest segment, exact up to ``reach``, inf beyond."""
        out = np.empty(len(p))
        for lo in range(0, len(p), _CHUNK):
            chunk = p[lo : lo + _CHUNK]
            if self.grid is None:
                out[lo : lo + _CHUNK] = point_segment_distance(chunk, self.segments).min(axis=1)
            else:
                out[lo : lo + _CHUNK] = self.grid.distance(chunk, reach)
        return out

    def points_free(self, points: Points2, clearance: float | None = None) -> Bools:
        """(N,) True where the robot centred at points (N, 2) metres, world, is free.

        clearance: metres, defaults to :attr:`clearance`; the planner passes the bare robot
        radius for the robot's own start position, which may have drifted into the margin.
        """
        p = _as_points(points)
        need = self.clearance if clearance is None else clearance
        free = self.inside(p)
        if self.free_region is not None and np.any(free):
            free[free] = self.free_region(p[free])
        rows = np.flatnonzero(free)
        if len(rows) and self.grid is not None and need <= self.clearance:
            sure, never = self.clearance_field().classify_points(p[rows], need)
            free[rows[never]] = False
            rows = rows[~(sure | never)]
        if len(rows):
            free[rows] = self._near_distance(p[rows], need) >= need
        return free

    def edges_free(
        self, a: Points2, b: Points2, clearance: float | Array | None = None
    ) -> Bools:
        """(N,) True where the straight motion a[i] -> b[i] (N, 2) metres, world, is free.

        Both ends must be inside the bounding box and the swept segment must keep ``clearance``
        (metres, default :attr:`clearance`; a scalar or one per motion, at most
        :attr:`clearance`) from every map segment.
        """
        pa, pb = _as_points(a), _as_points(b)
        if pa.shape != pb.shape:
            raise ValueError(f"edges_free needs a and b of one shape, got {pa.shape}, {pb.shape}")
        return self.edges_free_complex(complex_points(pa), complex_points(pb), clearance)

    def edges_free_complex(
        self,
        a: NDArray[np.complex128],
        b: NDArray[np.complex128],
        clearance: float | Array | None = None,
    ) -> Bools:
        """:meth:`edges_free` for motions given as complex numbers x + iy (N,), metres, world
        (what callers that gather many motions from a few points use: 1-D gathers are many
        times faster in numpy than gathers of (N, 2) rows)."""
        asked = self.clearance if clearance is None else clearance
        n = len(a)
        if np.ndim(asked) == 0:
            need = np.full(n, float(asked))
        else:
            need = np.broadcast_to(np.asarray(asked, dtype=float), n)
        ax, ay, bx, by = a.real, a.imag, b.real, b.imag
        lox, hix = np.minimum(ax, bx), np.maximum(ax, bx)
        loy, hiy = np.minimum(ay, by), np.maximum(ay, by)
        bounds = self.bounds
        free = lox >= bounds[0]
        free &= loy >= bounds[1]
        free &= hix <= bounds[2]
        free &= hiy <= bounds[3]
        index = np.flatnonzero(free)
        whole = len(index) == n
        box: tuple[Array, Array, Array, Array] | None = None
        if len(index) and self.grid is not None:  # a small map's exact test is cheaper
            field = self.clearance_field()
            if not whole:
                a, b, need = a[index], b[index], need[index]
            for step in FIELD_STEPS_M:  # a sparse pass settles the clear cases cheaply
                sure, never = field.classify_complex(a, b, need, step)
                free[index[never]] = False
                undecided = np.flatnonzero(~(sure | never))
                if len(undecided) == len(index):
                    continue
                index, a, b, need = index[undecided], a[undecided], b[undecided], need[undecided]
                if len(index) == 0:
                    break
        elif whole:
            box = (lox, hix, loy, hiy)
        else:
            a, b, need = a[index], b[index], need[index]
            box = (lox[index], hix[index], loy[index], hiy[index])
        for first in range(0, len(index), _CHUNK):
            part = slice(first, first + _CHUNK)
            part_box = None if box is None else tuple(side[part] for side in box)
            free[index[part]] = self._sweep_free(a[part], b[part], need[part], part_box)
        return free

    def edges_clearance(self, a: Points2, b: Points2) -> Array:
        """(N,) how far the straight motions a[i] -> b[i] (N, 2) metres stay from the map.

        -inf where an end is outside the bounding box; +inf where no segment comes within
        :attr:`clearance` of the motion. ``edges_clearance(a, b) >= need`` is
        :meth:`edges_free` with a per-motion ``need`` (metres, at most :attr:`clearance`),
        so callers with mixed clearances (the robot's start hops and the rest) ask once.
        """
        pa, pb = _as_points(a), _as_points(b)
        out = np.full(len(pa), -np.inf)
        index = np.flatnonzero(self.inside(pa) & self.inside(pb))
        for lo in range(0, len(index), _CHUNK):
            rows = index[lo : lo + _CHUNK]
            out[rows] = self._sweep_distance(pa[rows], pb[rows])
        return out

    def _near_segments(
        self,
        a: NDArray[np.complex128],
        b: NDArray[np.complex128],
        box: tuple[Array, Array, Array, Array] | None,
    ) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
        """(motion, segment) rows of the map segments that may come within :attr:`clearance`
        of the motions a[i] -> b[i] (N,) complex x + iy metres: the grid's corridor cells on
        an indexed map (which needs no boxes), else the segments whose boxes come that close
        to the motions' boxes (xmin, xmax, ymin, ymax, each (N,) metres). A pair may repeat."""
        reach = self.clearance
        if self.grid is not None:
            return self.grid.corridor_pairs(a, b, reach)
        if box is None:
            box = (np.minimum(a.real, b.real), np.maximum(a.real, b.real),
                   np.minimum(a.imag, b.imag), np.maximum(a.imag, b.imag))  # fmt: skip
        lox, hix, loy, hiy = box
        seg = self._boxes
        near = lox[:, None] - reach <= seg[2]
        near &= hix[:, None] + reach >= seg[0]
        near &= loy[:, None] - reach <= seg[3]
        near &= hiy[:, None] + reach >= seg[1]
        return np.nonzero(near)

    def _pair_distance(
        self,
        a: NDArray[np.complex128],
        b: NDArray[np.complex128],
        edge_row: NDArray[np.intp],
        seg_row: NDArray[np.intp],
    ) -> Array:
        """(P,) distance, metres, between motion a[e]-b[e] ((N,) complex x + iy) and map
        segment s for each pair (e, s) of edge_row, seg_row (0 where they cross).

        For a point z and a segment s + t v, one product w conj(v) with w = z - s gives both
        the projection (real part) and the side of the line z lies on (imaginary part): the
        four end-to-segment distances and the crossing test come out of one pass over the
        four (point, segment) cases stacked.
        """
        p0, p1 = a[edge_row], b[edge_row]
        motion = p1 - p0
        inv_motion = 1.0 / np.maximum(_abs2(motion), 1e-18)
        q0, wall = self._start_c[seg_row], self._along_c[seg_row]
        inv_wall = self._inv_len2[seg_row]
        point = np.concatenate([p0, p1, q0, q0 + wall])
        w = point - np.concatenate([q0, q0, p0, p0])
        along = np.concatenate([wall, wall, motion, motion])
        product = w * along.conj()
        t = product.real * np.concatenate([inv_wall, inv_wall, inv_motion, inv_motion])
        np.maximum(t, 0.0, out=t)
        np.minimum(t, 1.0, out=t)
        w -= t * along
        distance = np.abs(w).reshape(4, -1).min(axis=0)
        side = product.imag.reshape(4, -1)  # orientations of p0, p1 to q and of q0, q1 to p
        cross = side[0] * side[1] <= 0.0
        cross &= side[2] * side[3] <= 0.0
        cross &= (side[0] != 0.0) | (side[1] != 0.0)  # collinear: the end distances are exact
        distance[cross] = 0.0
        return distance

    def _sweep_free(
        self,
        a: NDArray[np.complex128],
        b: NDArray[np.complex128],
        need: Array,
        box: tuple[Array, Array, Array, Array] | None,
    ) -> Bools:
        """(N,) whether the motions a[i] -> b[i] ((N,) complex, metres) keep need[i] metres
        from the map; box: their bounding boxes as in :meth:`_near_segments`, or None."""
        edge_row, seg_row = self._near_segments(a, b, box)
        free = np.ones(len(a), dtype=bool)
        if len(edge_row):
            close = self._pair_distance(a, b, edge_row, seg_row) < need[edge_row]
            free[edge_row[close]] = False
        return free

    def _sweep_distance(self, a: Points2, b: Points2) -> Array:
        """(N,) minimum distance from segments a[i]-b[i] (N, 2) to the map (0 where they
        cross it). Only map segments near the motion (:meth:`_near_segments`) are measured;
        the others report +inf, which is all :meth:`edges_free` needs.
        """
        ac, bc = complex_points(a), complex_points(b)
        edge_row, seg_row = self._near_segments(ac, bc, None)
        out = np.full(len(a), np.inf)
        if len(edge_row):
            np.minimum.at(out, edge_row, self._pair_distance(ac, bc, edge_row, seg_row))
        return out

    def sample_free(self, n: int, rng: np.random.Generator, max_batches: int = 1000) -> Points2:
        """(n, 2) points drawn uniformly in the bounding box and kept where free."""
        b = self.bounds
        kept: list[Points2] = []
        count = 0
        for _ in range(max_batches):
            batch = rng.uniform(b[:2], b[2:], size=(max(2 * (n - count), 64), 2))
            batch = batch[self.points_free(batch)]
            kept.append(batch)
            count += len(batch)
            if count >= n:
                return np.vstack(kept)[:n]
        raise ValueError(f"found only {count} of {n} free points: is the map all obstacle?")


def _abs2(z: NDArray[np.complex128]) -> Array:
    """(N,) squared modulus of complex z (N,)."""
    return z.real * z.real + z.imag * z.imag


def _as_points(points: Points2) -> Points2:
    p = np.asarray(points, dtype=float)
    if p.ndim == 1:
        p = p.reshape(1, 2)
    if p.ndim != 2 or p.shape[1] != 2:
        raise ValueError(f"expected (N, 2) points, got shape {p.shape}")
    return p


# --- roadmap ------------------------------------------------------------------------------------


def node_positions(graph: nx.Graph) -> tuple[list[int], Points2]:
    """Node ids and their (N, 2) positions, metres, in the graph's node order."""
    ids = list(graph.nodes)
    xy = np.array([(graph.nodes[n]["x"], graph.nodes[n]["y"]) for n in ids], dtype=float)
    return ids, xy.reshape(-1, 2)


def count_components(graph: nx.Graph) -> int:
    """Number of connected components (islands) of the roadmap; 0 for an empty graph."""
    return nx.number_connected_components(graph) if graph.number_of_nodes() else 0


def prm_node_count(free_area_m2: float, density_per_m2: float | None, cap: int) -> int:
    """How many roadmap nodes a free space of ``free_area_m2`` gets: ``density_per_m2`` per
    square metre (at least 10), at most ``cap``; without a density, ``cap`` itself."""
    if density_per_m2 is None:
        return int(cap)
    return int(min(cap, max(10, math.ceil(density_per_m2 * free_area_m2))))


def estimate_free_area(collision: MapCollision, samples: int = 20000, seed: int = 0) -> float:
    """Square metres of the bounding box where the robot's centre is free (Monte Carlo,
    ``samples`` points from a fixed seed, so the same map always gives the same number)."""
    b = collision.bounds
    rng = np.random.default_rng(seed)
    points = rng.uniform(b[:2], b[2:], size=(samples, 2))
    box = float((b[2] - b[0]) * (b[3] - b[1]))
    return box * float(collision.points_free(points).mean())


GAP_MAX_M = 1.6  # wall ends closer than this (m) may frame a door
GAP_REACH_M = 0.5  # a door's nodes: its middle and this far (m) out on either side


def gap_points(
    collision: MapCollision, max_gap_m: float = GAP_MAX_M, reach_m: float = GAP_REACH_M
) -> Points2:
    """Nodes for the doors of a map (K, 2), metres, world: where two wall *ends* (segment
    endpoints no other segment shares: not corners) lie between the robot's diameter plus
    margins and ``max_gap_m`` apart with free room between them, the gap's middle and the
    points ``reach_m`` out on each side of it along its normal (those that are free).

    Uniform samples rarely land in a door: the free width of a 0.9 m door for the centre of
    a 0.3 m robot is 0.2 m, and a straight edge through it needs nodes lined up on both sides.
    A roadmap of 600 samples on a 12 x 8 m flat missed one of its six doors on four seeds of
    five, and its paths were up to twice the shortest; with these nodes, within 3 %.
    """
    segments = np.asarray(collision.segments, dtype=float).reshape(-1, 4)
    ends = np.round(np.vstack([segments[:, :2], segments[:, 2:]]), 6)
    unique, counts = np.unique(ends, axis=0, return_counts=True)
    ends = unique[counts == 1]
    if ends.shape[0] < 2:
        return np.zeros((0, 2))
    pairs = cKDTree(ends).query_pairs(max_gap_m, output_type="ndarray").reshape(-1, 2)
    a, b = ends[pairs[:, 0]], ends[pairs[:, 1]]
    width = np.linalg.norm(b - a, axis=1)
    keep = width > 2.0 * collision.clearance
    a, b, width = a[keep], b[keep], width[keep]
    if a.shape[0] == 0:
        return np.zeros((0, 2))
    middle = 0.5 * (a + b)
    normal = np.column_stack([-(b - a)[:, 1], (b - a)[:, 0]]) / width[:, None]
    doors = collision.points_free(middle)
    candidates = np.vstack([
        middle[doors], middle[doors] + reach_m * normal[doors], middle[doors] - reach_m * normal[doors]
    ])
    candidates = candidates[collision.points_free(candidates)]
    return np.unique(np.round(candidates, 3), axis=0)


def build_prm(
    collision: MapCollision,
    n_nodes: int,
    rng: np.random.Generator,
    k_neighbors: int | None = 10,
    radius: float | None = None,
    doors: bool = True,
) -> nx.Graph:
    """PRM roadmap: n_nodes free samples, plus (``doors``) the map's door nodes
    (:func:`gap_points`), joined to neighbours by collision-free straight edges.

    Neighbours are the k_neighbors nearest samples, or, when radius (metres) is given, every
    sample within radius. Nodes are ints 0..N-1 (the samples first, then the door nodes) with
    attributes ``x, y`` (metres, world); edges carry ``length`` (metres). Deterministic for a
    given rng (the door nodes draw nothing from it).
    """
    if n_nodes < 1:
        raise ValueError("build_prm needs n_nodes >= 1")
    points = collision.sample_free(n_nodes, rng)
    if doors:
        points = np.vstack([points, gap_points(collision)])
    n_nodes = points.shape[0]
    tree = cKDTree(points)
    if radius is not None:
        pairs = tree.query_pairs(radius, output_type="ndarray")
    else:
        k = min(int(k_neighbors or 10) + 1, n_nodes)
        _, idx = tree.query(points, k=k)
        idx = np.asarray(idx).reshape(n_nodes, -1)
        i = np.repeat(np.arange(n_nodes), idx.shape[1] - 1)
        j = idx[:, 1:].ravel()
        pairs = np.unique(np.sort(np.column_stack([i, j]), axis=1), axis=0)
    pairs = pairs.reshape(-1, 2)
    free = collision.edges_free(points[pairs[:, 0]], points[pairs[:, 1]])
    pairs = pairs[free]
    lengths = np.linalg.norm(points[pairs[:, 0]] - points[pairs[:, 1]], axis=1)
    graph: nx.Graph = nx.Graph()
    graph.add_nodes_from((i, {"x": float(x), "y": float(y)}) for i, (x, y) in enumerate(points))
    graph.add_edges_from(
        (int(u), int(v), {"length": float(w)}) for (u, v), w in zip(pairs, lengths, strict=True)
    )
    return graph


def resample_polyline(points: Points2, spacing: float, thin: bool = True) -> Points2:
    """A polyline (N, 2) metres with no hop longer than ``spacing`` metres, ends kept.

    With ``thin`` the points are evenly spaced along the arc length (dense odometry poses
    become one point per spacing; corners are cut by at most a fraction of spacing). Without
    it every vertex is kept and each segment is split evenly, so all hops lie on the polyline.
    """
    p = _as_points(points)
    if len(p) < 2:
        return p.copy()
    seg = np.linalg.norm(np.diff(p, axis=0), axis=1)
    keep = np.concatenate([[True], seg > 1e-9])
    p, seg = p[keep], seg[seg > 1e-9]
    if len(p) < 2:
        return p.copy()
    if thin:
        arc = np.concatenate([[0.0], np.cumsum(seg)])
        s = np.linspace(0.0, arc[-1], max(int(np.ceil(arc[-1] / spacing - 1e-9)), 1) + 1)
        return np.column_stack([np.interp(s, arc, p[:, 0]), np.interp(s, arc, p[:, 1])])
    pieces = np.maximum(np.ceil(seg / spacing - 1e-9).astype(int), 1)
    out = [p[:1]]
    for a, b, count in zip(p[:-1], p[1:], pieces, strict=True):
        t = (np.arange(1, count + 1) / count)[:, None]
        out.append(a + t * (b - a))
    return np.vstack(out)


# --- persistence --------------------------------------------------------------------------------


def save_graph(graph: nx.Graph, path: str | os.PathLike[str], map_key: str) -> None:
    """Write the roadmap to ``path`` as GraphML, atomically.

    The graph is written to a temporary file in the same directory, flushed and fsynced, then
    renamed over ``path`` (os.replace) and the directory is fsynced, so a reader sees either
    the old file or the complete new one, even if the writer is killed. The graph-level
    attributes ``map_key``, ``format_version`` and ``kind`` are added to the file (the caller's
    graph is not modified).
    """
    with atomic_open(Path(path)) as handle:
        handle.write(graphml_text(saved_copy(graph, map_key)).encode("utf-8"))


def saved_copy(graph: nx.Graph, map_key: str) -> nx.Graph:
    """What :func:`save_graph` writes of ``graph``: positions, edge lengths and counters, the
    graph's plain attributes and the file's own."""
    out: nx.Graph = nx.Graph()
    out.graph.update(
        {k: v for k, v in graph.graph.items() if isinstance(v, (str, int, float, bool))}
    )
    out.graph.update({"map_key": map_key, "format_version": FORMAT_VERSION, "kind": GRAPH_KIND})
    out.add_nodes_from(
        (int(n), {"x": float(d["x"]), "y": float(d["y"])}) for n, d in graph.nodes(data=True)
    )
    out.add_edges_from(
        (
            int(u),
            int(v),
            {
                "length": float(d["length"]),
                "traversed": int(d.get("traversed", 0)),
                "blocked": int(d.get("blocked", 0)),
            },
        )
        for u, v, d in graph.edges(data=True)
    )
    return out


def load_graph(path: str | os.PathLike[str], map_key: str) -> nx.Graph:
    """Read a roadmap written by :func:`save_graph` and check it was built for ``map_key``.

    Raises RoadmapMissing if there is no file, RoadmapCorrupt if it is not a complete
    roadmap, RoadmapMismatch if it belongs to another map or format. The file is only read:
    never deleted, repaired or overwritten; what to do with a bad file is the caller's choice.
    """
    source = Path(path)
    if not source.exists():
        raise RoadmapMissing(f"roadmap file {source} does not exist")
    try:
        graph = nx.read_graphml(source, node_type=int)
    except (ElementTree.ParseError, nx.NetworkXError, ValueError, KeyError, TypeError) as error:
        raise RoadmapCorrupt(f"roadmap file {source} is not readable GraphML: {error}") from error
    if graph.is_directed() or graph.is_multigraph():
        raise RoadmapCorrupt(f"roadmap file {source} holds a directed or multi graph")
    kind = graph.graph.get("kind")
    if kind != GRAPH_KIND:
        raise RoadmapCorrupt(f"roadmap file {source} is not a robocog roadmap (kind={kind!r})")
    version = graph.graph.get("format_version")
    if version != FORMAT_VERSION:
        raise RoadmapMismatch(
            f"roadmap file {source} has format version {version!r}; this robocog reads "
            f"version {FORMAT_VERSION}"
        )
    stored_key = graph.graph.get("map_key")
    if stored_key != map_key:
        raise RoadmapMismatch(
            f"roadmap file {source} was built for map_key {stored_key!r}, not for the current "
            f"map ({map_key!r}); rebuild it or point to another file"
        )
    _check_attributes(graph, source)
    return nx.Graph(graph)


def _check_attributes(graph: nx.Graph, source: Path) -> None:
    for node, data in graph.nodes(data=True):
        x, y = data.get("x"), data.get("y")
        if not isinstance(x, float) or not isinstance(y, float) or not np.isfinite([x, y]).all():
            raise RoadmapCorrupt(f"roadmap file {source}: node {node} lacks finite x, y")
    for u, v, data in graph.edges(data=True):
        length = data.get("length")
        if not isinstance(length, float) or not np.isfinite(length) or length < 0.0:
            raise RoadmapCorrupt(f"roadmap file {source}: edge {u}-{v} lacks a valid length")
        for count in ("traversed", "blocked"):  # learned counts; files before them have none
            value = data.setdefault(count, 0)
            if not isinstance(value, int) or value < 0:
                raise RoadmapCorrupt(f"roadmap file {source}: edge {u}-{v} has a bad {count}")

"""Line-of-sight pruning of a polyline, with a memory of what the map lets the roadmap see.

A roadmap path is a chain of PRM nodes; the straight hops between non-neighbouring vertices
that are free make it shorter. :func:`shortcut_path` tests every pair of vertices in one
vectorised call and takes the shortest chain through the visible pairs (optimal among the
path's own vertices, unlike greedy pruning).

On a building's map that collision call is most of a query's cost, and it keeps asking the
same questions: paths through one aisle or one door share their nodes, and whether node u
sees node v on the *map* does not change while the map and the graph hold. A caller that
keeps a :class:`SightMemory` (the planner keeps one per graph index) passes the vertices'
roadmap rows, and pairs of nodes already measured are not measured again. Only the map's
answer is remembered: the blocked places a query avoids are tested afresh every time, and so
is every hop from the robot's start (its own clearance) or to a point that is not a node.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from robocog.geometry import Array, Points2, complex_points, point_segment_distance
from robocog.navigation.freespace import MapCollision

__all__ = ["SightMemory", "shortcut_path"]

IntArray = NDArray[np.int64]


DENSE_ROWS = 4096  # a memory of up to this many rows is a flat byte table (<= 16 MB)
SPARSE_CHAIN = 64  # pieces up to this many vertices pick their chain by a loop over pairs


class SightMemory:
    """Which pairs of roadmap rows see each other on the map at the planner's clearance.

    rows: how many rows the graph index has (a pair's key is ``low * rows + high``).
    capacity: at most this many pairs are kept; when full the memory starts afresh, so it
    costs a bounded few megabytes however long the robot lives. Valid only for one map, one
    clearance and one numbering of the rows: the planner drops it when the graph changes, and
    ``owner`` (the collision model it was measured with) lets it notice another map.

    Up to ``DENSE_ROWS`` rows the answers sit in a flat byte table indexed by key (0 unknown,
    1 blocked, 2 visible), which answers a query's few hundred pairs in one gather; larger
    roadmaps keep a dict. The table is allocated zeroed (untouched pages cost no memory);
    :meth:`touch` faults them in when the caller is idle.
    """

    def __init__(self, rows: int, capacity: int = 60_000, owner: object = None) -> None:
        self.owner = owner
        self.rows = int(rows)
        self.capacity = int(capacity)
        self._seen: dict[int, bool] = {}
        dense = self.rows <= DENSE_ROWS
        self._table = np.zeros(self.rows * self.rows if dense else 0, dtype=np.int8)
        self._touched = not dense
        self._count = 0
        self.hits = 0
        self.misses = 0

    def touch(self) -> None:
        """Fault in the table's pages now (about a millisecond for 2,000 rows), so that the
        queries do not pay a page fault per new pair; call it when idle."""
        if not self._touched:
            self._table[::4096] = 0
            self._touched = True

    def __len__(self) -> int:
        return self._count if self.rows <= DENSE_ROWS else len(self._seen)

    def keys(self, a: IntArray, b: IntArray) -> IntArray:
        """(N,) pair keys of rows a, b (N,); -1 where either is not a row (negative)."""
        low, high = np.minimum(a, b), np.maximum(a, b)
        return np.where(low >= 0, low * self.rows + high, -1)

    def recall(self, keys: IntArray) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
        """(known, visible) for keys (N,): known where the pair was measured before."""
        if self.rows <= DENSE_ROWS:
            valid = keys >= 0
            codes = self._table[np.where(valid, keys, 0)]
            codes[~valid] = 0
            known = codes > 0
            visible = codes == 2
            asked = int(np.count_nonzero(valid))
        else:
            seen = self._seen
            answers = [seen.get(k, -1) if k >= 0 else -1 for k in keys.tolist()]
            codes = np.array(answers, dtype=np.int8)
            known = codes >= 0
            visible = codes == 1
            asked = int((keys >= 0).sum())
        hits = int(np.count_nonzero(known))
        self.hits += hits
        self.misses += asked - hits  # pairs it could have known
        return known, visible

    def remember(self, keys: IntArray, visible: NDArray[np.bool_]) -> None:
        """Store the map's answers for keys (N,) >= 0."""
        if self.rows > DENSE_ROWS:
            if len(self._seen) + len(keys) > self.capacity:
                self._seen.clear()
            self._seen.update(zip(keys.tolist(), visible.tolist(), strict=True))
            return
        new = int(np.count_nonzero(self._table[keys] == 0))
        if self._count + new > self.capacity:
            self._table[:] = 0
            self._count = 0
            new = len(np.unique(keys))
        self._table[keys] = np.where(visible, 2, 1)
        self._count += new


def shortcut_path(
    collision: MapCollision,
    path: Points2,
    start_clearance: float | None = None,
    obstacles: Points2 | None = None,
    obstacle_radius: float | Array = 0.0,
    max_points: int = 200,
    rows: IntArray | None = None,
    memory: SightMemory | None = None,
) -> Points2:
    """Shortest sub-polyline of ``path`` (N, 2) metres whose straight hops are all free.

    Hops from the first vertex use ``start_clearance`` (the robot may sit inside the margin);
    hops passing within ``obstacle_radius`` (metres, scalar or (K,)) of any of ``obstacles``
    (K, 2) are refused, so a detour around a blocked place is not cut back through it. Paths
    longer than ``max_points`` are shortcut piecewise, then as a whole, to bound the O(N^2)
    cost. The path's own hops are assumed free. rows (N,): the roadmap row of each vertex, -1
    for a point that is not a node; with ``memory``, the map's answers for pairs of nodes are
    recalled and remembered there (same result, fewer collision checks).
    """
    p = np.asarray(path, dtype=float).reshape(-1, 2)
    if len(p) <= 2:
        return p.copy()
    r = np.full(len(p), -1, dtype=np.int64) if rows is None or memory is None else np.asarray(rows)
    if len(r) != len(p):
        raise ValueError(f"shortcut_path needs one row per vertex, got {len(r)} for {len(p)}")
    order = _order(collision, p, r, start_clearance, obstacles, obstacle_radius, max_points, memory)
    return p[order]


def _order(
    collision: MapCollision,
    p: Points2,
    rows: IntArray,
    start_clearance: float | None,
    obstacles: Points2 | None,
    obstacle_radius: float | Array,
    max_points: int,
    memory: SightMemory | None,
) -> IntArray:
    """Indices into p (N, 2) of the kept vertices, first and last included.

    A long path is cut into pieces of ``max_points`` vertices sharing their ends; every
    piece's pairs go to the collision model in one call, then the joined result is pruned
    once more as a whole (itself in pieces if still long).
    """
    n = len(p)
    if n <= 2:
        return np.arange(n)
    starts = list(range(0, n - 1, max_points - 1))
    pieces = [np.arange(lo, min(lo + max_points, n)) for lo in starts]
    visible = _sight(collision, p, rows, pieces, start_clearance, obstacles, obstacle_radius,
                     memory)
    kept = [piece[_chain(p[piece], seen)] for piece, seen in zip(pieces, visible, strict=True)]
    joined = np.concatenate([kept[0]] + [k[1:] for k in kept[1:]])
    if len(pieces) > 1 and len(joined) < n:
        again = _order(collision, p[joined], rows[joined], start_clearance, obstacles,
                       obstacle_radius, max_points, memory)
        return joined[again]
    return joined


_PAIRS: dict[int, tuple[IntArray, IntArray]] = {}


def _pairs(m: int) -> tuple[IntArray, IntArray]:
    """(i, j) with i + 2 <= j < m, ordered by j then i (the order the chain relaxes them)."""
    cached = _PAIRS.get(m)
    if cached is None:
        i, j = np.triu_indices(m, k=2)  # neighbours are the path's own free hops
        order = np.lexsort((i, j))
        cached = (i[order], j[order])
        if len(_PAIRS) < 512:
            _PAIRS[m] = cached
    return cached


def _sight(
    collision: MapCollision,
    p: Points2,
    rows: IntArray,
    pieces: list[IntArray],
    start_clearance: float | None,
    obstacles: Points2 | None,
    obstacle_radius: float | Array,
    memory: SightMemory | None,
) -> list[tuple[IntArray, IntArray, NDArray[np.bool_]]]:
    """For each piece (vertex indices into p), its pairs (i, j) (piece-local, i + 2 <= j,
    ordered by j then i) and whether each is visible."""
    local = [_pairs(len(piece)) for piece in pieces]
    if len(pieces) == 1:
        i, j = pieces[0][0] + local[0][0], pieces[0][0] + local[0][1]
    else:
        i = np.concatenate([piece[0] + li for piece, (li, _) in zip(pieces, local, strict=True)])
        j = np.concatenate([piece[0] + lj for piece, (_, lj) in zip(pieces, local, strict=True)])
    clearance = collision.clearance
    need: float | Array = clearance
    first = None
    if start_clearance is not None and start_clearance != clearance:
        first = i == 0
        need = np.where(first, start_clearance, clearance)
    visible = np.zeros(len(i), dtype=bool)
    check = None
    keys = None
    if memory is not None:
        keys = memory.keys(rows[i], rows[j])
        if first is not None:
            keys[first] = -1  # the start's own clearance: not the map's answer
        known, answer = memory.recall(keys)
        visible[known] = answer[known]
        check = np.flatnonzero(~known)
    pc = complex_points(p)  # (1-D gathers: many times faster than (N, 2) rows)
    if check is None:
        free = collision.edges_free_complex(pc[i], pc[j], need)
        visible[:] = free
    elif len(check):
        free = collision.edges_free_complex(
            pc[i[check]], pc[j[check]], need if first is None else need[check]
        )
        visible[check] = free
        assert keys is not None and memory is not None
        store = keys[check] >= 0
        memory.remember(keys[check][store], free[store])
    if obstacles is not None and len(obstacles):
        look = np.flatnonzero(visible)
        if len(look):
            hops = np.hstack([np.take(p, i[look], axis=0), np.take(p, j[look], axis=0)])
            centres = np.asarray(obstacles, dtype=float).reshape(-1, 2)
            radii = np.broadcast_to(np.asarray(obstacle_radius, dtype=float), (len(centres),))
            near = point_segment_distance(centres, hops) < radii[:, None]
            visible[look[near.any(axis=0)]] = False
    out = []
    lo = 0
    for li, lj in local:
        hi = lo + len(li)
        out.append((li, lj, visible[lo:hi]))
        lo = hi
    return out


def _chain(p: Points2, sight: tuple[IntArray, IntArray, NDArray[np.bool_]]) -> IntArray:
    """The shortest chain 0 -> m-1 of p (m, 2) through the visible pairs (i, j, visible)
    of :func:`_sight` and the neighbouring vertices.

    The pairs only point forward, so one sweep over the vertices in order is the exact
    shortest path (a DAG); every hop also costs a picometre, so of two equal chains the one
    with fewer hops wins, and of two equal predecessors the earlier one (both ways below).
    A short piece relaxes its visible pairs in a plain loop (ordered by j then i, so every
    predecessor is final when used); a long one sweeps a dense matrix of lengths.
    """
    m = len(p)
    i, j, seen = sight
    if m <= SPARSE_CHAIN:
        hop = np.arange(m - 1)
        vi = np.concatenate([hop, i[seen]])
        vj = np.concatenate([hop + 1, j[seen]])
        order = np.lexsort((vi, vj))
        vi, vj = vi[order], vj[order]
        delta = np.take(p, vi, axis=0) - np.take(p, vj, axis=0)
        lengths = (np.sqrt(np.add.reduce(delta * delta, axis=1)) + 1e-12).tolist()
        dist = [math.inf] * m
        dist[0] = 0.0
        before = [0] * m
        for a, b, length in zip(vi.tolist(), vj.tolist(), lengths, strict=True):
            total = dist[a] + length
            if total < dist[b]:
                dist[b], before[b] = total, a
    else:
        matrix = np.eye(m, k=1, dtype=bool)
        matrix[i, j] = seen
        lengths = np.linalg.norm(p[:, None, :] - p[None, :, :], axis=2) + 1e-12
        lengths[~matrix] = np.inf
        dist_array = np.full(m, np.inf)
        dist_array[0] = 0.0
        before_array = np.zeros(m, dtype=np.int64)
        for b in range(1, m):
            total = dist_array[:b] + lengths[:b, b]
            best = int(np.argmin(total))
            dist_array[b], before_array[b] = total[best], best
        before = before_array.tolist()
    chain = [m - 1]
    while chain[-1] != 0:
        chain.append(before[chain[-1]])
    return np.array(chain[::-1], dtype=np.int64)

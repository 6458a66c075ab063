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

import numpy as np
from numpy.typing import NDArray

from robocog.geometry import Array, Points2, point_segment_distance
from robocog.navigation.freespace import MapCollision

__all__ = ["SightMemory", "shortcut_path"]

IntArray = NDArray[np.int64]


class SightMemory:
    """Which pairs of roadmap rows see each other on the map at the planner's clearance.

    rows: how many rows the graph index has (a pair's key is ``low * rows + high``).
    capacity: at most this many pairs are kept; when full the memory starts afresh, so it
    costs a bounded few megabytes however long the robot lives. Valid only for one map, one
    clearance and one numbering of the rows: the planner drops it when the graph changes, and
    ``owner`` (the collision model it was measured with) lets it notice another map.
    """

    def __init__(self, rows: int, capacity: int = 60_000, owner: object = None) -> None:
        self.owner = owner
        self.rows = int(rows)
        self.capacity = int(capacity)
        self._seen: dict[int, bool] = {}
        self.hits = 0
        self.misses = 0

    def __len__(self) -> int:
        return len(self._seen)

    def keys(self, a: IntArray, b: IntArray) -> IntArray:
        """(N,) pair keys of rows a, b (N,); -1 where either is not a row (negative)."""
        low, high = np.minimum(a, b), np.maximum(a, b)
        return np.where(low >= 0, low * self.rows + high, -1)

    def recall(self, keys: IntArray) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
        """(known, visible) for keys (N,): known where the pair was measured before."""
        seen = self._seen
        answers = [seen.get(k, -1) if k >= 0 else -1 for k in keys.tolist()]
        codes = np.array(answers, dtype=np.int8)
        known = codes >= 0
        self.hits += int(known.sum())
        self.misses += int((keys >= 0).sum() - known.sum())  # pairs it could have known
        return known, codes == 1

    def remember(self, keys: IntArray, visible: NDArray[np.bool_]) -> None:
        """Store the map's answers for keys (N,) >= 0."""
        if len(self._seen) + len(keys) > self.capacity:
            self._seen.clear()
        self._seen.update(zip(keys.tolist(), visible.tolist(), strict=True))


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


def _sight(
    collision: MapCollision,
    p: Points2,
    rows: IntArray,
    pieces: list[IntArray],
    start_clearance: float | None,
    obstacles: Points2 | None,
    obstacle_radius: float | Array,
    memory: SightMemory | None,
) -> list[NDArray[np.bool_]]:
    """For each piece (vertex indices into p), its (m, m) upper-triangular visibility."""
    owner, first, second = [], [], []
    for k, piece in enumerate(pieces):
        i, j = np.triu_indices(len(piece), k=2)  # neighbours are the path's own free hops
        owner.append(np.full(len(i), k))
        first.append(piece[i])
        second.append(piece[j])
    who, i, j = np.concatenate(owner), np.concatenate(first), np.concatenate(second)
    need = np.full(len(i), collision.clearance)
    if start_clearance is not None:
        need[i == 0] = start_clearance
    visible = np.zeros(len(i), dtype=bool)
    ask = np.ones(len(i), dtype=bool)
    keys = None
    if memory is not None:
        keys = memory.keys(rows[i], rows[j])
        keys[need != collision.clearance] = -1  # the start's own clearance: not the map's answer
        known, answer = memory.recall(keys)
        visible[known] = answer[known]
        ask = ~known
    check = np.flatnonzero(ask)
    if len(check):
        free = collision.edges_free(p[i[check]], p[j[check]], need[check])
        visible[check] = free
        if keys is not None:
            store = keys[check] >= 0
            memory.remember(keys[check][store], free[store])
    if obstacles is not None and len(obstacles):
        check = np.flatnonzero(visible)
        if len(check):
            hops = np.hstack([p[i[check]], p[j[check]]])
            centres = np.asarray(obstacles, dtype=float).reshape(-1, 2)
            radii = np.broadcast_to(np.asarray(obstacle_radius, dtype=float), (len(centres),))
            near = point_segment_distance(centres, hops) < radii[:, None]
            visible[check[near.any(axis=0)]] = False
    out = []
    for k, piece in enumerate(pieces):
        m = len(piece)
        seen = np.eye(m, k=1, dtype=bool)
        mine = who == k
        base = piece[0]
        seen[i[mine] - base, j[mine] - base] = visible[mine]
        out.append(seen)
    return out


def _chain(p: Points2, seen: NDArray[np.bool_]) -> IntArray:
    """The shortest chain 0 -> m-1 through visible pairs ``seen`` (m, m), i < j only.

    The pairs only point forward, so one sweep over the vertices in order is the exact
    shortest path (a DAG); every hop also costs a picometre, so of two equal chains the one
    with fewer hops wins.
    """
    m = len(p)
    lengths = np.linalg.norm(p[:, None, :] - p[None, :, :], axis=2) + 1e-12
    lengths[~seen] = np.inf
    dist = np.full(m, np.inf)
    dist[0] = 0.0
    before = np.zeros(m, dtype=np.int64)
    for j in range(1, m):
        total = dist[:j] + lengths[:j, j]
        best = int(np.argmin(total))
        dist[j], before[j] = total[best], best
    order = [m - 1]
    while order[-1] != 0:
        order.append(int(before[order[-1]]))
    return np.array(order[::-1], dtype=np.int64)

"""Shortest roadmap distances between every pair of nodes, filled in while the planner idles.

A roadmap query is a search over the whole graph: one Dijkstra run from the start's
reachable nodes, about 0.3 ms on a 2,000-node roadmap, most of a query's budget. The graph
changes seldom (an RRT join, a learning pass every half minute, a consolidation), and the
planner is idle most of the time in between, so the distances between *all* node pairs are
worth keeping: a query then picks its entry and exit nodes from a k x k block of the table,
and its node path is a walk along the stored predecessors. The table is filled a slice of
source rows at a time (:meth:`AllPairs.fill`), so an idle tick does a bounded amount of work;
until it is complete, or while some edges are blocked (they cost extra, so the table's
distances do not hold), the planner runs Dijkstra as before.

The answer is the same minimum as the single Dijkstra run from a virtual start node, i.e.
min over start node s and goal node g of d(start, s) + D(s, g) + d(g, goal); only exact ties
may be broken differently. Memory is 6 bytes per pair (float32 distance, int16 predecessor
below 32,767 nodes), so the table is only kept up to :data:`MAX_NODES` nodes (37.5 MB).
"""

from __future__ import annotations

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

MAX_NODES = 2500  # larger roadmaps (whole buildings) keep planning with Dijkstra alone
SLICE_WORK = 1_000_000  # source rows x adjacency entries per :meth:`AllPairs.fill` call


class AllPairs:
    """Distances (metres) and predecessors between all rows of a symmetric CSR adjacency.

    matrix: (N, N) CSR of edge costs, metres, the planner's roadmap index rows.
    """

    def __init__(self, matrix: csr_matrix) -> None:
        n = matrix.shape[0]
        if n > MAX_NODES:
            raise ValueError(f"an all-pairs table is kept up to {MAX_NODES} nodes, got {n}")
        self.matrix = matrix
        self.distance = np.full((n, n), np.inf, dtype=np.float32)
        self.predecessor = np.full((n, n), -1, dtype=np.int16 if n < 32767 else np.int32)
        self.filled = 0  # rows [0, filled) are done
        self.rows_per_fill = max(1, SLICE_WORK // max(1, matrix.nnz))

    @property
    def size(self) -> int:
        return int(self.matrix.shape[0])

    @property
    def complete(self) -> bool:
        return self.filled >= self.size

    def fill(self) -> bool:
        """Compute the next slice of source rows; True while rows remain after it."""
        if self.complete:
            return False
        rows = np.arange(self.filled, min(self.size, self.filled + self.rows_per_fill))
        distance, predecessor = dijkstra(
            self.matrix, directed=True, indices=rows, return_predecessors=True
        )
        self.distance[rows] = distance
        predecessor[predecessor < 0] = -1
        self.predecessor[rows] = predecessor
        self.filled = int(rows[-1]) + 1
        return not self.complete

    def best(
        self, start_rows: np.ndarray, start_d: np.ndarray, goal_rows: np.ndarray, goal_d: np.ndarray
    ) -> tuple[int, int, float]:
        """(start row, goal row, total metres) minimising start_d + D + goal_d; inf if none."""
        total = (
            self.distance[np.ix_(start_rows, goal_rows)].astype(float)
            + start_d[:, None]
            + goal_d[None, :]
        )
        flat = int(np.argmin(total))
        i, j = divmod(flat, total.shape[1])
        return int(start_rows[i]), int(goal_rows[j]), float(total[i, j])

    def path(self, source: int, target: int) -> list[int]:
        """Rows from ``source`` to ``target`` along the stored shortest path."""
        parents = self.predecessor[source]
        rows = [target]
        while rows[-1] != source:
            parent = int(parents[rows[-1]])
            if parent < 0:
                raise ValueError(f"no stored path from row {source} to row {target}")
            rows.append(parent)
        return rows[::-1]

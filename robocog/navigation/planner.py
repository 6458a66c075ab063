"""Base path planner over the roadmap G_B, with RRT-Connect for islands (paper 2.3, 2.5).

A query is the paper's recipe: the nearest graph node to the start, the nearest to the goal,
a path through the graph. "Nearest" means nearest *reachable*: among the k nearest nodes
(cKDTree) those whose straight edge to the point is free, preferring a pair of start and goal
nodes in one component, so a wall between the point and its nearest node does not matter.
When no such pair exists the roadmap has an island between them: RRT-Connect searches from
the start side to the goal side, and its path is inserted into the graph as nodes and edges,
joining the islands for good. The node path is one Dijkstra search (scipy, compiled) on a CSR
copy of the graph from a virtual start node linked to every reachable start node at its
distance; the goal node is the reachable one that minimises graph distance + the last hop, so
entry and exit nodes are chosen for the whole path, not for the hops alone (a graph asked
often enough gets an all-pairs distance table instead, filled when idle by
:meth:`GraphPlanner.prepare`, :mod:`robocog.navigation.all_pairs`). It is pruned by
line of sight and pulled tight around the corners it passes (:mod:`robocog.navigation.tighten`),
which takes it close to the true shortest path. Edge costs are the lengths
scaled by what was learned (:func:`robocog.navigation.learning.edge_cost`: edges often
blocked cost up to 20 % more).

The interface is Nav2's ``plan(start, goal) -> path`` with typed failures (StartOccupied,
GoalOccupied, GoalOutsideMap, NoPathFound). Blocked places (the band's ``path_blocked``) are
remembered with an expiry time: edges near them cost ``blocked_penalty`` metres extra until
then, and the line-of-sight pruning will not cut through them. Blocking penalises instead of
removing, so a door that is the only way stays usable (``PlanResult.through_blocked`` says so).
When every roadmap path crosses a blocked place, the roadmap may just not know the other way
(no PRM edge happened to pass a second door): RRT-Connect then searches the map with the
blocked places as point obstacles, and a detour it finds is inserted into the graph like an
island bridge (``detour_with_rrt``; a failed search is not repeated for the same blocks).
Likewise, a roadmap path much longer than the straight distance suggests a door the roadmap
missed: a small RRT search may find a shorter way (``refine_ratio``). That search rarely pays
on a dense roadmap and was the query's tail latency (tens of ms), so it is *deferred*: the
query returns the roadmap path at once and notes the pair (one per start/goal cell of
``REFINE_CELL_M``, never again for the same cells); :meth:`GraphPlanner.improve`, called when
the caller is idle, runs one such search and inserts a path at least 10 % shorter.

Every RRT search is bounded by iterations only, unless the caller gives a wall-clock cap
(real-time runs may), so a run in ``--speed max`` does not depend on the machine's load.

Pure and synchronous; the graph is mutated in place (RRT insertion, learning, consolidation),
which is the point. Inserted paths join the graph by the sparse rule of
:mod:`robocog.navigation.learning`. Lookup structures (KD-tree, components, CSR adjacency) are
cached and rebuilt when the node count changes; call :meth:`GraphPlanner.invalidate` after
adding or removing edges directly (:meth:`GraphPlanner.learn` and
:meth:`GraphPlanner.consolidate` do it).

Long: one planner class (graph search, RRT joins and detours, blocked edges,
learning) whose parts share the roadmap index; the RRT itself is ``rrt.py``.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field
from typing import Any

import networkx as nx
import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import connected_components, dijkstra
from scipy.spatial import cKDTree

from robocog.geometry import Array, Points2, point_segment_distance
from robocog.navigation.all_pairs import MAX_NODES as ALL_PAIRS_MAX_NODES
from robocog.navigation.all_pairs import AllPairs
from robocog.navigation.freespace import MapCollision, node_positions
from robocog.navigation.shortcut import SightMemory, shortcut_path
from robocog.navigation.learning import (
    STRETCH,
    Consolidation,
    consolidate,
    count_blocked,
    edge_cost,
    insert_path,
    learn_path,
)
from robocog.navigation.rrt import RRTBudget, rrt_connect
from robocog.navigation.tighten import tighten_path

REFINE_CELL_M = 1.0  # refinements are remembered per (start cell, goal cell) of this size
REFINE_MEMORY = 4096  # at most this many remembered refinement cells
REFINE_PENDING = 16  # at most this many refinements wait for :meth:`GraphPlanner.improve`
TABLE_AFTER_QUERIES = 8  # a graph asked this often since it changed gets its all-pairs table
SHORTCUT_PIECE = 32  # line-of-sight pruning works on pieces of this many vertices, then whole


class PlanningError(Exception):
    """A query has no answer; the subclass says why, the message gives coordinates."""


class StartOccupied(PlanningError):
    """The start is outside the map or closer than the robot radius to a map segment."""


class GoalOccupied(PlanningError):
    """The goal is inside the map but too close to a map segment for the robot."""


class GoalOutsideMap(PlanningError):
    """The goal lies outside the map's bounding box."""


class NoPathFound(PlanningError):
    """Start and goal are free but no path joins them within the RRT budget."""


@dataclass(frozen=True, eq=False)
class PlanResult:
    """A planned path. path: (N, 2) metres, world, from the start to the goal."""

    path: Points2
    used_rrt: bool
    nodes_added: int
    through_blocked: bool = False
    """True when no path avoids the blocked edges and this one crosses some of them."""

    @property
    def length(self) -> float:
        """Path length, metres."""
        return float(np.linalg.norm(np.diff(self.path, axis=0), axis=1).sum())


@dataclass
class PlannerStats:
    """Counters for the report's ``planner`` section."""

    queries: int = 0
    rrt_calls: int = 0
    rrt_failures: int = 0
    failures: int = 0
    nodes_added: int = 0
    nodes_learned: int = 0
    detours: int = 0
    """RRT searches around blocked places (counted in rrt_calls too)."""
    refinements: int = 0
    """RRT searches for a shorter way than the roadmap's detour (counted in rrt_calls too)."""
    refinements_inserted: int = 0
    """Refinements that found a shorter way and inserted it."""
    consolidations: int = 0
    nodes_merged: int = 0
    edges_pruned: int = 0


@dataclass
class _Index:
    """Lookup structures over the graph, valid while its node count holds."""

    signature: int
    ids: list[int]
    xy: Points2
    tree: cKDTree | None
    position: dict[int, tuple[float, float]]
    row: dict[int, int]  # node id -> row of ids/xy/CSR
    labels: np.ndarray  # (N,) component label per row
    indptr: np.ndarray  # CSR of the symmetric adjacency, N rows
    indices: np.ndarray
    cost: np.ndarray  # planning cost per CSR entry, metres
    entries: np.ndarray  # (E, 2) CSR entries of each edge (both directions)
    edge_of: dict[tuple[int, int], int]  # _key(u, v) -> edge row
    edges: np.ndarray  # (E, 2) node ids
    edge_segments: Points2  # (E, 4) metres
    edge_tree: cKDTree | None  # over edge midpoints
    edge_reach: float  # half the longest edge, metres
    all_pairs: AllPairs | None = None  # filled by :meth:`GraphPlanner.prepare` when idle
    sight: SightMemory | None = None  # which node pairs see each other on the map
    queries: int = 0  # queries answered on this graph, which is what makes the table pay


@dataclass
class _Blocks:
    """Blocked edges (key -> until) and blocked places (centre, radius, until)."""

    edges: dict[tuple[int, int], float] = field(default_factory=dict)
    places: list[tuple[Points2, float, float]] = field(default_factory=list)

    def expire(self, now: float) -> None:
        self.edges = {edge: until for edge, until in self.edges.items() if until > now}
        self.places = [place for place in self.places if place[2] > now]


def _key(u: int, v: int) -> tuple[int, int]:
    return (u, v) if u <= v else (v, u)


class GraphPlanner:
    """Plans base paths on a PRM roadmap; see the module docstring for the procedure.

    graph: the roadmap (node attrs ``x, y`` metres world, edge attr ``length``), mutated in
    place when RRT paths or driven paths are inserted. collision: the map the roadmap was
    built for. rng: the only source of randomness (RRT). rrt_budget: iterations and step.
    k_nearest: candidates per point for the nearest reachable node. blocked_penalty: metres
    added to a blocked edge's cost. insert_spacing: metres between nodes of inserted paths.
    detour_with_rrt: when every roadmap path crosses a blocked place, search around it with
    RRT (the blocked places as obstacles, ``detour_budget``) before settling for the blocked
    way; after a failure not again for ``detour_retry_s`` seconds (see :meth:`_detour`).
    refine_ratio, refine_slack, refine_budget: when the roadmap path is longer than
    refine_ratio x the straight distance + refine_slack metres, note the pair for an RRT
    search for a shorter way in :meth:`improve` (None: never); see :meth:`_refine`.
    stretch: the sparse-roadmap stretch factor of insertion and consolidation.
    """

    def __init__(
        self,
        graph: nx.Graph,
        collision: MapCollision,
        rng: np.random.Generator,
        rrt_budget: RRTBudget | None = None,
        k_nearest: int = 12,
        blocked_penalty: float = 100.0,
        insert_spacing: float = 0.5,
        detour_with_rrt: bool = True,
        detour_budget: RRTBudget | None = None,
        detour_retry_s: float = 5.0,
        refine_ratio: float | None = 1.5,
        refine_slack: float = 0.5,
        refine_budget: RRTBudget | None = None,
        stretch: float = STRETCH,
    ) -> None:
        self.graph = graph
        self.collision = collision
        self.rng = rng
        self.rrt_budget = rrt_budget or RRTBudget()
        self.k_nearest = k_nearest
        self.blocked_penalty = blocked_penalty
        self.insert_spacing = insert_spacing
        self.stats = PlannerStats()
        self.detour_with_rrt = detour_with_rrt
        self.refine_ratio = refine_ratio
        self.refine_slack = refine_slack
        self.refine_budget = refine_budget or RRTBudget(max_iterations=1500)
        self.stretch = stretch
        self._refined: dict[tuple[int, int, int, int], None] = {}  # insertion-ordered, bounded
        self._pending: list[tuple[Array, Array, float, float | None]] = []
        self._index: _Index | None = None
        self._blocks = _Blocks()
        self.detour_budget = detour_budget or RRTBudget(max_iterations=2000)
        self.detour_retry_s = detour_retry_s
        self._failed_detour: tuple[tuple[int, float, float], ...] | None = None
        self._detour_after = -math.inf

    # --- queries --------------------------------------------------------------------------

    def plan(self, start: Array, goal: Array, now: float = 0.0) -> PlanResult:
        """Path from start (2,) to goal (2,), metres, world, at time ``now`` seconds.

        Raises StartOccupied, GoalOutsideMap, GoalOccupied or NoPathFound. A long detour is
        noted for :meth:`improve` rather than refined here.
        """
        self.stats.queries += 1
        try:
            return self._plan(_point(start, "start"), _point(goal, "goal"), now)
        except PlanningError:
            self.stats.failures += 1
            raise

    def _plan(self, start: Array, goal: Array, now: float) -> PlanResult:
        collision = self.collision
        radius = collision.robot_radius
        # Both ends at the full clearance in one call (free there is free at the bare radius).
        start_free, goal_free = collision.points_free(np.vstack([start, goal])).tolist()
        if not start_free and not collision.points_free(start, radius)[0]:
            raise StartOccupied(
                f"start ({start[0]:.3f}, {start[1]:.3f}) m is outside the map or within the "
                f"robot radius {radius:.2f} m of a wall"
            )
        if not goal_free and not collision.inside(goal)[0]:
            b = collision.bounds
            raise GoalOutsideMap(
                f"goal ({goal[0]:.3f}, {goal[1]:.3f}) m is outside the map "
                f"[{b[0]:.2f}, {b[2]:.2f}] x [{b[1]:.2f}, {b[3]:.2f}] m"
            )
        if not goal_free:
            raise GoalOccupied(
                f"goal ({goal[0]:.3f}, {goal[1]:.3f}) m is within {collision.clearance:.2f} m "
                f"of a wall"
            )
        # A robot that drifted into the margin may leave it: only hops from the start use the
        # bare radius, and only when the start is not free with the full clearance.
        start_clearance = None if start_free else radius
        self._blocks.expire(now)
        places, radii = self._blocked_places()
        direct = np.vstack([start, goal])
        starts, goals, direct_free = self._reachable_both(start, goal, start_clearance)
        if direct_free and not self._crosses(direct, places, radii):
            return PlanResult(direct, used_rrt=False, nodes_added=0)

        used_rrt, nodes_added = False, 0
        pair = self._node_pair(start, goal, start_clearance, starts, goals)
        if pair is None:
            nodes_added = self._join_with_rrt(start, goal, start_clearance)
            used_rrt = True
            pair = self._node_pair(start, goal, start_clearance)
            if pair is None:  # pragma: no cover - the inserted path joins both sides
                raise NoPathFound(_no_path_message(start, goal, "the RRT path did not connect"))
        node_path, path_rows = pair[0], pair[2]
        through_blocked = bool(self._blocks.edges) and any(
            _key(u, v) in self._blocks.edges for u, v in itertools.pairwise(node_path)
        )
        if through_blocked and self.detour_with_rrt:
            detour = self._detour(start, goal, places, now)
            if detour is not None:
                return detour
        index = self._get_index()
        points = np.vstack([start, index.xy[path_rows], goal])
        rows = np.concatenate([[-1], path_rows, [-1]])
        keep = _distinct(points)
        points, rows = points[keep], rows[keep]
        if index.sight is None or index.sight.owner is not collision:
            index.sight = SightMemory(len(index.ids), owner=collision)
        path = shortcut_path(
            collision, points, start_clearance, places, radii, SHORTCUT_PIECE, rows, index.sight
        )
        path = tighten_path(collision, path, start_clearance, places, radii)
        result = PlanResult(path, used_rrt, nodes_added, through_blocked)
        if not through_blocked:
            self._refine(start, goal, start_clearance, result)
        return result

    def reachable_node(self, point: Array, clearance: float | None = None) -> int | None:
        """Nearest node whose straight edge to point (2,) metres is free, or None."""
        candidates = self._reachable(_point(point, "point"), clearance)
        return candidates[0][0] if candidates else None

    def components(self) -> int:
        """Number of islands in the roadmap."""
        index = self._get_index()
        return int(index.labels.max()) + 1 if len(index.labels) else 0

    def learn(self, poses: Points2, spacing: float = 0.5) -> tuple[int, int]:
        """Learn driven poses (N, 2) metres, world, into the graph; (nodes, edges) added."""
        added = learn_path(self.graph, self.collision, poses, spacing)
        self.stats.nodes_learned += added[0]
        self.invalidate()
        return added

    def consolidate(self, merge_distance: float = 0.25) -> Consolidation:
        """Merge near-duplicate nodes and drop redundant edges (see
        :func:`robocog.navigation.learning.consolidate`); the blocked places still in force
        block the edges near them again."""
        done = consolidate(self.graph, self.collision, merge_distance, self.stretch)
        self.stats.consolidations += 1
        self.stats.nodes_merged += done.nodes_merged
        self.stats.edges_pruned += done.edges_dropped
        self._blocks.edges = {}  # node ids may be gone: block again from the places
        self.invalidate()
        for centres, radius, until in self._blocks.places:
            for u, v in self._get_index().edges[self._edges_near(centres, radius)]:
                self.block_edge(int(u), int(v), until)
        return done

    def improve(self) -> bool:
        """Run one deferred refinement (an RRT search bounded by iterations); True when it
        inserted a shorter way into the graph. Call it when idle."""
        if not self._pending:
            return False
        start, goal, length, start_clearance = self._pending.pop(0)
        self.stats.rrt_calls += 1
        self.stats.refinements += 1
        path = self._rrt(self.collision, start, goal, self.refine_budget, start_clearance)
        places, radii = self._blocked_places()
        if path is None or self._crosses(path, places, radii):
            return False
        if float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum()) > 0.9 * length:
            return False
        learned = self._insert(path)
        self.stats.refinements_inserted += 1
        return learned.nodes > 0 or learned.edges > 0

    @property
    def pending_refinements(self) -> int:
        """Refinements noted by queries and not yet run by :meth:`improve`."""
        return len(self._pending)

    def prepare(self) -> bool:
        """Do a slice of idle work on the lookups of the current graph (its index, then the
        all-pairs distance table of :mod:`robocog.navigation.all_pairs`); True while more
        remains. Call it when idle, like :meth:`improve`; queries never wait for it. The
        table costs about one Dijkstra run per node, so it is only built for a graph that has
        answered ``TABLE_AFTER_QUERIES`` queries since it last changed: a robot asking once
        per goal while learning every half minute keeps planning with Dijkstra alone. The
        line-of-sight memory of the graph is made ready first (its pages faulted in)."""
        index = self._get_index()
        if index.sight is None or index.sight.owner is not self.collision:
            index.sight = SightMemory(len(index.ids), owner=self.collision)
        index.sight.touch()
        n = len(index.ids)
        if n == 0 or n > ALL_PAIRS_MAX_NODES or index.queries < TABLE_AFTER_QUERIES:
            return False  # a graph that changes between every few queries is not worth it
        if index.all_pairs is None:
            matrix = csr_matrix((index.cost, index.indices, index.indptr), shape=(n, n))
            index.all_pairs = AllPairs(matrix)
        return index.all_pairs.fill()

    @property
    def table_ready(self) -> bool:
        """Whether queries on the current graph are answered from the all-pairs table."""
        index = self._index
        return index is not None and index.all_pairs is not None and index.all_pairs.complete

    def invalidate(self) -> None:
        """Drop cached lookups; call after changing node positions of the graph directly."""
        self._index = None

    # --- blocked edges --------------------------------------------------------------------

    def block_edges_near(self, points: Points2, radius: float, until_time: float) -> int:
        """Penalise edges passing within radius (metres) of points (K, 2) until ``until_time`` s.

        Returns how many edges are now blocked by these points. The points themselves are also
        kept as blocked places, so path pruning does not cut through them.
        """
        centres = np.atleast_2d(np.asarray(points, dtype=float)).reshape(-1, 2)
        if len(centres) == 0:
            return 0
        self._blocks.places.append((centres, float(radius), float(until_time)))
        index = self._get_index()
        hit = self._edges_near(centres, radius)
        pairs = [(int(u), int(v)) for u, v in index.edges[hit]]
        for u, v in pairs:
            self.block_edge(u, v, until_time)
        count_blocked(self.graph, pairs)  # learned: this edge gets blocked
        for row, (u, v) in zip(hit, pairs, strict=True):
            data = self.graph.edges[u, v]
            index.cost[index.entries[row]] = edge_cost(
                data["length"], data.get("traversed", 0), data.get("blocked", 0)
            )
        return len(hit)

    def _edges_near(self, centres: Points2, radius: float) -> np.ndarray:
        """Index rows of the edges passing within radius (metres) of any of centres (K, 2)."""
        index = self._get_index()
        if index.edge_tree is None:
            return np.empty(0, dtype=int)
        near = index.edge_tree.query_ball_point(centres, radius + index.edge_reach)
        rows = np.unique(np.concatenate([np.asarray(r, dtype=int) for r in near]))
        if len(rows) == 0:
            return rows
        distance = point_segment_distance(centres, index.edge_segments[rows]).min(axis=0)
        return rows[distance < radius]

    def block_edge(self, u: int, v: int, until: float) -> None:
        """Penalise the edge u-v until time ``until`` seconds (the later expiry wins)."""
        key = _key(u, v)
        self._blocks.edges[key] = max(until, self._blocks.edges.get(key, -math.inf))

    def blocked_edges(self, now: float) -> list[tuple[int, int]]:
        """Edges still blocked at time ``now``."""
        return [edge for edge, until in self._blocks.edges.items() if until > now]

    def clear_blocks(self) -> None:
        """Forget every blocked edge and place."""
        self._blocks = _Blocks()

    # --- internals ------------------------------------------------------------------------

    def _get_index(self) -> _Index:
        # The node count is O(1) in networkx, the edge count O(N): only the first is watched.
        signature = self.graph.number_of_nodes()
        if self._index is not None and self._index.signature == signature:
            return self._index
        ids, xy = node_positions(self.graph)
        position = {n: (float(x), float(y)) for n, (x, y) in zip(ids, xy.tolist(), strict=True)}
        row = {n: r for r, n in enumerate(ids)}
        data = list(self.graph.edges(data=True))
        edges = np.array([(u, v) for u, v, _ in data], dtype=np.int64).reshape(-1, 2)
        cost = np.array(
            [edge_cost(d["length"], d.get("traversed", 0), d.get("blocked", 0)) for *_, d in data]
        )
        n, count = len(ids), len(data)
        u_row = np.array([row[u] for u, _, _ in data], dtype=np.int64)
        v_row = np.array([row[v] for _, v, _ in data], dtype=np.int64)
        heads = np.concatenate([u_row, v_row])
        order = np.argsort(heads, kind="stable")
        entries = np.empty(2 * count, dtype=np.int64)
        entries[order] = np.arange(2 * count)
        indptr = np.concatenate([[0], np.cumsum(np.bincount(heads, minlength=n))])
        indices = np.concatenate([v_row, u_row])[order]
        matrix = csr_matrix((np.ones(len(indices)), indices, indptr), shape=(n, n))
        _, labels = connected_components(matrix, directed=False)
        segs = np.hstack([xy[u_row], xy[v_row]]).reshape(-1, 4)
        half = 0.5 * np.linalg.norm(segs[:, 2:] - segs[:, :2], axis=1)
        self._index = _Index(
            signature=signature,
            ids=ids,
            xy=xy,
            tree=cKDTree(xy) if len(ids) else None,
            position=position,
            row=row,
            labels=labels,
            indptr=indptr,
            indices=indices,
            cost=np.concatenate([cost, cost])[order],
            entries=entries.reshape(2, count).T.copy() if count else np.empty((0, 2), np.int64),
            edge_of={_key(u, v): e for e, (u, v) in enumerate(edges.tolist())},
            edges=edges,
            edge_segments=segs,
            edge_tree=cKDTree(0.5 * (segs[:, :2] + segs[:, 2:])) if len(segs) else None,
            edge_reach=float(half.max()) if len(half) else 0.0,
        )
        return self._index

    def _rrt(
        self,
        collision: MapCollision,
        start: Array,
        goal: Array,
        budget: RRTBudget,
        start_clearance: float | None,
    ) -> Array | None:
        """One RRT-Connect search within ``budget`` (iterations bound it, so runs repeat)."""
        return rrt_connect(
            collision,
            start,
            goal,
            self.rng,
            max_iterations=budget.max_iterations,
            max_time_s=budget.max_time_s,
            step=budget.step,
            goal_bias=budget.goal_bias,
            start_clearance=start_clearance,
        )

    def _reachable(self, point: Array, clearance: float | None) -> list[tuple[int, float]]:
        """(node, distance) of reachable nodes among the nearest, nearest first."""
        index = self._get_index()
        rows, distance = self._reachable_rows(point, clearance)
        return [(index.ids[r], d) for r, d in zip(rows.tolist(), distance.tolist(), strict=True)]

    def _reachable_rows(self, point: Array, clearance: float | None) -> tuple[Array, Array]:
        """Index rows (int64) and distances (metres) of the reachable nodes among the
        nearest, nearest first; the search widens while none is reachable."""
        index = self._get_index()
        if index.tree is None:
            return np.empty(0, dtype=np.int64), np.empty(0)
        n = len(index.ids)
        k = min(self.k_nearest, n)
        while True:
            distance, rows = index.tree.query(point, k=k)
            distance, rows = np.atleast_1d(distance), np.atleast_1d(rows).astype(np.int64)
            targets = index.xy[rows]
            free = self.collision.edges_free(
                np.broadcast_to(point, targets.shape), targets, clearance
            )
            if free.any() or k == n or k >= 16 * self.k_nearest:
                return rows[free], distance[free]
            k = min(4 * k, n)

    def _reachable_both(
        self, start: Array, goal: Array, start_clearance: float | None
    ) -> tuple[tuple[Array, Array], tuple[Array, Array], bool]:
        """Reachable nodes (rows, distances) of start and goal and whether the direct motion
        is free, in one vectorised collision call (the common case); :meth:`_reachable_rows`
        widens the search for a side that has none among its k nearest."""
        index = self._get_index()
        need_start = self.collision.clearance if start_clearance is None else start_clearance
        if index.tree is None:
            free = self.collision.edges_free(start[None], goal[None], need_start)[0]
            none = (np.empty(0, dtype=np.int64), np.empty(0))
            return none, none, bool(free)
        k = min(self.k_nearest, len(index.ids))
        ends = np.vstack([start, goal])
        distance, rows = index.tree.query(ends, k=k)
        distance, rows = distance.reshape(2, -1), rows.reshape(2, -1).astype(np.int64)
        a = np.repeat(ends, [k + 1, k], axis=0)  # start (to the goal, to its k), goal (to its k)
        b = np.vstack([goal, index.xy[rows.ravel()]])
        if start_clearance is None:
            free = self.collision.edges_free(a, b)
        else:
            free = self.collision.edges_free(
                a, b, np.repeat([need_start, self.collision.clearance], [k + 1, k])
            )
        sides = []
        for side, point, clearance in ((0, start, start_clearance), (1, goal, None)):
            ok = free[1 + side * k : 1 + (side + 1) * k]
            if ok.any():
                sides.append((rows[side][ok], distance[side][ok]))
            else:
                sides.append(self._reachable_rows(point, clearance))
        return sides[0], sides[1], bool(free[0])

    def _node_pair(
        self,
        start: Array,
        goal: Array,
        start_clearance: float | None,
        starts: tuple[Array, Array] | None = None,
        goals: tuple[Array, Array] | None = None,
    ) -> tuple[list[int], tuple[int, int], Array] | None:
        """The node path (ids), its (start node, goal node) and its index rows (int64), or
        None when no reachable start node and goal node share a component.

        starts, goals: the reachable nodes' (rows, distances) of each end (searched here
        when not given). One Dijkstra run on the CSR adjacency from a virtual source linked
        to each reachable start node at its straight distance; the goal node minimises the
        graph distance plus its straight distance to the goal. Blocked edges cost
        ``blocked_penalty`` more.
        """
        if starts is None or goals is None:
            starts = self._reachable_rows(start, start_clearance)
            goals = self._reachable_rows(goal, None)
        start_rows, start_d = starts
        goal_rows, goal_d = goals
        if not len(start_rows) or not len(goal_rows):
            return None
        index = self._get_index()
        index.queries += 1
        labels = index.labels
        shared = (labels[start_rows][:, None] == labels[goal_rows][None, :]).any(axis=1)
        if not shared.any():
            return None
        start_rows, start_d = start_rows[shared], start_d[shared]
        n = len(index.ids)
        table = index.all_pairs
        if table is not None and table.complete and not self._blocks.edges:
            first, last, total = table.best(start_rows, start_d, goal_rows, goal_d)
            if not np.isfinite(total):
                return None
            found = table.path(first, last)
            path = [index.ids[r] for r in found]
            return path, (path[0], path[-1]), np.array(found, dtype=np.int64)
        cost = index.cost
        if self._blocks.edges:
            cost = cost.copy()
            for key in self._blocks.edges:
                edge = index.edge_of.get(key)
                if edge is not None:
                    cost[index.entries[edge]] += self.blocked_penalty
        # Row n is the virtual source; scipy drops explicit zeros, so a start node on the
        # start itself is linked at a tiny positive distance.
        indptr = np.concatenate([index.indptr, [index.indptr[-1] + len(start_rows)]])
        matrix = csr_matrix(
            (
                np.concatenate([cost, np.maximum(start_d, 1e-9)]),
                np.concatenate([index.indices, start_rows]),
                indptr,
            ),
            shape=(n + 1, n + 1),
        )
        # Most answers lie within a modest detour: search that disc first, then everything.
        limit = 2.0 * float(np.linalg.norm(goal - start)) + 2.0
        for bound in (limit, np.inf):
            distance, predecessor = dijkstra(
                matrix, directed=True, indices=n, return_predecessors=True, limit=bound
            )
            total = distance[goal_rows] + goal_d
            best = int(np.argmin(total))
            if total[best] <= bound:
                break
        if not np.isfinite(total[best]):
            return None
        rows = [int(goal_rows[best])]
        while True:
            parent = int(predecessor[rows[-1]])
            if parent == n or parent < 0:
                break
            rows.append(parent)
        rows.reverse()
        path = [index.ids[r] for r in rows]
        return path, (path[0], path[-1]), np.array(rows, dtype=np.int64)

    def _join_with_rrt(self, start: Array, goal: Array, start_clearance: float | None) -> int:
        """Run RRT-Connect from the start side to the goal side and insert the path."""
        index = self._get_index()
        starts = self._reachable(start, start_clearance)
        goals = self._reachable(goal, None)
        origin = np.array(index.position[starts[0][0]]) if starts else start
        target = np.array(index.position[goals[0][0]]) if goals else goal
        budget = self.rrt_budget
        self.stats.rrt_calls += 1
        clearance = None if starts else start_clearance
        path = self._rrt(self.collision, origin, target, budget, clearance)
        if path is None:
            self.stats.rrt_failures += 1
            raise NoPathFound(
                _no_path_message(
                    start,
                    goal,
                    f"RRT-Connect found none within {budget.max_iterations} iterations "
                    f"between ({origin[0]:.2f}, {origin[1]:.2f}) and "
                    f"({target[0]:.2f}, {target[1]:.2f})",
                )
            )
        return int(self._insert(path).nodes)

    def _detour(
        self, start: Array, goal: Array, places: Points2, now: float
    ) -> PlanResult | None:
        """RRT-Connect around the blocked places, when every roadmap path crosses them.

        The roadmap may simply not know the other way (no PRM edge through a second door):
        the blocked places become point obstacles (they are laser returns of something the
        map lacks) and RRT searches the map with them. A path found is inserted into the
        graph (it is free in the map, so it is valid roadmap knowledge) and returned. After a
        failed search (there may be no other way: a person in the only door) none is tried
        for ``detour_retry_s`` seconds, nor for the same blocked places.
        """
        signature = tuple((len(c), r, until) for c, r, until in self._blocks.places)
        if signature == self._failed_detour or now < self._detour_after:
            return None
        collision = self.collision
        obstacles = MapCollision(
            np.vstack([collision.segments, np.hstack([places, places])]),
            collision.robot_radius,
            collision.margin,
            collision.free_region,
        )
        # The robot may stand closer to the obstacle than the planning radius; let it leave.
        room = float(obstacles.distance(start)[0])
        first = min(collision.robot_radius, 0.95 * room)
        if first < 0.5 * collision.robot_radius:
            self._failed_detour = signature
            return None
        budget = self.detour_budget
        self.stats.rrt_calls += 1
        self.stats.detours += 1
        path = self._rrt(obstacles, start, goal, budget, first)
        if path is None:
            self.stats.rrt_failures += 1
            self._failed_detour = signature
            self._detour_after = now + self.detour_retry_s
            return None
        learned = self._insert(path)
        return PlanResult(path, used_rrt=True, nodes_added=learned.nodes, through_blocked=False)

    def _refine(
        self, start: Array, goal: Array, start_clearance: float | None, result: PlanResult
    ) -> None:
        """Note an RRT-Connect search from start to goal when the roadmap's way is a detour.

        A roadmap can be connected and still miss a door (no sampled edge passed its neck),
        so its path goes round through another one. When the roadmap path is longer than
        ``refine_ratio`` x the straight distance + ``refine_slack`` metres the pair is queued
        for :meth:`improve` (at most ``REFINE_PENDING`` wait), once per start and goal cell.
        """
        if self.refine_ratio is None or len(self._pending) >= REFINE_PENDING:
            return
        direct = float(np.linalg.norm(goal - start))
        if result.length <= self.refine_ratio * direct + self.refine_slack:
            return
        cells = (*np.floor(start / REFINE_CELL_M).astype(int), *np.floor(goal / REFINE_CELL_M))
        key = tuple(int(c) for c in cells)
        if key in self._refined:
            return
        self._refined[key] = None  # type: ignore[index]
        if len(self._refined) > REFINE_MEMORY:
            del self._refined[next(iter(self._refined))]
        self._pending.append((start.copy(), goal.copy(), result.length, start_clearance))

    def _insert(self, path: Points2) -> Any:
        """Insert an RRT path (its own vertices kept, no node reuse) by the sparse rule."""
        learned = insert_path(
            self.graph,
            self.collision,
            path,
            spacing=self.insert_spacing,
            reuse_distance=0.0,
            thin=False,
            stretch=self.stretch,
        )
        self.invalidate()
        self.stats.nodes_added += learned.nodes
        return learned

    def _blocked_places(self) -> tuple[Points2, Array]:
        places = self._blocks.places
        if not places:
            return np.empty((0, 2)), np.empty(0)
        centres = np.vstack([c for c, _, _ in places])
        radii = np.concatenate([np.full(len(c), r) for c, r, _ in places])
        return centres, radii

    @staticmethod
    def _crosses(path: Points2, places: Points2, radii: Array) -> bool:
        if len(places) == 0:
            return False
        hops = np.hstack([path[:-1], path[1:]])
        return bool((point_segment_distance(places, hops) < radii[:, None]).any())


def _point(value: Array, name: str) -> Array:
    point = np.asarray(value, dtype=float).reshape(-1)
    if point.shape[0] < 2 or not np.all(np.isfinite(point[:2])):
        raise ValueError(f"{name} must be a finite (x, y) in metres, got {value!r}")
    return point[:2].copy()


def _distinct(points: Points2) -> np.ndarray:
    """(N,) bools: each vertex of points (N, 2) that does not repeat the one before."""
    return np.concatenate([[True], np.linalg.norm(np.diff(points, axis=0), axis=1) > 1e-9])


def _drop_repeats(points: Points2) -> Points2:
    return points[_distinct(points)]


def _no_path_message(start: Array, goal: Array, why: str) -> str:
    return (
        f"no path from ({start[0]:.3f}, {start[1]:.3f}) to ({goal[0]:.3f}, {goal[1]:.3f}) m: {why}"
    )

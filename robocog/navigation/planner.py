"""Base path planner over the roadmap G_B, with RRT-Connect for islands (paper 2.3, 2.5).

A query is the paper's recipe: the nearest graph node to the start, the nearest to the goal,
a path through the graph. "Nearest" means nearest *reachable*: among the k nearest nodes
(cKDTree) those whose straight edge to the point is free, preferring a pair of start and goal
nodes in one component, so a wall between the point and its nearest node does not matter.
When no such pair exists the roadmap has an island between them: RRT-Connect searches from
the start side to the goal side, and its path is inserted into the graph as nodes and edges,
joining the islands for good. The node path is found by A* (Euclidean heuristic) and pruned by
line of sight, which takes it close to the true shortest path.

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
missed: a small RRT search looks for a shorter way and inserts it (``refine_ratio``).

Pure and synchronous; the graph is mutated in place (RRT insertion, learning), which is the
point. Lookup structures (KD-tree, components) are cached and rebuilt when the node count
changes; call :meth:`GraphPlanner.invalidate` after adding or removing edges directly
(:meth:`GraphPlanner.learn` does it).

Long: one planner class (graph search, RRT joins and detours, blocked edges,
learning) whose parts share the roadmap index; the RRT itself is ``rrt.py``.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field

import networkx as nx
import numpy as np
from scipy.spatial import cKDTree

from robocog.navigation.freespace import (
    MapCollision,
    count_components,
    insert_path,
    learn_path,
    node_positions,
    shortcut_path,
)
from robocog.geometry import Array, Points2, point_segment_distance
from robocog.navigation.rrt import RRTBudget, rrt_connect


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


@dataclass
class _Index:
    """Lookup structures over the graph, valid while its node count holds."""

    signature: int
    ids: list[int]
    xy: Points2
    tree: cKDTree | None
    position: dict[int, tuple[float, float]]
    component: dict[int, int]
    edges: np.ndarray  # (E, 2) node ids
    edge_segments: Points2  # (E, 4) metres
    edge_tree: cKDTree | None  # over edge midpoints
    edge_reach: float  # half the longest edge, metres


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
    refine_ratio x the straight distance + refine_slack metres, try RRT for a shorter way
    (None: never); see :meth:`_refine`.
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
        self.refine_budget = refine_budget or RRTBudget(max_iterations=1500, max_time_s=0.25)
        self._refined: set[tuple[int, int]] = set()
        self._index: _Index | None = None
        self._blocks = _Blocks()
        self.detour_budget = detour_budget or RRTBudget(max_iterations=2000, max_time_s=0.5)
        self.detour_retry_s = detour_retry_s
        self._failed_detour: tuple[tuple[int, float, float], ...] | None = None
        self._detour_after = -math.inf

    # --- queries --------------------------------------------------------------------------

    def plan(self, start: Array, goal: Array, now: float = 0.0) -> PlanResult:
        """Path from start (2,) to goal (2,), metres, world, at time ``now`` seconds.

        Raises StartOccupied, GoalOutsideMap, GoalOccupied or NoPathFound.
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
        if not collision.points_free(start, radius)[0]:
            raise StartOccupied(
                f"start ({start[0]:.3f}, {start[1]:.3f}) m is outside the map or within the "
                f"robot radius {radius:.2f} m of a wall"
            )
        if not collision.inside(goal)[0]:
            b = collision.bounds
            raise GoalOutsideMap(
                f"goal ({goal[0]:.3f}, {goal[1]:.3f}) m is outside the map "
                f"[{b[0]:.2f}, {b[2]:.2f}] x [{b[1]:.2f}, {b[3]:.2f}] m"
            )
        if not collision.points_free(goal)[0]:
            raise GoalOccupied(
                f"goal ({goal[0]:.3f}, {goal[1]:.3f}) m is within {collision.clearance:.2f} m "
                f"of a wall"
            )
        # A robot that drifted into the margin may leave it: only hops from the start use the
        # bare radius, and only when the start is not free with the full clearance.
        start_clearance = None if collision.points_free(start)[0] else radius
        self._blocks.expire(now)
        places, radii = self._blocked_places()
        direct = np.vstack([start, goal])
        if collision.edges_free(start, goal, start_clearance)[0] and not self._crosses(
            direct, places, radii
        ):
            return PlanResult(direct, used_rrt=False, nodes_added=0)

        used_rrt, nodes_added = False, 0
        pair = self._node_pair(start, goal, start_clearance)
        if pair is None:
            nodes_added = self._join_with_rrt(start, goal, start_clearance)
            used_rrt = True
            pair = self._node_pair(start, goal, start_clearance)
            if pair is None:  # pragma: no cover - the inserted path joins both sides
                raise NoPathFound(_no_path_message(start, goal, "the RRT path did not connect"))
        try:
            node_path = self._astar(*pair)
        except nx.NetworkXNoPath:  # the graph lost edges behind the cache's back
            self.invalidate()
            pair = self._node_pair(start, goal, start_clearance)
            if pair is None:
                raise NoPathFound(_no_path_message(start, goal, "the roadmap changed")) from None
            node_path = self._astar(*pair)
        through_blocked = any(
            _key(u, v) in self._blocks.edges for u, v in itertools.pairwise(node_path)
        )
        if through_blocked and self.detour_with_rrt:
            detour = self._detour(start, goal, places, now)
            if detour is not None:
                return detour
        index = self._get_index()
        points = np.vstack([start, [index.position[n] for n in node_path], goal])
        points = _drop_repeats(points)
        path = shortcut_path(collision, points, start_clearance, places, radii)
        result = PlanResult(path, used_rrt, nodes_added, through_blocked)
        if not through_blocked:
            better = self._refine(start, goal, start_clearance, result, pair, places, radii)
            if better is not None:
                return better
        return result

    def reachable_node(self, point: Array, clearance: float | None = None) -> int | None:
        """Nearest node whose straight edge to point (2,) metres is free, or None."""
        candidates = self._reachable(_point(point, "point"), clearance)
        return candidates[0][0] if candidates else None

    def components(self) -> int:
        """Number of islands in the roadmap."""
        return count_components(self.graph)

    def learn(self, poses: Points2, spacing: float = 0.5) -> tuple[int, int]:
        """Learn driven poses (N, 2) metres, world, into the graph; (nodes, edges) added."""
        added = learn_path(self.graph, self.collision, poses, spacing)
        self.stats.nodes_learned += added[0]
        self.invalidate()
        return added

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
        if index.edge_tree is None:
            return 0
        near = index.edge_tree.query_ball_point(centres, radius + index.edge_reach)
        rows = np.unique(np.concatenate([np.asarray(r, dtype=int) for r in near]))
        if len(rows) == 0:
            return 0
        distance = point_segment_distance(centres, index.edge_segments[rows]).min(axis=0)
        hit = rows[distance < radius]
        for u, v in index.edges[hit]:
            self.block_edge(int(u), int(v), until_time)
        return len(hit)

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
        position = {n: (float(x), float(y)) for n, (x, y) in zip(ids, xy, strict=True)}
        component: dict[int, int] = {}
        for label, nodes in enumerate(nx.connected_components(self.graph)):
            component.update(dict.fromkeys(nodes, label))
        edges = np.array(list(self.graph.edges), dtype=np.int64).reshape(-1, 2)
        segs = np.array(
            [(*position[u], *position[v]) for u, v in edges.tolist()], dtype=float
        ).reshape(-1, 4)
        half = 0.5 * np.linalg.norm(segs[:, 2:] - segs[:, :2], axis=1)
        self._index = _Index(
            signature=signature,
            ids=ids,
            xy=xy,
            tree=cKDTree(xy) if len(ids) else None,
            position=position,
            component=component,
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
        if index.tree is None:
            return []
        n = len(index.ids)
        k = min(self.k_nearest, n)
        while True:
            distance, rows = index.tree.query(point, k=k)
            distance, rows = np.atleast_1d(distance), np.atleast_1d(rows)
            targets = index.xy[rows]
            free = self.collision.edges_free(
                np.broadcast_to(point, targets.shape), targets, clearance
            )
            if free.any() or k == n or k >= 16 * self.k_nearest:
                return [
                    (index.ids[r], float(d))
                    for r, d in zip(rows[free], distance[free], strict=True)
                ]
            k = min(4 * k, n)

    def _node_pair(
        self, start: Array, goal: Array, start_clearance: float | None
    ) -> tuple[int, int] | None:
        """Reachable start and goal nodes in one component, least total distance, or None."""
        starts = self._reachable(start, start_clearance)
        goals = self._reachable(goal, None)
        if not starts or not goals:
            return None
        component = self._get_index().component
        best: tuple[float, int, int] | None = None
        for s, ds in starts:
            for g, dg in goals:
                if component[s] == component[g] and (best is None or ds + dg < best[0]):
                    best = (ds + dg, s, g)
        return None if best is None else (best[1], best[2])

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
        learned = insert_path(
            self.graph,
            self.collision,
            path,
            spacing=self.insert_spacing,
            reuse_distance=0.0,
            thin=False,
        )
        self.invalidate()
        self.stats.nodes_added += learned.nodes
        return learned.nodes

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
        )
        # The robot may stand closer to the obstacle than the planning radius; let it leave.
        room = float(point_segment_distance(start, obstacles.segments).min())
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
        learned = insert_path(
            self.graph, collision, path, spacing=self.insert_spacing, reuse_distance=0.0,
            thin=False,
        )
        self.invalidate()
        self.stats.nodes_added += learned.nodes
        return PlanResult(path, used_rrt=True, nodes_added=learned.nodes, through_blocked=False)

    def _refine(
        self,
        start: Array,
        goal: Array,
        start_clearance: float | None,
        result: PlanResult,
        pair: tuple[int, int],
        places: Points2,
        radii: Array,
    ) -> PlanResult | None:
        """RRT-Connect straight from start to goal when the roadmap's way is a long detour.

        A roadmap can be connected and still miss a door (no sampled edge passed its neck),
        so its path goes round through another one. When the roadmap path is longer than
        ``refine_ratio`` x the straight distance + ``refine_slack`` metres, a small RRT search
        runs; a path at least 10 % shorter is inserted into the graph (so the door is known
        from now on) and returned. Each pair of roadmap nodes is tried once.
        """
        if self.refine_ratio is None or pair in self._refined:
            return None
        direct = float(np.linalg.norm(goal - start))
        if result.length <= self.refine_ratio * direct + self.refine_slack:
            return None
        self._refined.add(pair)
        budget = self.refine_budget
        self.stats.rrt_calls += 1
        self.stats.refinements += 1
        path = self._rrt(self.collision, start, goal, budget, start_clearance)
        if path is None or self._crosses(path, places, radii):
            return None
        length = float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum())
        if length > 0.9 * result.length:
            return None
        learned = insert_path(
            self.graph, self.collision, path, spacing=self.insert_spacing, reuse_distance=0.0,
            thin=False,
        )
        self.invalidate()
        self.stats.nodes_added += learned.nodes
        return PlanResult(path, True, result.nodes_added + learned.nodes, False)

    def _astar(self, source: int, target: int) -> list[int]:
        position = self._get_index().position

        def heuristic(u: int, v: int) -> float:
            a, b = position[u], position[v]
            return math.hypot(a[0] - b[0], a[1] - b[1])

        blocked = self._blocks.edges
        penalty = self.blocked_penalty
        if blocked:

            def weight(u: int, v: int, data: dict[str, float]) -> float:
                extra = penalty if _key(u, v) in blocked else 0.0
                return data["length"] + extra

            return list(nx.astar_path(self.graph, source, target, heuristic, weight))
        return list(nx.astar_path(self.graph, source, target, heuristic, "length"))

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


def _drop_repeats(points: Points2) -> Points2:
    keep = np.concatenate([[True], np.linalg.norm(np.diff(points, axis=0), axis=1) > 1e-9])
    return points[keep]


def _no_path_message(start: Array, goal: Array, why: str) -> str:
    return (
        f"no path from ({start[0]:.3f}, {start[1]:.3f}) to ({goal[0]:.3f}, {goal[1]:.3f}) m: {why}"
    )

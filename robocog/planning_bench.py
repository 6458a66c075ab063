"""Planning benchmark on a segment map: PRM reuse against RRT-Connect from scratch.

Used by ``python -m robocog bench planning`` (on a scenario's map, the apartment by default)
and by ``benchmarks/bench_planning_synthetic.py`` (on a made-up map). It measures the roadmap
build time, the query time of :class:`robocog.navigation.planner.GraphPlanner` reusing the roadmap for
random start/goal pairs, the same pairs planned from scratch by RRT-Connect, and the path
length of each relative to a near-true shortest path. The reference is a dense grid graph
(0.1 m, every free edge up to 0.32 m, so 16 headings) searched by Dijkstra and then pruned by
line of sight, which makes it any-angle. When the optional ``ompl`` package is importable,
OMPL's PRM (reusing its roadmap) and RRT-Connect run on the same map, pairs and collision
checker (:mod:`robocog.ompl_peers`) and are printed alongside, with ratios to our roadmap.

Our planner defers its RRT refinement of long detours (:meth:`GraphPlanner.improve`); the
benchmark runs pending refinements between queries, untimed, and reports how many ran and
their total time, so the query columns are what a caller waits for. The verdict line checks
the targets of issue 14: roadmap p50 <= 1 ms, p99 <= 5 ms, mean length / shortest <= 1.02.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import networkx as nx
import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import connected_components, dijkstra
from scipy.spatial import cKDTree

from robocog.navigation.freespace import MapCollision, build_prm, count_components
from robocog.navigation.shortcut import shortcut_path
from robocog.ompl_peers import PeerResult, ompl_available, run_ompl_peers
from robocog.geometry import Array, Points2
from robocog.navigation.planner import GraphPlanner, PlanningError
from robocog.navigation.rrt import RRTBudget, rrt_connect


def reference_lengths(
    collision: MapCollision, starts: Points2, goals: Points2, spacing: float = 0.1
) -> Array:
    """Near-true shortest path lengths (metres; inf if none): dense grid, Dijkstra, pruning."""
    b = collision.bounds
    xs = np.arange(b[0] + spacing / 2, b[2], spacing)
    ys = np.arange(b[1] + spacing / 2, b[3], spacing)
    grid = np.stack(np.meshgrid(xs, ys), axis=-1).reshape(-1, 2)
    grid = grid[collision.points_free(grid)]
    points = np.vstack([grid, starts, goals])
    pairs = cKDTree(points).query_pairs(3.2 * spacing, output_type="ndarray")
    pairs = pairs[collision.edges_free(points[pairs[:, 0]], points[pairs[:, 1]])]
    weights = np.linalg.norm(points[pairs[:, 0]] - points[pairs[:, 1]], axis=1)
    n = len(points)
    matrix = csr_matrix((weights, (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    start_rows = len(grid) + np.arange(len(starts))
    goal_rows = len(grid) + len(starts) + np.arange(len(goals))
    _, predecessors = dijkstra(matrix, directed=False, indices=start_rows, return_predecessors=True)
    lengths = np.full(len(starts), np.inf)
    for i, (row, goal_row) in enumerate(zip(start_rows, goal_rows, strict=True)):
        if predecessors[i, goal_row] < 0:
            continue
        order: list[int] = [int(goal_row)]
        while order[-1] != row:
            order.append(int(predecessors[i, order[-1]]))
        path = shortcut_path(collision, points[order[::-1]], max_points=400)
        lengths[i] = np.linalg.norm(np.diff(path, axis=0), axis=1).sum()
    return lengths


def main_region_points(collision: MapCollision, count: int, rng: np.random.Generator) -> Points2:
    """Free points (count, 2) in the map's largest free region (not inside furniture outlines)."""
    samples = collision.sample_free(20 * count, rng)
    pairs = cKDTree(samples).query_pairs(0.4, output_type="ndarray")
    pairs = pairs[collision.edges_free(samples[pairs[:, 0]], samples[pairs[:, 1]])]
    n = len(samples)
    graph = csr_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    _, labels = connected_components(graph, directed=False)
    main = labels == np.bincount(labels).argmax()
    return samples[main][:count]


@dataclass
class PlanningBenchmark:
    """Numbers of one benchmark run; times in seconds, ratios = length / shortest."""

    nodes: int
    edges: int
    components_built: int
    components_after: int
    build_s: float
    reference_s: float
    warmup_rrt_joins: int
    query_s: list[float] = field(default_factory=list)
    query_ratio: list[float] = field(default_factory=list)
    query_failures: int = 0
    query_used_rrt: int = 0
    rrt_s: list[float] = field(default_factory=list)
    rrt_ratio: list[float] = field(default_factory=list)
    rrt_failures: int = 0
    refinements: int = 0
    refinements_inserted: int = 0
    refine_s: float = 0.0
    query_cpu_s: list[float] = field(default_factory=list)
    """The roadmap queries' CPU seconds (this thread's): their own cost on a shared machine."""
    prepare_s: float = 0.0
    """Idle time spent rebuilding lookups (index, all-pairs table) between timed queries."""
    table_s: float = 0.0
    """The first all-pairs table of the built roadmap, before the timed queries."""
    peers: list[PeerResult] = field(default_factory=list)

    def table(self) -> list[str]:
        """The side-by-side table, one string per line."""

        def ms(values: list[float], q: float) -> str:
            return f"{np.percentile(np.asarray(values) * 1e3, q):9.2f}" if values else "      n/a"

        def ratio(values: list[float], what: str) -> str:
            if not values:
                return "      n/a"
            array = np.asarray(values)
            value = {"mean": array.mean(), "p95": np.percentile(array, 95), "max": array.max()}
            return f"{value[what]:9.3f}"

        columns = [
            ("roadmap", self.query_s, self.query_ratio, self.query_failures),
            ("RRT", self.rrt_s, self.rrt_ratio, self.rrt_failures),
            *((p.name.replace("RRTConnect", "RRTC"), p.times, p.ratios, p.failures)
              for p in self.peers),
        ]
        head = "".join(f" {name:>9s}" for name, *_ in columns)
        rows = [f"{'':28s}{head}"]
        for label, q in (("query p50, ms", 50), ("query p99, ms", 99)):
            rows.append(f"{label:28s}" + "".join(f" {ms(t, q)}" for _, t, _, _ in columns))
        for what in ("mean", "p95", "max"):
            rows.append(
                f"{'length / shortest, ' + what:28s}"
                + "".join(f" {ratio(r, what)}" for _, _, r, _ in columns)
            )
        rows.append(f"{'failed queries':28s}" + "".join(f" {f:9d}" for *_, f in columns))
        if self.query_cpu_s:
            rows.append(f"{'roadmap query CPU p50 / p99':28s} {ms(self.query_cpu_s, 50)} "
                        f"{ms(self.query_cpu_s, 99)} ms")
        if self.peers and self.query_s:
            ours50 = np.percentile(self.query_s, 50)
            ours99 = np.percentile(self.query_s, 99)
            for peer in self.peers:
                if peer.times:
                    rows.append(
                        f"{peer.name} / roadmap: p50 x{np.percentile(peer.times, 50) / ours50:.1f},"
                        f" p99 x{np.percentile(peer.times, 99) / ours99:.1f}"
                        + (f", length x{np.mean(peer.ratios) / np.mean(self.query_ratio):.3f}"
                           if peer.ratios and self.query_ratio else "")
                    )
        return rows

    def verdict(self) -> str:
        ms = np.asarray(self.query_s) * 1e3
        p50 = float(np.percentile(ms, 50)) if self.query_s else np.inf
        p99 = float(np.percentile(ms, 99)) if self.query_s else np.inf
        mean = float(np.mean(self.query_ratio)) if self.query_ratio else np.inf
        ok = p50 <= 1.0 and p99 <= 5.0 and mean <= 1.02
        return (
            f"targets (roadmap query p50 <= 1 ms: {p50:.2f} ms; p99 <= 5 ms: {p99:.2f} ms; "
            f"mean length <= 1.02x: {mean:.3f}x): {'PASS' if ok else 'MISS'}"
        )


def run_planning_benchmark(
    collision: MapCollision,
    nodes: int = 2000,
    pairs: int = 100,
    seed: int = 0,
    rrt_budget: RRTBudget | None = None,
    graph: nx.Graph | None = None,
    peers: bool = True,
) -> PlanningBenchmark:
    """Build a PRM of ``nodes`` on the map (or take ``graph``, e.g. a soaked one), then time
    ``pairs`` random queries on it, from scratch by RRT-Connect, and by OMPL when ``peers``
    and importable."""
    rng = np.random.default_rng(seed)
    began = time.perf_counter()
    if graph is None:
        graph = build_prm(collision, nodes, rng, k_neighbors=10)
    build_s = time.perf_counter() - began
    built_components = count_components(graph)

    points = main_region_points(collision, 2 * pairs, np.random.default_rng(seed + 1))
    starts, goals = points[0::2], points[1::2]
    began = time.perf_counter()
    shortest = reference_lengths(collision, starts, goals)
    reference_s = time.perf_counter() - began

    budget = rrt_budget or RRTBudget(max_iterations=5000)
    planner = GraphPlanner(graph, collision, np.random.default_rng(seed + 2), budget)
    # Warm-up: the first queries may join islands with RRT; steady state is what is timed.
    for start, goal in zip(starts[:10], goals[:10], strict=True):
        try:
            planner.plan(start, goal)
        except PlanningError:
            pass
        while planner.improve() or planner.pending_refinements:
            pass
    began = time.perf_counter()
    while planner.prepare():
        pass
    table_s = time.perf_counter() - began
    refinements_before = planner.stats.refinements
    inserted_before = planner.stats.refinements_inserted
    result = PlanningBenchmark(
        nodes=graph.number_of_nodes(),
        edges=graph.number_of_edges(),
        components_built=built_components,
        components_after=0,
        build_s=build_s,
        reference_s=reference_s,
        warmup_rrt_joins=planner.stats.rrt_calls,
        table_s=table_s,
    )
    for start, goal, best in zip(starts, goals, shortest, strict=True):
        began, thread = time.perf_counter(), time.thread_time()
        try:
            plan = planner.plan(start, goal)
        except PlanningError:
            result.query_failures += 1
            continue
        result.query_s.append(time.perf_counter() - began)
        result.query_cpu_s.append(time.thread_time() - thread)
        result.query_used_rrt += plan.used_rrt
        if np.isfinite(best):
            result.query_ratio.append(plan.length / best)
        began = time.perf_counter()  # deferred refinements: what an idle planner does
        while planner.pending_refinements:
            planner.improve()
        result.refine_s += time.perf_counter() - began
        began = time.perf_counter()  # and the lookups of a changed graph
        while planner.prepare():
            pass
        result.prepare_s += time.perf_counter() - began
    result.components_after = planner.components()
    result.refinements = planner.stats.refinements - refinements_before
    result.refinements_inserted = planner.stats.refinements_inserted - inserted_before

    rrt_rng = np.random.default_rng(seed + 3)
    for start, goal, best in zip(starts, goals, shortest, strict=True):
        began = time.perf_counter()
        path = rrt_connect(
            collision,
            start,
            goal,
            rrt_rng,
            max_iterations=budget.max_iterations,
        )
        result.rrt_s.append(time.perf_counter() - began)
        if path is None:
            result.rrt_failures += 1
            continue
        if np.isfinite(best):
            result.rrt_ratio.append(
                float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum() / best)
            )
    if peers and ompl_available():
        result.peers = run_ompl_peers(collision, starts, goals, shortest, nodes, seed)
    return result

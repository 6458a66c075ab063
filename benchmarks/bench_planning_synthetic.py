"""Planning benchmark on a synthetic 10 x 7 m apartment: PRM reuse vs RRT-Connect from scratch.

    python benchmarks/bench_planning_synthetic.py [--nodes 2000] [--pairs 100] [--seed 0]

Prints the roadmap build time, the query time (p50 / p99) of GraphPlanner reusing the roadmap
for random start/goal pairs, the same pairs planned from scratch by RRT-Connect, and the path
length of each relative to a near-true shortest path. The reference is a dense grid graph
(0.1 m, every free edge up to 0.32 m, so 16 headings) searched by Dijkstra and then pruned by
line of sight, which makes it any-angle. Targets: query p50 <= 5 ms with 2,000 nodes, mean
path length <= 1.15 x shortest.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import connected_components, dijkstra
from scipy.spatial import cKDTree

from robocog.freespace import MapCollision, build_prm, count_components, shortcut_path
from robocog.geometry import Points2, Segments, box_segments
from robocog.planner import GraphPlanner, PlanningError
from robocog.rrt import RRTBudget, rrt_connect

ROBOT_RADIUS = 0.3
MARGIN = 0.05


def apartment() -> Segments:
    """10 x 7 m: living room (west), kitchen (south-east), two bedrooms (north-east)."""
    walls = [
        [0.0, 0.0, 10.0, 0.0],
        [10.0, 0.0, 10.0, 7.0],
        [10.0, 7.0, 0.0, 7.0],
        [0.0, 7.0, 0.0, 0.0],
        # x = 4 wall with doors at y 1.0-2.0 and 5.0-6.0
        [4.0, 0.0, 4.0, 1.0],
        [4.0, 2.0, 4.0, 5.0],
        [4.0, 6.0, 4.0, 7.0],
        # y = 3.5 wall east of x = 4 with a door at x 6.0-7.0
        [4.0, 3.5, 6.0, 3.5],
        [7.0, 3.5, 10.0, 3.5],
        # x = 7.5 wall between the bedrooms, door at y 5.0-5.9 (narrow)
        [7.5, 3.5, 7.5, 5.0],
        [7.5, 5.9, 7.5, 7.0],
    ]
    furniture = [
        box_segments(np.array([2.0, 3.5]), np.array([1.2, 0.8]), 0.3),  # table
        box_segments(np.array([1.0, 6.3]), np.array([1.6, 0.6]), 0.0),  # sofa
        box_segments(np.array([8.5, 1.2]), np.array([1.0, 1.0]), 0.0),  # kitchen island
        box_segments(np.array([5.3, 6.0]), np.array([1.4, 0.9]), 0.0),  # bed
        box_segments(np.array([9.0, 6.0]), np.array([1.2, 1.0]), 0.0),  # bed
    ]
    return np.vstack([np.array(walls), *furniture])


def reference_lengths(
    collision: MapCollision, starts: Points2, goals: Points2, spacing: float = 0.1
) -> np.ndarray:
    """Near-true shortest path lengths: dense grid graph, Dijkstra, line-of-sight pruning."""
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
    """Free points in the apartment's main free region (not inside furniture outlines)."""
    samples = collision.sample_free(20 * count, rng)
    pairs = cKDTree(samples).query_pairs(0.4, output_type="ndarray")
    pairs = pairs[collision.edges_free(samples[pairs[:, 0]], samples[pairs[:, 1]])]
    n = len(samples)
    graph = csr_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    _, labels = connected_components(graph, directed=False)
    main = labels == np.bincount(labels).argmax()
    return samples[main][:count]


def percentiles(values: list[float]) -> str:
    ms = np.array(values) * 1e3
    return f"p50 {np.percentile(ms, 50):7.2f} ms   p99 {np.percentile(ms, 99):7.2f} ms"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--nodes", type=int, default=2000)
    parser.add_argument("--pairs", type=int, default=100)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    collision = MapCollision(apartment(), ROBOT_RADIUS, MARGIN)
    rng = np.random.default_rng(args.seed)
    print(f"map: {len(collision.segments)} segments, bounds {collision.bounds.tolist()} m")

    began = time.perf_counter()
    graph = build_prm(collision, args.nodes, rng, k_neighbors=10)
    build_s = time.perf_counter() - began
    print(
        f"roadmap build: {args.nodes} nodes, {graph.number_of_edges()} edges, "
        f"{count_components(graph)} components, {build_s * 1e3:.0f} ms"
    )

    points = main_region_points(collision, 2 * args.pairs, np.random.default_rng(args.seed + 1))
    starts, goals = points[0::2], points[1::2]
    began = time.perf_counter()
    shortest = reference_lengths(collision, starts, goals)
    print(f"reference shortest paths: {time.perf_counter() - began:.1f} s (dense grid + pruning)")

    planner = GraphPlanner(graph, collision, np.random.default_rng(args.seed + 2), RRTBudget())
    # Warm-up: the first queries may join islands with RRT; steady state is what we time.
    for start, goal in zip(starts[:10], goals[:10], strict=True):
        try:
            planner.plan(start, goal)
        except PlanningError:
            pass
    rrt_warmup = planner.stats.rrt_calls
    query_times, query_ratio, used_rrt, failures = [], [], 0, 0
    for start, goal, best in zip(starts, goals, shortest, strict=True):
        began = time.perf_counter()
        try:
            result = planner.plan(start, goal)
        except PlanningError:
            failures += 1
            continue
        query_times.append(time.perf_counter() - began)
        used_rrt += result.used_rrt
        if np.isfinite(best):
            query_ratio.append(result.length / best)

    rrt_times, rrt_ratio, rrt_failures = [], [], 0
    rrt_rng = np.random.default_rng(args.seed + 3)
    for start, goal, best in zip(starts, goals, shortest, strict=True):
        began = time.perf_counter()
        path = rrt_connect(collision, start, goal, rrt_rng, max_iterations=5000, max_time_s=2.0)
        rrt_times.append(time.perf_counter() - began)
        if path is None:
            rrt_failures += 1
            continue
        if np.isfinite(best):
            rrt_ratio.append(np.linalg.norm(np.diff(path, axis=0), axis=1).sum() / best)

    print(
        f"roadmap queries ({len(query_times)} ok, {failures} failed, {used_rrt} used RRT, "
        f"{rrt_warmup} RRT joins in warm-up): {percentiles(query_times)}"
    )
    print(
        f"  path length / shortest: mean {np.mean(query_ratio):.3f}  "
        f"p95 {np.percentile(query_ratio, 95):.3f}  max {np.max(query_ratio):.3f}"
    )
    print(f"RRT-Connect from scratch ({rrt_failures} failed): {percentiles(rrt_times)}")
    print(
        f"  path length / shortest: mean {np.mean(rrt_ratio):.3f}  "
        f"p95 {np.percentile(rrt_ratio, 95):.3f}  max {np.max(rrt_ratio):.3f}"
    )
    print(f"components after the queries: {planner.components()}")
    p50 = np.percentile(np.array(query_times) * 1e3, 50)
    mean_ratio = float(np.mean(query_ratio))
    verdict = "PASS" if p50 <= 5.0 and mean_ratio <= 1.15 else "MISS"
    print(f"targets (query p50 <= 5 ms, mean length <= 1.15x): {verdict}")


if __name__ == "__main__":
    main()

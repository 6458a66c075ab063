"""Planning benchmark on a synthetic 10 x 7 m apartment: PRM reuse vs RRT-Connect from scratch.

    python benchmarks/bench_planning_synthetic.py [--nodes 2000] [--pairs 100] [--seed 0]

Prints the roadmap build time, the query time (p50 / p99) of GraphPlanner reusing the roadmap
for random start/goal pairs, the same pairs planned from scratch by RRT-Connect, and the path
length of each relative to a near-true shortest path (see :mod:`robocog.planning_bench`;
``python -m robocog bench planning`` runs the same on the apartment scenario's map).
Targets: query p50 <= 5 ms with 2,000 nodes, mean path length <= 1.15 x shortest.
"""

from __future__ import annotations

import argparse

import numpy as np

from robocog.navigation.freespace import MapCollision
from robocog.geometry import Segments, box_segments
from robocog.planning_bench import run_planning_benchmark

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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--nodes", type=int, default=2000)
    parser.add_argument("--pairs", type=int, default=100)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    collision = MapCollision(apartment(), ROBOT_RADIUS, MARGIN)
    print(f"map: {len(collision.segments)} segments, bounds {collision.bounds.tolist()} m")
    result = run_planning_benchmark(collision, args.nodes, args.pairs, args.seed)
    print(
        f"roadmap build: {result.nodes} nodes, {result.edges} edges, "
        f"{result.components_built} components, {result.build_s * 1e3:.0f} ms"
    )
    print(f"reference shortest paths: {result.reference_s:.1f} s (dense grid + pruning)")
    print(
        f"{args.pairs} pairs; {result.warmup_rrt_joins} RRT calls in warm-up, "
        f"{result.query_used_rrt} timed queries used RRT, {result.components_after} components after"
    )
    for row in result.table():
        print("  " + row)
    print(result.verdict())


if __name__ == "__main__":
    main()

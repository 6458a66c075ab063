"""RRT-Connect (Kuffner & LaValle 2000) in the base's free space, for the PRM's islands.

The paper (2.3) uses the PRM for every query and RRT only when start and goal lie in different
components of the roadmap; the path RRT finds is then inserted into the graph. So this RRT is
tuned for "find some free path between two points of a 2D segment map, reproducibly":

- Two trees grow toward each other: one tree extends one ``step`` toward a random sample (or,
  with probability ``goal_bias``, toward the other tree's root), then the other tree tries to
  connect to the new node in a straight run. The whole run is checked in one vectorised
  :meth:`MapCollision.edges_free` call and the free prefix is kept.
- The search is bounded by ``max_iterations``, which makes a run a function of the rng state
  alone. ``max_time_s`` (wall seconds) is off by default: a wall-clock cap makes the result
  depend on the machine's load, so only a real-time run may set it (the planner actor does,
  at ``--speed`` realtime; in ``--speed max`` iterations alone bound every search).
- The path is pruned by line of sight (:func:`robocog.navigation.shortcut.shortcut_path`).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from robocog.navigation.freespace import MapCollision
from robocog.navigation.shortcut import shortcut_path
from robocog.geometry import Array, Points2


@dataclass(frozen=True)
class RRTBudget:
    """How hard :func:`rrt_connect` may try. step: metres; max_time_s: wall seconds or None
    (no wall-clock cap: the run depends on the rng alone)."""

    max_iterations: int = 3000
    max_time_s: float | None = None
    step: float = 0.3
    goal_bias: float = 0.1


class _Tree:
    """Nodes (N, 2) metres in a growing array with parent indices."""

    def __init__(self, root: Array, capacity: int) -> None:
        self.points = np.empty((capacity, 2))
        self.parents = np.empty(capacity, dtype=np.int64)
        self.points[0] = root
        self.parents[0] = -1
        self.size = 1

    def nearest(self, point: Array) -> int:
        delta = self.points[: self.size] - point
        return int(np.argmin(np.einsum("ij,ij->i", delta, delta)))

    def add_chain(self, parent: int, chain: Points2) -> int:
        """Append chain points, each the child of the previous; returns the last index."""
        need = self.size + len(chain)
        if need > len(self.points):
            grow = max(need, 2 * len(self.points))
            self.points = np.resize(self.points, (grow, 2))
            self.parents = np.resize(self.parents, grow)
        index = np.arange(self.size, need)
        self.points[index] = chain
        self.parents[index] = np.concatenate([[parent], index[:-1]])
        self.size = need
        return int(index[-1])

    def branch(self, index: int) -> Points2:
        """Points from the root to ``index``."""
        order = []
        while index >= 0:
            order.append(index)
            index = int(self.parents[index])
        return self.points[order[::-1]]


def _run(origin: Array, target: Array, step: float) -> Points2:
    """Points every ``step`` metres from origin (excluded) to target (included)."""
    distance = float(np.linalg.norm(target - origin))
    count = max(int(np.ceil(distance / step)), 1)
    t = np.arange(1, count + 1)[:, None] / count
    return origin + t * (target - origin)


def _free_prefix(
    collision: MapCollision, origin: Array, chain: Points2, first_clearance: float | None
) -> int:
    """How many leading points of chain are reachable from origin by free straight hops."""
    starts = np.vstack([origin[None, :], chain[:-1]])
    free = collision.edges_free(starts, chain)
    if first_clearance is not None:
        free[0] = collision.edges_free(starts[0], chain[0], first_clearance)[0]
    blocked = np.flatnonzero(~free)
    return int(blocked[0]) if len(blocked) else len(chain)


def rrt_connect(
    collision: MapCollision,
    start: Array,
    goal: Array,
    rng: np.random.Generator,
    max_iterations: int = 3000,
    max_time_s: float | None = None,
    step: float = 0.3,
    goal_bias: float = 0.1,
    smooth: bool = True,
    start_clearance: float | None = None,
) -> Points2 | None:
    """A free path (N, 2) metres, world, from start (2,) to goal (2,), or None.

    start and goal must be free; ``start_clearance`` (metres) relaxes the check for the first
    hop from the start, like the planner does for a robot that drifted into the margin.
    Deterministic for a given rng unless a wall-clock ``max_time_s`` is given and ends it.
    """
    start = np.asarray(start, dtype=float).reshape(2)
    goal = np.asarray(goal, dtype=float).reshape(2)
    if not collision.points_free(start, start_clearance)[0] or not collision.points_free(goal)[0]:
        return None
    if collision.edges_free(start, goal, start_clearance)[0]:
        return np.vstack([start, goal])
    low, high = collision.bounds[:2], collision.bounds[2:]
    capacity = max(256, 2 * max_iterations)
    trees = [_Tree(start, capacity), _Tree(goal, capacity)]
    deadline = math.inf if max_time_s is None else time.perf_counter() + max_time_s
    path: Points2 | None = None
    for iteration in range(max_iterations):
        if iteration % 64 == 63 and deadline < math.inf and time.perf_counter() > deadline:
            break
        grow, other = trees[iteration % 2], trees[(iteration + 1) % 2]
        sample = other.points[0] if rng.random() < goal_bias else rng.uniform(low, high)
        near = grow.nearest(sample)
        origin = grow.points[near]
        delta = sample - origin
        distance = float(np.linalg.norm(delta))
        if distance < 1e-9:
            continue
        new = origin + delta * min(1.0, step / distance)
        clearance = start_clearance if (grow is trees[0] and near == 0) else None
        if not collision.edges_free(origin, new, clearance)[0]:
            continue
        new_index = grow.add_chain(near, new[None, :])
        # Connect: the other tree runs straight at the new node, keeping its free prefix.
        near_other = other.nearest(new)
        origin_other = other.points[near_other]
        chain = _run(origin_other, new, step)
        relaxed = start_clearance if (other is trees[0] and near_other == 0) else None
        kept = _free_prefix(collision, origin_other, chain, relaxed)
        if kept == 0:
            continue
        last = other.add_chain(near_other, chain[:kept])
        if kept == len(chain):
            a, b = grow.branch(new_index), other.branch(last)[:-1]
            halves = (a, b[::-1]) if grow is trees[0] else (b, a[::-1])
            path = np.vstack(halves)
            break
    if path is None:
        return None
    return shortcut_path(collision, path, start_clearance) if smooth else path

"""Elastic band (Quinlan & Khatib 1993): the planned path grounded in the laser field.

The planner's path is a belief about the world (paper 2.5); the band is that path projected
into what the laser sees now. Each update:

1. the robot becomes the first node, and nodes it has passed (behind the closest point, or
   within ``reach_distance``) are deleted, so the band shrinks as the robot drives and is empty
   at the goal (:attr:`ElasticBand.done`);
2. a few relaxation steps move the free nodes (not the robot, not the goal) by an internal
   contraction force toward their neighbours' midpoint, which keeps the band short and
   smooth, plus an external repulsion ``k_r (d0 - d)`` along the gradient of the distance to
   the nearest obstacle (laser points, world frame, and optional map segments) for nodes
   closer than the influence distance ``d0``. The repulsion's component along the band is
   removed (as in the paper by Quinlan & Khatib) so it bends the band instead of bunching
   nodes; each step is clamped to ``max_step``;
3. redundant nodes are removed where the free discs ("bubbles") of their neighbours
   overlap, so the band snaps straight where nothing is near; then nodes are inserted where a
   gap exceeds ``max_gap`` and removed where one is below ``min_gap``;
4. the band is ``blocked`` when, after relaxation, it still passes closer than the robot
   radius (plus a small margin) to an obstacle, or when it was pushed more than
   ``max_deformation`` away from the planned path (a person walking along it drags it
   along; the paper's "broken" band): the caller posts ``path_blocked`` and replans.

A person walking across the band pushes its nodes ahead of them like a snowplough: the
band stretches around them and, being elastic, never jumps back across them once they
have passed, so the robot drove after a person who had crossed its way. So the band is
*restored*: when it is ``restore_slack`` longer than the plan from the robot on, and that
plan is clear in this scan (keeps the blocked clearance plus ``restore_margin`` from every
laser point and wall), the band starts again from the plan (the paper's promise: the path
"broken" by a human passing by is restored afterwards). The same restart is made when a
band was dragged through a thin map wall.

A band that starts in collision is deformed or reported blocked; nothing here raises on the
world's geometry. Everything is numpy-vectorised (one cKDTree per update over the laser points).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from robocog.geometry import (
    Array,
    Points2,
    Segments,
    closest_on_segments,
    point_segment_distance,
    segments_intersect,
)

IntArray = NDArray[np.intp]


@dataclass(frozen=True)
class BandConfig:
    """Band parameters; distances in metres (centre of robot to obstacle), gains unitless."""

    robot_radius: float = 0.3
    influence_distance: float = 0.8
    """d0: obstacles closer than this to a node push it."""
    contraction_gain: float = 0.2
    """Metres a node at a right-angle bend moves toward its neighbours' midpoint per step
    (times sin of half the bend; at most 0.45 of the way there)."""
    repulsion_gain: float = 0.4
    """Step per metre of intrusion into d0; keep <= 0.5 for a stable relaxation."""
    iterations: int = 4
    """Relaxation steps per update."""
    max_step: float = 0.08
    """Largest move of one node in one relaxation step."""
    min_gap: float = 0.1
    max_gap: float = 0.3
    blocked_margin: float = 0.02
    max_deformation: float = 1.2
    """A node pushed further than this from the planned path breaks the band (blocked)."""
    reach_distance: float = 0.15
    """Nodes this close to the robot count as passed."""
    prune_window: float = 1.5
    """Only this much band ahead of the robot is searched for the robot's closest point."""
    goal_tolerance: float = 0.1
    """The band is done when the robot is this close to the goal."""
    restore_slack: float = 0.3
    """A band this much longer (m) than the plan from the robot on is restored to the plan
    when the plan is clear again (see :meth:`ElasticBand.update`)."""
    restore_margin: float = 0.05
    """The plan is clear when it keeps this much (m) more than the blocked clearance."""


@dataclass(frozen=True, eq=False)
class BandState:
    """The band after an update. nodes: (N, 2) metres, world, nodes[0] is the robot."""

    nodes: Points2
    blocked: bool
    min_clearance: float
    """Least distance, metres, from the band ahead of the robot (nodes[1:]) to any obstacle."""
    deformation: float
    """Largest distance, metres, of a node from the path given to set_path."""
    length: float
    done: bool = False
    blocked_reason: str | None = None
    """``"clearance"`` (an obstacle within the robot radius of the band) or ``"deformation"``
    (pushed more than max_deformation off the plan: a person dragged it away); None if free."""


class ElasticBand:
    """Keeps one band; :meth:`set_path` replaces it, :meth:`update` relaxes it. Not thread-safe."""

    def __init__(self, config: BandConfig | None = None) -> None:
        self.config = config or BandConfig()
        self._nodes: Points2 = np.empty((0, 2))
        self._original: Segments = np.empty((0, 4))
        self._path: Points2 = np.empty((0, 2))
        self._done = False
        self.reseeds = 0
        """Times the band crossed a map wall and was started again from the plan."""
        self.restores = 0
        """Times a stretched band was restored to the (clear again) plan."""

    @property
    def nodes(self) -> Points2:
        """(N, 2) metres, world; empty before set_path and after the goal is reached."""
        return self._nodes.copy()

    @property
    def done(self) -> bool:
        """True once the robot reached the goal of the current path (the band is empty)."""
        return self._done

    @property
    def goal(self) -> Array | None:
        """(2,) metres, world, the band's last node, or None when there is no band."""
        return self._nodes[-1].copy() if len(self._nodes) else None

    def set_path(self, points: Points2) -> None:
        """Start a new band along points (N, 2) metres, world, the planner's path."""
        path = np.asarray(points, dtype=float).reshape(-1, 2)
        if len(path) == 0 or not np.all(np.isfinite(path)):
            raise ValueError("set_path needs at least one finite (x, y) point")
        self._original = _polyline_segments(path)
        self._path = path.copy()
        self._nodes = _resample(path, self.config.max_gap, self.config.min_gap)
        self._done = False

    def clear(self) -> None:
        """Drop the band (no path, not done)."""
        self._nodes = np.empty((0, 2))
        self._original = np.empty((0, 4))
        self._done = False

    def update(
        self,
        robot_xy: Array,
        obstacle_points: Points2 | None = None,
        map_segments: Segments | None = None,
    ) -> BandState:
        """Advance the band to the robot at robot_xy (2,) metres, world, and relax it.

        obstacle_points: (K, 2) metres, world frame, the laser's hits this scan (empty or None
        for none). map_segments: (M, 4) metres, world, walls the laser may not see right now.
        """
        cfg = self.config
        robot = np.asarray(robot_xy, dtype=float).reshape(2)
        if len(self._nodes) == 0 or self._done:
            return BandState(np.empty((0, 2)), False, np.inf, 0.0, 0.0, self._done)
        if np.linalg.norm(self._nodes[-1] - robot) <= cfg.goal_tolerance:
            self._nodes = np.empty((0, 2))
            self._done = True
            return BandState(np.empty((0, 2)), False, np.inf, 0.0, 0.0, True)

        obstacles = _Obstacles(obstacle_points, map_segments, cfg.influence_distance)
        nodes = self._advance(robot)
        # the free nodes' neighbourhoods; a relaxation step moves one at most max_step
        obstacles.focus(nodes[1:-1], cfg.iterations * cfg.max_step + 1e-6)
        for _ in range(cfg.iterations):
            nodes = self._relax(nodes, obstacles)
        nodes = self._reduce(nodes, obstacles)
        nodes = _resample(nodes, cfg.max_gap, cfg.min_gap)
        if len(obstacles.segments) and segments_intersect(np.hstack([nodes[:-1], nodes[1:]]), obstacles.segments).any():
            # the band was dragged through a map wall (pushed around a door jamb by someone
            # walking through the door): start it again from the plan, from the robot on
            nodes = _resample(self.plan_from(robot), cfg.max_gap, cfg.min_gap)
            self.reseeds += 1
        elif len(nodes) > 2:
            rest = self.plan_from(robot)
            if _length(nodes) > _length(rest) + cfg.restore_slack and self._clear(
                rest, robot, obstacles
            ):
                # stretched around someone who has gone: back to the plan
                nodes = _resample(rest, cfg.max_gap, cfg.min_gap)
                self.restores += 1
        self._nodes = nodes

        # The band ahead of the robot: an obstacle beside the robot itself is not a blockage
        # (a wall across the band is caught by the first node, at most max_gap ahead).
        min_clearance = obstacles.clearance(nodes[1:])
        deformation = (
            float(point_segment_distance(nodes, self._original).min(axis=1).max())
            if len(self._original)
            else 0.0
        )
        reason = None
        if min_clearance < cfg.robot_radius + cfg.blocked_margin:
            reason = "clearance"
        elif deformation > cfg.max_deformation:
            reason = "deformation"
        length = _length(nodes)
        return BandState(
            nodes.copy(), reason is not None, min_clearance, deformation, length, False, reason
        )

    # --- steps ----------------------------------------------------------------------------

    def _clear(self, path: Points2, robot: Array, obstacles: _Obstacles) -> bool:
        """Whether the path (N, 2) keeps the blocked clearance plus ``restore_margin`` from
        every obstacle beyond the robot's own disc (what touches the robot now is not ahead)."""
        cfg = self.config
        samples = _densify(path, 0.04)
        samples = samples[np.linalg.norm(samples - robot, axis=1) > cfg.robot_radius]
        if len(samples) == 0:
            return True
        need = cfg.robot_radius + cfg.blocked_margin + cfg.restore_margin
        return bool(np.all(obstacles.distance(samples) >= need))

    def plan_from(self, robot: Array) -> Points2:
        """The planned path (N, 2) from the robot on: the robot, then the plan's vertices
        after the plan segment closest to it."""
        segments = _polyline_segments(self._path)
        closest = int(np.argmin(point_segment_distance(robot, segments)[0]))
        return np.vstack([robot, self._path[closest + 1 :]])

    def _advance(self, robot: Array) -> Points2:
        """Band with the robot as first node and the passed nodes removed."""
        cfg = self.config
        nodes = self._nodes
        if len(nodes) >= 2:
            hops = np.linalg.norm(np.diff(nodes, axis=0), axis=1)
            arc = np.concatenate([[0.0], np.cumsum(hops)])
            window = max(int(np.searchsorted(arc, cfg.prune_window, side="right")), 1)
            window = min(window, len(nodes) - 1)
            segs = np.hstack([nodes[:window], nodes[1 : window + 1]])
            closest = int(np.argmin(point_segment_distance(robot, segs)[0]))
            start, end = segs[closest, :2], segs[closest, 2:]
            ahead = float(np.dot(robot - start, end - start)) > 0.0
            # Past the segment's start: drop it; still before it (robot behind the band): keep.
            nodes = nodes[closest + 1 :] if ahead else nodes[closest:]
        # Nodes within reach of the robot are passed too; the goal always stays.
        near = np.linalg.norm(nodes[:-1] - robot, axis=1) <= cfg.reach_distance
        passed = int(np.argmin(near)) if not near.all() else len(near)
        nodes = nodes[passed:]
        return np.vstack([robot, nodes])

    def _relax(self, nodes: Points2, obstacles: _Obstacles) -> Points2:
        """One relaxation step; nodes[0] (robot) and nodes[-1] (goal) stay put."""
        cfg = self.config
        if len(nodes) < 3:
            return nodes
        inner = nodes[1:-1]
        to_prev, to_next = nodes[:-2] - inner, nodes[2:] - inner
        gap = 0.5 * (np.linalg.norm(to_prev, axis=1) + np.linalg.norm(to_next, axis=1))
        # Toward the neighbours' midpoint, scaled by the local gap so the pull depends on the
        # band's bend, not on how densely it is sampled (Quinlan & Khatib's tension).
        midpoint = 0.5 * (to_prev + to_next)
        # At most 0.45 of the way, and repulsion_gain <= 0.5: the explicit step then damps the
        # zig-zag mode (factor 1 - 2 pull - 2 k_r > -1 in a corridor) instead of exciting it.
        pull = np.minimum(cfg.contraction_gain / np.maximum(gap, 1e-9), 0.45)
        contraction = pull[:, None] * midpoint
        tangent = nodes[2:] - nodes[:-2]
        tangent_norm = np.linalg.norm(tangent, axis=1, keepdims=True)
        tangent = np.divide(
            tangent, tangent_norm, out=np.zeros_like(tangent), where=tangent_norm > 0
        )
        normal = np.column_stack([-tangent[:, 1], tangent[:, 0]])

        left, right = obstacles.side_distances(inner, normal)
        d0 = cfg.influence_distance
        strength = np.maximum(d0 - right, 0.0) - np.maximum(d0 - left, 0.0)
        push = cfg.repulsion_gain * strength[:, None] * normal
        step = contraction + push
        size = np.linalg.norm(step, axis=1, keepdims=True)
        step *= np.minimum(1.0, cfg.max_step / np.maximum(size, 1e-12))
        if len(obstacles.segments):
            # a node never steps through a map wall: pushed hard from one side (a person
            # next to the band), it would cross a thin wall and be pushed on from the other
            step[segments_intersect(np.hstack([inner, inner + step]), obstacles.segments).any(axis=1)] = 0.0
        out = nodes.copy()
        out[1:-1] = inner + step
        return out

    def _reduce(self, nodes: Points2, obstacles: _Obstacles) -> Points2:
        """Drop nodes whose neighbours' bubbles overlap (Quinlan & Khatib's band reduction).

        A node's bubble is the disc without obstacles around it, shrunk by the influence
        distance d0. When the kept node before i and the node after i have bubbles that
        overlap, every point of the straight hop between them is at least d0 from any
        obstacle, so the relaxed band would be straight there: i is redundant. This makes a
        band that a person pushed aside snap back once the person has gone, instead of
        relaxing slowly by contraction alone.
        """
        if len(nodes) < 3:
            return nodes
        bubble = np.maximum(obstacles.distance(nodes) - self.config.influence_distance, 0.0)
        xs, ys, rs = nodes[:, 0].tolist(), nodes[:, 1].tolist(), bubble.tolist()
        keep = [0]
        for index in range(1, len(nodes) - 1):
            last, after = keep[-1], index + 1
            hop = math.hypot(xs[after] - xs[last], ys[after] - ys[last])
            if hop > rs[last] + rs[after]:
                keep.append(index)
        keep.append(len(nodes) - 1)
        return nodes[keep]


class _Obstacles:
    """Laser points and map segments near the band, with nearest-point queries."""

    def __init__(self, points: Points2 | None, segments: Segments | None, reach: float) -> None:
        p = np.empty((0, 2)) if points is None else np.asarray(points, dtype=float).reshape(-1, 2)
        self.points = p[np.all(np.isfinite(p), axis=1)]
        self.tree = cKDTree(self.points) if len(self.points) else None
        s = (
            np.empty((0, 4))
            if segments is None
            else np.asarray(segments, dtype=float).reshape(-1, 4)
        )
        self.segments = s
        self.reach = reach
        self._pairs: tuple[IntArray, Points2, IntArray] | None = None  # see focus
        self._focused = -1  # how many nodes the pairs are for (-1: none)

    def focus(self, nodes: Points2, margin: float) -> None:
        """Until the next call, :meth:`side_distances` of as many nodes looks only at the
        (node, point) pairs within ``reach + margin`` of each other here: of a node that has
        since moved at most ``margin``, every point within reach (the same answers, at a
        fraction of the cost: a node lies near a few dozen of a scan's points)."""
        self._pairs = self._near(nodes, margin)
        self._focused = len(nodes)

    def _near(self, nodes: Points2, margin: float) -> tuple[IntArray, Points2, IntArray]:
        """The pairs within ``reach + margin``: node indices (ascending), their points, and
        where each node's run of pairs starts."""
        nodes = np.asarray(nodes, dtype=float).reshape(-1, 2)
        if self.tree is None or len(nodes) == 0:
            empty = np.empty(0, dtype=np.intp)
            return empty, np.empty((0, 2)), empty
        found = self.tree.query_ball_point(nodes, self.reach + margin, return_sorted=False)
        counts = np.fromiter((len(near) for near in found), dtype=np.intp, count=len(found))
        rows = np.repeat(np.arange(len(nodes)), counts)
        cols = np.fromiter(itertools.chain.from_iterable(found), dtype=np.intp, count=len(rows))
        return rows, self.points[cols], np.flatnonzero(np.diff(rows, prepend=-1))

    def side_distances(self, nodes: Points2, normal: Points2) -> tuple[Array, Array]:
        """(N,) distances to the nearest obstacle on each side of the band, inf if beyond reach.

        ``left`` counts obstacles with a positive component along the node's normal (N, 2),
        ``right`` the others, including one exactly on the node. Pushing by the difference
        of the two gives an equilibrium midway in a corridor, where the nearest-obstacle
        gradient alone would make the node hop from wall to wall.
        """
        left = np.full(len(nodes), np.inf)
        right = np.full(len(nodes), np.inf)
        focused = self._pairs is not None and self._focused == len(nodes)
        rows, points, starts = self._pairs if focused else self._near(nodes, 0.0)  # type: ignore[misc]
        if len(rows):
            # node-point pairs picked once per update (:meth:`focus`), a few per node
            delta = points - nodes[rows]
            dist = np.sqrt(delta[:, 0] * delta[:, 0] + delta[:, 1] * delta[:, 1])
            within = dist <= self.reach
            # an obstacle exactly on a node counts on the right (no side)
            side = np.einsum("ij,ij->i", delta, normal[rows]) > 0.0
            first = rows[starts]
            left[first] = np.minimum.reduceat(np.where(within & side, dist, np.inf), starts)
            right[first] = np.minimum.reduceat(np.where(within & ~side, dist, np.inf), starts)
        if len(self.segments):
            distance, closest = closest_on_segments(nodes, self.segments)
            side = np.einsum("nmj,nj->nm", closest - nodes[:, None, :], normal) > 0.0
            left = np.minimum(left, np.where(side, distance, np.inf).min(axis=1))
            right = np.minimum(right, np.where(side, np.inf, distance).min(axis=1))
        return left, right

    def distance(self, nodes: Points2) -> Array:
        """(N,) distance, metres, from each node to the nearest obstacle (inf if none)."""
        out: Array = np.full(len(nodes), np.inf)
        if self.tree is not None:
            out = np.asarray(self.tree.query(nodes, k=1)[0], dtype=float)
        if len(self.segments):
            out = np.minimum(out, point_segment_distance(nodes, self.segments).min(axis=1))
        return out

    def clearance(self, nodes: Points2, resolution: float = 0.04) -> float:
        """Least distance, metres, from the polyline nodes (N, 2) to the obstacles (inf if none).

        The polyline is sampled every ``resolution`` metres and each sample asks the cKDTree
        for its nearest laser point; for an obstacle at distance D the sampling overstates the
        clearance by at most resolution^2 / (8 D), under a millimetre at the robot radius.
        """
        samples = _densify(nodes, resolution)
        best = np.inf
        if self.tree is not None:
            best = float(np.min(self.tree.query(samples, k=1)[0]))
        if len(self.segments):
            best = min(best, float(point_segment_distance(samples, self.segments).min()))
        return best


def _length(nodes: Points2) -> float:
    """Length, metres, of the polyline nodes (N, 2)."""
    return float(np.linalg.norm(np.diff(nodes, axis=0), axis=1).sum()) if len(nodes) > 1 else 0.0


def _polyline_segments(points: Points2) -> Segments:
    if len(points) < 2:
        return np.hstack([points, points]).reshape(-1, 4)
    return np.hstack([points[:-1], points[1:]])


def _densify(nodes: Points2, spacing: float) -> Points2:
    """The polyline nodes (N, 2) with extra points so no hop exceeds spacing metres."""
    if len(nodes) < 2:
        return nodes.copy()
    deltas = np.diff(nodes, axis=0)
    pieces = np.maximum(np.ceil(np.linalg.norm(deltas, axis=1) / spacing).astype(int), 1)
    if not np.any(pieces > 1):
        return nodes.copy()
    starts = np.repeat(nodes[:-1], pieces, axis=0)
    offsets = np.concatenate([np.arange(1, n + 1) / n for n in pieces.tolist()])
    return np.vstack([nodes[:1], starts + offsets[:, None] * np.repeat(deltas, pieces, axis=0)])


def _resample(nodes: Points2, max_gap: float, min_gap: float) -> Points2:
    """Split gaps longer than max_gap, then drop inner nodes closer than min_gap."""
    if len(nodes) < 2:
        return nodes.copy()
    nodes = _densify(nodes, max_gap)
    xs, ys = nodes[:, 0].tolist(), nodes[:, 1].tolist()
    keep = [0]
    for index in range(1, len(nodes) - 1):
        last = keep[-1]
        if math.hypot(xs[index] - xs[last], ys[index] - ys[last]) >= min_gap:
            keep.append(index)
    end = len(nodes) - 1
    last = keep[-1]
    if len(keep) > 1 and math.hypot(xs[end] - xs[last], ys[end] - ys[last]) < min_gap:
        keep[-1] = end
    else:
        keep.append(end)
    return nodes[keep]

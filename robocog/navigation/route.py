"""Progress along a fixed route: which part of a polyline the path controller should see.

A route may pass the same place more than once (a tour that loops through the rooms, an
out-and-back leg into a dead end). Eq. 1 takes "the closest point of the path", which on
such a route is ambiguous: handed the whole polyline, the controller would lock onto
the first pass forever, or find the goal already reached at a loop's start. So the
route is consumed like the elastic band consumes its nodes: :class:`RouteProgress` keeps
a monotone arc length ``s`` of the robot's progress, searches for the closest point only
a little ahead of it, and hands out the route from ``s`` over a window ahead. The window
also ends at the first sharp turn (more than ``reversal_rad``): past a reversal the route
comes back by the robot, and the controller must not take the way back for the way on.
The end of the route is in the window only near the end, so only there can the goal be
reached.

Pure numpy, no clocks: the controller actor calls :meth:`RouteProgress.update` once per
tick with the belief.
"""

from __future__ import annotations

import numpy as np

from robocog.geometry import Array, Points2


class RouteProgress:
    """Monotone progress of a robot along a polyline route.

    Args:
        waypoints: (N >= 2, 2) metres, world frame.
        search_ahead_m: the closest point is searched in [s, s + search_ahead_m] of arc.
        window_m: :meth:`remaining` returns this much of the route ahead of ``s`` ...
        reversal_rad: ... or up to the first vertex turning by more than this.
    """

    def __init__(
        self,
        waypoints: Points2,
        search_ahead_m: float = 1.0,
        window_m: float = 4.0,
        reversal_rad: float = 1.75,
    ):
        points = np.asarray(waypoints, dtype=float).reshape(-1, 2)
        if points.shape[0] < 2:
            raise ValueError("a route needs at least two waypoints")
        keep = np.concatenate([[True], np.linalg.norm(np.diff(points, axis=0), axis=1) > 1e-9])
        self.points = points[keep]
        if self.points.shape[0] < 2:
            raise ValueError("a route needs two distinct waypoints")
        self.arc = np.concatenate(
            [[0.0], np.cumsum(np.linalg.norm(np.diff(self.points, axis=0), axis=1))]
        )
        self.search_ahead_m = float(search_ahead_m)
        self.window_m = float(window_m)
        headings = np.arctan2(*np.diff(self.points, axis=0).T[::-1])
        turns = np.abs(np.angle(np.exp(1j * np.diff(headings))))
        # arc lengths of the interior vertices where the route (nearly) reverses
        self.reversals = self.arc[1:-1][turns > reversal_rad]
        self.s = 0.0

    @property
    def length(self) -> float:
        """Total arc length of the route, metres."""
        return float(self.arc[-1])

    @property
    def left(self) -> float:
        """Metres of route ahead of the progress point."""
        return self.length - self.s

    def point_at(self, s: float) -> Array:
        """(2,) the route's point at arc length ``s`` (clipped to the route), metres."""
        s = float(np.clip(s, 0.0, self.length))
        return np.array(
            [np.interp(s, self.arc, self.points[:, 0]), np.interp(s, self.arc, self.points[:, 1])]
        )

    def update(self, position: Array) -> float:
        """Advance ``s`` to the closest point to ``position`` (2,) within the search window.

        Never moves back. Among points (nearly) equally close, the nearest in arc wins, so a
        leg driven out and back is followed out first.
        """
        position = np.asarray(position, dtype=float)[:2]
        low, high = self.s, min(self.s + self.search_ahead_m, self.length)
        vertices = self._slice(low, high)
        a, b = vertices[:-1], vertices[1:]
        ab = b - a
        length2 = np.maximum(np.sum(ab * ab, axis=1), 1e-18)
        t = np.clip(np.einsum("ij,ij->i", position - a, ab) / length2, 0.0, 1.0)
        closest = a + t[:, None] * ab
        distance = np.linalg.norm(closest - position, axis=1)
        starts = low + np.concatenate([[0.0], np.cumsum(np.sqrt(length2))[:-1]])
        along = starts + t * np.sqrt(length2)
        candidates = distance <= distance.min() + 0.02
        self.s = max(self.s, float(along[candidates].min()))
        return self.s

    def remaining(self) -> Points2:
        """(K >= 2, 2) the route from the progress point to the window's end, metres."""
        return self._slice(self.s, self._window_end())

    def pass_window_end(self) -> None:
        """Move the progress point just past the window's end (a reversal just reached)."""
        self.s = min(self._window_end() + 1e-4, self.length)

    def reaches_end(self) -> bool:
        """Whether :meth:`remaining` ends at the route's last waypoint."""
        return self._window_end() >= self.length - 1e-9

    def _window_end(self) -> float:
        end = min(self.s + self.window_m, self.length)
        ahead = self.reversals[self.reversals > self.s + 1e-6]
        return min(end, float(ahead[0])) if ahead.size else end

    def _slice(self, low: float, high: float) -> Points2:
        """The polyline between arc lengths low and high, end points interpolated."""
        inside = (self.arc > low) & (self.arc < high)
        middle = self.points[inside]
        end = self.point_at(high)
        if high - low < 1e-9:
            end = end + 1e-6 * self._direction_at(low)
        return np.vstack([self.point_at(low), middle, end])

    def _direction_at(self, s: float) -> Array:
        index = int(np.clip(np.searchsorted(self.arc, s, side="right") - 1, 0, len(self.arc) - 2))
        delta = self.points[index + 1] - self.points[index]
        return delta / np.linalg.norm(delta)

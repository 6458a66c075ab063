"""Getting a blocked base out: which way it steps, and what it remembers behind it.

A base stopped by its safety check (something within its disc's reach in the direction of
travel) used to back off straight back, and only when its laser showed the sides behind it
clear. Two ways that went wrong in long tours:

* wedged between an unmodeled box and a person waiting for it, with the way back closed, it
  never moved again: the person waited for the robot, the robot for the person. An
  omnidirectional base can step out *sideways*, toward whatever way has room;
* backing off blind (the laser does not see behind the base) it backed into a box it had
  seen a few seconds before, while driving past it.

So a blocked base steps out in the direction with the most room (:func:`choose_escape`),
measured by :func:`escape_room`: the free travel of its disc, where something already inside
the disc (standing beside the base, closer than the disc's radius but not touching the body)
stops it only if the step would bring it closer. Toward what the laser cannot see, only the
map's walls and what it saw there recently count (:class:`ObstacleMemory`, the unexplained
returns of the last ``keep_s`` seconds near the robot, world frame).

Pure: numbers in, numbers out. Frames: base (x forward, y left) unless said world; metres,
radians, seconds.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from robocog.geometry import Array, Points2

__all__ = ["ObstacleMemory", "choose_escape", "escape_room", "in_blind_sector", "room_toward"]

INSIDE_TOLERANCE_M = 0.01
"""A point inside the disc may come this much closer (m) as the base steps past it."""


def escape_room(points: Points2, radius: float, tolerance: float = INSIDE_TOLERANCE_M) -> float:
    """Free travel (m) of a disc of ``radius`` driving along +x among ``points`` (K, 2).

    As :func:`robocog.navigation.controller.front_distance`, except for a point already
    inside the disc: driving brings it to its lateral offset |y|, so it stops the disc (0)
    only if that is more than ``tolerance`` closer than it is now; else it is passed by.
    """
    p = np.asarray(points, dtype=float).reshape(-1, 2)
    ahead = (p[:, 0] > 0.0) & (np.abs(p[:, 1]) < radius)
    if not np.any(ahead):
        return float("inf")
    x, y = p[ahead, 0], np.abs(p[ahead, 1])
    distance = np.hypot(x, y)
    inside = distance < radius
    if np.any(inside & (distance - y > tolerance)):
        return 0.0
    outside = ~inside
    if not np.any(outside):
        return float("inf")
    travel = x[outside] - np.sqrt(radius**2 - y[outside] ** 2)
    return float(max(travel.min(), 0.0))


def in_blind_sector(angle: float | Array, field_of_view: float, margin: float) -> bool | Array:
    """Whether base-frame directions (rad; a float or an array) lie outside the laser's
    ``field_of_view`` (rad, centred ahead) less ``margin`` (rad)."""
    relative = np.abs(np.arctan2(np.sin(angle), np.cos(angle)))
    if field_of_view >= 2.0 * math.pi:
        return np.zeros_like(relative, dtype=bool) if np.ndim(relative) else False
    return relative > 0.5 * field_of_view - margin


def room_toward(points: Points2, angle: float, radius: float) -> float:
    """:func:`escape_room` of the disc stepping toward the base-frame direction ``angle``
    (rad) among ``points`` (K, 2), base frame."""
    c, s = math.cos(angle), math.sin(angle)
    rotated = np.asarray(points, dtype=float).reshape(-1, 2) @ np.array([[c, -s], [s, c]])
    return escape_room(rotated, radius)


def choose_escape(
    seen: Points2,
    unseen: Points2,
    preferred: float,
    radius: float,
    field_of_view: float,
    blind_margin: float,
    min_room: float,
    step: float = math.pi / 12.0,
    enough_m: float = 0.5,
    preference: float = 0.1,
) -> tuple[float, float] | None:
    """The direction (rad, base frame) to step out in, and its room (m); None if none has
    ``min_room``.

    seen: (K, 2) the laser's returns; unseen: (M, 2) what stands where the laser does not
    look (the map's walls, remembered returns), both base frame. Every ``step`` radians is
    tried; a direction's room is :func:`escape_room` of the disc among all the points, and
    toward the laser's blind sector (``field_of_view`` less ``blind_margin``) at most what
    the unseen points allow. Rooms beyond ``enough_m`` count the same; among those the one
    nearest ``preferred`` wins (``preference`` metres of room per unit of cosine).
    """
    every = np.vstack([np.asarray(seen, float).reshape(-1, 2), np.asarray(unseen, float).reshape(-1, 2)])
    best: tuple[float, float, float] | None = None
    count = int(round(2.0 * math.pi / step))
    for k in range(count):
        angle = math.atan2(math.sin(preferred + k * step), math.cos(preferred + k * step))
        room = room_toward(every, angle, radius)
        if room < min_room:
            continue
        score = min(room, enough_m) + preference * math.cos(angle - preferred)
        if best is None or score > best[0] + 1e-12:
            best = (score, angle, room)
    return None if best is None else (best[1], best[2])


class ObstacleMemory:
    """Unexplained laser returns (world frame), each remembered for ``keep_s`` seconds.

    One point per ``cell_m`` cell (the latest), and only within ``reach_m`` of where the
    robot last was: the memory stays small however long the robot lives.
    """

    def __init__(self, keep_s: float = 10.0, cell_m: float = 0.05, reach_m: float = 1.5) -> None:
        self.keep_s = keep_s
        self.cell_m = cell_m
        self.reach_m = reach_m
        self._points: dict[tuple[int, int], tuple[float, float, float]] = {}

    def __len__(self) -> int:
        return len(self._points)

    def add(self, points_world: Points2, now: float, robot: Array) -> None:
        """Remember ``points_world`` (K, 2) seen at ``now`` (s); forget the stale and the far."""
        robot = np.asarray(robot, dtype=float).reshape(2)
        for x, y in np.asarray(points_world, dtype=float).reshape(-1, 2):
            key = (int(math.floor(x / self.cell_m)), int(math.floor(y / self.cell_m)))
            self._points[key] = (float(x), float(y), now)
        stale = [
            key for key, (x, y, t) in self._points.items()
            if now - t > self.keep_s or math.hypot(x - robot[0], y - robot[1]) > self.reach_m
        ]
        for key in stale:
            del self._points[key]

    def forget(self, drop: Callable[[Points2], NDArray[np.bool_]]) -> None:
        """Forget the remembered points for which ``drop`` ((M, 2) world -> (M,) bool) says
        so: say, those the laser looks at now (a new scan says what stands there)."""
        if not self._points:
            return
        keys = list(self._points)
        xy = np.array([self._points[key][:2] for key in keys], dtype=float)
        for key, gone in zip(keys, drop(xy), strict=True):
            if gone:
                del self._points[key]

    def recent(self, now: float) -> Points2:
        """The remembered points (M, 2), world, seen within ``keep_s`` of ``now``."""
        kept = [(x, y) for x, y, t in self._points.values() if now - t <= self.keep_s]
        return np.asarray(kept, dtype=float).reshape(-1, 2)

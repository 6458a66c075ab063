"""The report's ``navigation`` block: how well each goal was driven, against the map's ruler.

Per goal (a ``goal`` event, until the planner's answer about it: ``goal_reached``,
``goal_unreachable``, ``goal_aborted`` or ``goal_refused``): ``time_s`` (sim seconds),
``driven_m`` (true distance driven), ``shortest_m`` (the map's shortest path for the robot's
disc from where the robot truly was when the goal was given,
:class:`robocog.navigation.shortest.ShortestPaths`), ``replans`` (``path_planned`` events
with ``replan`` for that goal), ``waits_s`` (time the controller held the base for someone:
modes ``waiting``, ``giving_way``, ``blocked``, ``backing_off``) and the ``outcome``.
Totals: ``efficiency`` = Σ shortest_m / max_speed ÷ Σ time_s (1 would be driving the ruler's
path at top speed all the way) and ``driven_over_shortest`` = Σ driven_m ÷ Σ shortest_m.

Fed by the evaluator, which may read the truth; kept apart from the evaluator so it can be
tested without a run. Frames: world, metres.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from robocog.navigation.shortest import ShortestPaths

ANSWERS = ("goal_reached", "goal_unreachable", "goal_aborted", "goal_refused")
WAIT_MODES = frozenset({"waiting", "giving_way", "blocked", "backing_off"})


@dataclass
class _GoalRecord:
    goal_id: str
    goal: tuple[float, float]
    start: tuple[float, float]
    given_s: float
    shortest_m: float | None = None  # measured when the block is built (it takes a while)
    driven_m: float = 0.0
    replans: int = 0
    waits_s: float = 0.0
    time_s: float | None = None
    outcome: str | None = None

    def as_dict(self) -> dict[str, Any]:
        return {
            "goal": [round(v, 4) for v in self.goal],
            "outcome": self.outcome,
            "time_s": None if self.time_s is None else round(self.time_s, 3),
            "driven_m": round(self.driven_m, 3),
            "shortest_m": None if self.shortest_m is None else round(self.shortest_m, 3),
            "replans": self.replans,
            "waits_s": round(self.waits_s, 3),
        }


class NavigationMetrics:
    """Goal-by-goal bookkeeping. segments (M, 4) and clearance (m): the map and the disc."""

    def __init__(self, segments: np.ndarray, clearance: float, max_speed: float) -> None:
        self._segments = np.asarray(segments, dtype=float).reshape(-1, 4)
        self._clearance = float(clearance)
        self.max_speed = float(max_speed)
        self._ruler: ShortestPaths | None = None
        self.goals: list[_GoalRecord] = []
        self._open: dict[str, _GoalRecord] = {}
        self._last_xy: np.ndarray | None = None

    def _shortest(self, start: np.ndarray, goal: np.ndarray) -> float | None:
        if self._ruler is None:
            self._ruler = ShortestPaths(self._segments, self._clearance)
        return self._ruler.length(start, goal)

    def on_event(self, event_type: str, event_id: str, data: dict[str, Any], now: float,
                 truth_xy: np.ndarray) -> None:
        """One blackboard event at sim time ``now``; truth_xy (2,) the robot's true position."""
        if event_type == "goal":
            try:
                goal = np.array([float(data["x"]), float(data["y"])])
            except (KeyError, TypeError, ValueError):
                return
            record = _GoalRecord(
                event_id,
                (float(goal[0]), float(goal[1])),
                (float(truth_xy[0]), float(truth_xy[1])),
                now,
            )
            self.goals.append(record)
            self._open[event_id] = record
        elif event_type == "path_planned" and data.get("replan"):
            record = self._open.get(str(data.get("goal_id")))
            if record is not None:
                record.replans += 1
        elif event_type in ANSWERS:
            record = self._open.pop(str(data.get("goal_id")), None)
            if record is not None:
                record.time_s = now - record.given_s
                record.outcome = event_type.removeprefix("goal_")

    def tick(self, truth_xy: np.ndarray, dt: float, controller_mode: str | None) -> None:
        """One evaluator tick: integrate the distance and the waiting of open goals."""
        xy = np.asarray(truth_xy, dtype=float)[:2]
        step = 0.0 if self._last_xy is None else float(np.hypot(*(xy - self._last_xy)))
        self._last_xy = xy.copy()
        waiting = controller_mode in WAIT_MODES
        for record in self._open.values():
            record.driven_m += step
            if waiting:
                record.waits_s += dt

    def block(self, now: float) -> dict[str, Any]:
        """The report's ``navigation`` block (goals still open are timed up to ``now``)."""
        goals = []
        for record in self.goals:
            if record.shortest_m is None and np.all(np.isfinite(record.goal)):
                record.shortest_m = self._shortest(np.array(record.start), np.array(record.goal))
            entry = record.as_dict()
            if record.time_s is None:
                entry["time_s"] = round(now - record.given_s, 3)
                entry["outcome"] = "open"
            goals.append(entry)
        measured = [g for g in goals if g["shortest_m"] is not None and g["outcome"] != "refused"]
        shortest = sum(g["shortest_m"] for g in measured)
        time_s = sum(g["time_s"] for g in measured)
        driven = sum(g["driven_m"] for g in measured)
        replans = [g["replans"] for g in goals]
        return {
            "goals": goals,
            "goals_reached": sum(g["outcome"] == "reached" for g in goals),
            "shortest_m": round(shortest, 3),
            "driven_m": round(driven, 3),
            "time_s": round(time_s, 3),
            "waits_s": round(sum(g["waits_s"] for g in goals), 3),
            "efficiency": (
                round(shortest / self.max_speed / time_s, 4) if time_s > 0 and shortest > 0
                else None
            ),
            "driven_over_shortest": round(driven / shortest, 4) if shortest > 0 else None,
            "replans_per_goal": round(float(np.mean(replans)), 4) if replans else None,
        }

"""Task runners that drive the base through the planner: ``navigate`` and ``tour``.

Both talk to the planner only through events, exactly as the web page does: a runner posts a
``goal`` event ``{x, y}`` and waits for the planner's answer about it (``goal_reached``,
``goal_refused``, ``goal_unreachable``, ``goal_aborted``, matched by ``goal_id``, the id of the
goal event). They wait for ``planner/status`` to say ``ready`` before the first goal (the
planner loads or builds its roadmap in its setup), so no goal is posted into the void.

- ``navigate`` goes to each goal in turn and fails on the first refused or unreachable goal,
  or one that takes longer than ``goal_timeout_s``.
- ``tour`` draws random reachable goals until the robot has travelled ``distance_m`` by its
  belief: nodes of the roadmap's largest component (the InnerModel's ``freespace_base``) at
  least ``min_goal_distance_m`` away and ``goal_clearance_m`` clear of the map beyond the
  robot's clearance, and away from the unmodeled obstacles the laser has seen
  (``planner/obstacles``). A refused, unreachable or timed-out goal is replaced by another; after
  ``max_failures`` in a row the tour fails. When the distance is reached the current goal is
  cancelled (``goal_cancel``) and the tour succeeds.

The runners run inside the ``task`` actor and use its context (its blackboard client, sim time
and seeded RNG).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from actors.band import BandActor
from actors.planner import OBSTACLE_CELL_M, PlannerActor
from actors.runtime import ActorContext
from blackboard import Event
from robocog.geometry import Array
from robocog.mapping.segment_grid import SegmentGrid
from robocog.navigation.roadmap_store import default_data_dir
from robocog.scenario import Knowledge, NavigateTask, TourTask

GOAL_ANSWERS = ("goal_reached", "goal_refused", "goal_unreachable", "goal_aborted")
FREESPACE = "freespace_base"
DISTANCE_STEP_M = 0.05  # the tour counts travel in steps of at least this, metres
STATIC_REMEMBER_S = 3.0  # a track standing this long, never seen walking, is remembered (a box)

Result = tuple[bool, str, dict[str, Any]] | None


def planner_ready(ctx: ActorContext) -> bool:
    status = ctx.bb.get("planner/status", None)
    return bool(status) and status.get("state") == "ready"


class _GoalClient:
    """One goal at a time: post it, then match the planner's answer by goal id."""

    def __init__(self) -> None:
        self.event: Event | None = None
        self.posted_at = 0.0
        self._queue: Any = None

    def open(self, ctx: ActorContext) -> None:
        self.close()
        self._queue = ctx.bb.queue(GOAL_ANSWERS)
        self.event = None

    def close(self) -> None:
        if self._queue is not None:
            self._queue.close()
            self._queue = None

    def post(self, ctx: ActorContext, goal: Array) -> None:
        data = {"x": float(goal[0]), "y": float(goal[1])}
        if len(goal) > 2:
            data["yaw"] = float(goal[2])  # a final heading: the controller docks to it
        self.event = ctx.bb.post("goal", data)
        self.posted_at = ctx.now

    def cancel(self, ctx: ActorContext) -> None:
        if self.event is not None:
            ctx.bb.post("goal_cancel", {"goal_id": self.event.id}, parent=self.event)
            self.event = None

    def answer(self) -> Event | None:
        """The planner's answer to the current goal, if it came (other answers are dropped)."""
        if self._queue is None:
            return None
        found = None
        for event in self._queue.drain():
            if self.event is not None and event.data.get("goal_id") == self.event.id:
                found = event
        if found is not None:
            self.event = None
        return found


class NavigateRunner:
    """Go to each goal of the task in turn."""

    kind = "navigate"

    def __init__(self, task: NavigateTask):
        self.task = task
        self.goals = [np.asarray(goal, dtype=float) for goal in task.goals]
        self.client = _GoalClient()
        self._index = 0
        self._reached: list[dict[str, Any]] = []

    def start(self, ctx: ActorContext) -> None:
        self.client.open(ctx)
        self._index = 0
        self._reached = []

    def step(self, ctx: ActorContext) -> Result:
        client = self.client
        if client.event is None:
            if not planner_ready(ctx):
                return None
            client.post(ctx, self.goals[self._index])
            return None
        answer = client.answer()
        if answer is None:
            timeout = self.task.goal_timeout_s
            if timeout is not None and ctx.now - client.posted_at > timeout:
                client.cancel(ctx)
                return self._end(False, f"goal {self._describe()} not reached within {timeout:g} s")
            return None
        if answer.type != "goal_reached":
            reason = answer.data.get("reason", answer.type)
            return self._end(
                False, f"goal {self._describe()} {answer.type.removeprefix('goal_')}: {reason}"
            )
        self._reached.append(
            {"goal": self.goals[self._index].tolist(), "time_s": round(ctx.now, 4)}
        )
        self._index += 1
        if self._index >= len(self.goals):
            return self._end(True, f"all {len(self.goals)} goals reached")
        client.post(ctx, self.goals[self._index])
        return None

    def progress(self) -> str:
        return f"goal {min(self._index + 1, len(self.goals))}/{len(self.goals)}"

    def _describe(self) -> str:
        values = ", ".join(f"{v:g}" for v in self.goals[self._index])
        return f"{self._index + 1} ({values})"

    def _end(self, success: bool, reason: str) -> Result:
        self.client.close()
        return success, reason, {"goals": len(self.goals), "reached": self._reached}


class TourRunner:
    """Random reachable goals until the belief has travelled ``distance_m``."""

    kind = "tour"

    def __init__(self, task: TourTask):
        self.task = task
        self.client = _GoalClient()
        self.distance_m = 0.0
        self.reached = 0
        self.failures = 0
        self.failed_goals = 0
        self._in_a_row = 0
        self._last: Array | None = None
        self._goal: Array | None = None
        # things the tracker saw standing where the map has nothing (boxes): cell -> radius
        self._static: dict[tuple[int, int], float] = {}
        self._tracks_seen: Any = None

    def start(self, ctx: ActorContext) -> None:
        self.client.open(ctx)
        self.distance_m = 0.0
        self._last = None

    def step(self, ctx: ActorContext) -> Result:
        self._integrate(ctx)
        self._remember_static(ctx)
        client = self.client
        if self.distance_m >= self.task.distance_m:
            client.cancel(ctx)
            return self._end(True, f"toured {self.distance_m:.1f} m with {self.reached} goals")
        if not planner_ready(ctx):
            return None
        if client.event is None:
            return self._next_goal(ctx)
        answer = client.answer()
        if answer is None:
            timeout = self.task.goal_timeout_s
            if timeout is not None and ctx.now - client.posted_at > timeout:
                client.cancel(ctx)
                return self._failed(ctx, f"not reached within {timeout:g} s")
            return None
        if answer.type == "goal_reached":
            self.reached += 1
            self._in_a_row = 0
            return self._next_goal(ctx)
        if answer.type == "goal_aborted":
            return self._next_goal(ctx)  # someone else (the web page) took over: go on
        return self._failed(ctx, str(answer.data.get("reason", answer.type)))

    def progress(self) -> str:
        return f"{self.distance_m:.0f}/{self.task.distance_m:g} m, {self.reached} goals"

    def _integrate(self, ctx: ActorContext) -> None:
        estimate = ctx.bb.get("belief/pose", None)
        if estimate is None:
            return
        here = np.asarray(estimate.pose[:2], dtype=float)
        if self._last is None:
            self._last = here
            return
        step = float(np.linalg.norm(here - self._last))
        if step >= DISTANCE_STEP_M:  # the belief's jitter while standing is not travel
            self.distance_m += step
            self._last = here

    def _remember_static(self, ctx: ActorContext) -> None:
        """Keep the cells of tracks that stood still for a while and never walked.

        Bounded: one entry per ``OBSTACLE_CELL_M`` cell of the map. A person resting is not
        kept (the tracker marks who was ever seen walking), a box the robot passed is.
        """
        tracks = ctx.bb.get("people/tracks", None)
        if tracks is None or tracks is self._tracks_seen:
            return
        self._tracks_seen = tracks
        for track in tracks:
            if track.get("moved") or track.get("static_s", 0.0) < STATIC_REMEMBER_S:
                continue
            key = (int(track["x"] // OBSTACLE_CELL_M), int(track["y"] // OBSTACLE_CELL_M))
            radius = 0.5 * float(track.get("width", 0.0))
            self._static[key] = max(radius, self._static.get(key, 0.0))

    def _failed(self, ctx: ActorContext, reason: str) -> Result:
        self.failed_goals += 1
        self._in_a_row += 1
        ctx.log.warning("tour_goal_failed", reason=reason, in_a_row=self._in_a_row)
        if self._in_a_row >= self.task.max_failures:
            return self._end(False, f"{self._in_a_row} tour goals in a row failed; last: {reason}")
        return self._next_goal(ctx)

    def _next_goal(self, ctx: ActorContext) -> Result:
        goal = self.pick_goal(ctx)
        if goal is None:
            return self._end(False, "no tour goal candidates in the roadmap")
        self._goal = goal
        self.client.post(ctx, goal)
        return None

    def pick_goal(self, ctx: ActorContext) -> Array | None:
        """A random node of the roadmap's largest component, far enough and clear enough."""
        bb = ctx.bb
        nodes = np.asarray(bb.get(f"attr/{FREESPACE}/nodes", np.empty((0, 2))), dtype=float)
        if len(nodes) == 0:
            return None
        edges = np.asarray(bb.get(f"attr/{FREESPACE}/edges", np.empty((0, 2))), dtype=np.int64)
        edges = edges.reshape(-1, 2)
        clearance = float(bb.get(f"attr/{FREESPACE}/clearance", 0.0))
        lines = bb.get("attr/map/obstacle_lines", None)
        if lines is None:
            lines = bb.get("attr/map/segments")
        segments = np.asarray(lines, dtype=float).reshape(-1, 4)
        n = len(nodes)
        adjacency = csr_matrix((np.ones(len(edges)), (edges[:, 0], edges[:, 1])), shape=(n, n))
        _, labels = connected_components(adjacency, directed=False)
        main = labels == np.bincount(labels).argmax()
        need = clearance + self.task.goal_clearance_m
        clear = SegmentGrid(segments, cell_m=max(1.0, need)).distance(nodes, need) >= need
        candidates = nodes[main & clear]
        # Not where the laser has already seen something the map lacks (a box, a chair):
        # the robot could not stand there, and the goal would only be given up.
        seen = np.asarray(bb.get("planner/obstacles", np.empty((0, 2))), dtype=float)
        if len(seen) and len(candidates):
            gap, _ = cKDTree(seen.reshape(-1, 2)).query(candidates)
            away = gap >= clearance + OBSTACLE_CELL_M
            if away.any():
                candidates = candidates[away]
        if self._static and len(candidates):
            cells = np.array(list(self._static), dtype=float)
            centres = (cells + 0.5) * OBSTACLE_CELL_M
            radii = np.array(list(self._static.values()))
            gap = np.linalg.norm(candidates[:, None, :] - centres[None], axis=2) - radii[None]
            away = (gap >= clearance + OBSTACLE_CELL_M).all(axis=1)
            if away.any():
                candidates = candidates[away]
        here = self._last
        if here is not None and len(candidates):
            far = np.linalg.norm(candidates - here, axis=1) >= self.task.min_goal_distance_m
            if far.any():
                candidates = candidates[far]
        if len(candidates) == 0:
            return None
        return candidates[int(ctx.rng.integers(len(candidates)))].copy()

    def _end(self, success: bool, reason: str) -> Result:
        self.client.close()
        return (
            success,
            reason,
            {
                "distance_m": round(self.distance_m, 3),
                "goals_reached": self.reached,
                "goals_failed": self.failed_goals,
            },
        )


def make_navigation_runner(task: Any) -> NavigateRunner | TourRunner | None:
    """The runner for a ``navigate`` or ``tour`` task; None for other kinds."""
    if isinstance(task, NavigateTask):
        return NavigateRunner(task)
    if isinstance(task, TourTask):
        return TourRunner(task)
    return None


def needs_navigation(tasks: list[Any]) -> bool:
    """Whether any task sends goals to the planner (so the planner and band must run)."""
    from robocog.scenario import BringTask

    return any(isinstance(task, (NavigateTask, TourTask, BringTask)) for task in tasks)


def navigation_report(planner: Any, band: Any) -> dict[str, Any]:
    """The report's ``planner`` block from the planner and band actors (None: not run)."""
    if planner is None:
        return {}
    block = planner.stats()
    if band is not None:
        band_stats = band.stats()
        block["band_deformations"] = band_stats["deformations"]
        block["band_blocked"] = band_stats["blocked_events"]
        block["band_blocked_steps"] = band_stats["blocked_steps"]
        block["band_max_deformation_m"] = band_stats["max_deformation_m"]
        block["band_blocked_by_people_steps"] = band_stats["blocked_by_people_steps"]
    return {"planner": block}


def navigation_actors(
    scenario: Knowledge, data_dir: str | Path | None, *, serve_goals: bool = False
) -> tuple[PlannerActor | None, BandActor | None]:
    """The planner and band actors, when the run needs them.

    They run when a task sends goals (navigate, tour) or when goals may come from the web
    page (``serve_goals``). data_dir: where the roadmap lives (None: the user's data
    directory, :func:`robocog.navigation.roadmap_store.default_data_dir`).
    """
    if not (needs_navigation(list(scenario.tasks)) or serve_goals):
        return None, None
    folder = Path(data_dir) if data_dir is not None else default_data_dir()
    return PlannerActor(scenario, folder), BandActor(scenario)

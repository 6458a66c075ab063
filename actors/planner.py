"""The `planner` actor: goals in, paths out, on the persistent roadmap G_B (paper 2.3, 2.5).

It adapts :class:`robocog.navigation.planner.GraphPlanner` to the blackboard:

- **Setup** loads the roadmap of this map from the data directory, or builds and saves one
  (:class:`robocog.navigation.roadmap_store.RoadmapStore`). A corrupt or mismatched file is refused: the
  run stops at once as failed, with the store's message (the file is left in place). The
  graph is published as the InnerModel node ``freespace_base`` (type FreeSpace, attributes
  ``nodes`` (N, 2) metres world, ``edges`` (E, 2) row indices into ``nodes``, ``components``,
  ``clearance``), refreshed whenever the graph changes. ``planner/status`` says ``ready``:
  task runners wait for it before posting goals (a readiness handshake).
- **Goals** arrive as ``goal`` events ``{x, y}`` or ``{x, y, yaw}`` (task runners, the web
  page; with ``yaw`` the base must also stand at that heading: ``path/heading``, which the
  controller docks to, and the goal is reached only within DOCK_TOLERANCE_M / _RAD). A goal outside
  the map or too close to a map obstacle is answered by ``goal_refused`` with a reason; else a
  path is planned from the *belief* (``belief/pose``, never the truth) and written as
  ``path/points`` (N, 2) metres world, ``path/goal``, ``path/id``; ``path_planned`` follows.
  When no path exists within the RRT budget, ``goal_unreachable``. A new goal replaces the
  current one (``goal_aborted``); ``goal_cancel`` drops it. Every answer carries ``goal_id``,
  the id of the ``goal`` event, and is posted with that event as parent.
- **Blocked paths**: on ``path_blocked`` (from the band, with the blocking ``points``) the
  edges near those points are penalised until ``now + block_s`` (sim time; they reopen;
  ``person_block_s`` when the event's ``kind`` is ``"person"``, someone standing in the way) and
  the path is replanned from the current belief in the same instant. The latency from the
  ``path_blocked`` stamp to the new ``path_planned`` is recorded in sim time. An obstacle the
  map lacks that still sits on the goal itself ``GOAL_OCCUPIED_S`` after it was first
  reported there makes the goal unreachable (a person passing by does not).
- **Goal reached** when the belief is within ``goal_tolerance_m`` of the goal: ``goal_reached``,
  the path is cleared.
- **Learning**: belief positions are recorded as the robot moves and learned into G_B when a
  goal ends and at least every ``learn_period_s``, by the sparse rule of
  :mod:`robocog.navigation.learning` (bounded links, stretch test); every
  ``consolidate_period_s`` a grown graph is consolidated (near nodes merged, redundant edges
  dropped). Deferred refinements (RRT searches for a door the roadmap may miss) run when the
  actor is idle, one per second at most; one that shortens the current goal's way replans.
  The file is rewritten atomically after learning, an RRT insertion or a consolidation, and at
  teardown.
- **Where goals make no sense**: the points of ``path_blocked`` reports (unmodeled obstacles
  seen by the laser) are remembered in cells of ``OBSTACLE_CELL_M`` (bounded by the map's
  area) and published as ``planner/obstacles`` (K, 2) metres world, so a tour does not draw
  goals where the robot cannot stand.
- **Bounded memory**: replan latencies are kept as running summaries, the trail is cut at
  every learning; nothing grows with the length of the run but the (consolidated) graph.
- **Relocalized**: on ``localization_recovered`` the current goal is planned again from the
  new belief. Belief positions are learned only while the localizer is confident.
- **Crash and restart**: the goal being served is kept on the blackboard (``planner/goal``:
  the goal event, its position and start time); a setup after a crash forgets the goal it
  had in memory and takes it up from there, planning again from the current belief.

Statistics for the report's ``planner`` block are written to ``planner/stats``.

Long: goal handling, replanning on ``path_blocked``, learning and the roadmap's
publication share the planner's state; the algorithms are in ``robocog/navigation/``.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from actors.runtime import Actor, ActorContext
from robocog.keys import PLANNING
from blackboard import Event
from blackboard.innermodel import NodeType
from robocog.mapping.ros_map import OccupancyMap
from robocog.navigation.controller import DOCK_TOLERANCE_M, DOCK_TOLERANCE_RAD
from robocog.navigation.freespace import (
    MapCollision,
    estimate_free_area,
    node_positions,
    prm_node_count,
)
from robocog.geometry import Array, Points2, wrap_angle
from robocog.navigation.planner import (
    GoalOccupied,
    GoalOutsideMap,
    GraphPlanner,
    PlanningError,
    PlanResult,
    StartOccupied,
)
from robocog.navigation.roadmap_store import RoadmapRefused, RoadmapStore
from robocog.navigation.rrt import RRTBudget
from robocog.report import os_error_text
from robocog.scenario import Knowledge

FREESPACE_NODE = "freespace_base"
GOAL_EVENTS = ("goal", "goal_cancel", "path_blocked", "localization_recovered")
TRAIL_STEP_M = 0.1  # a belief position is recorded once the robot moved this far
GOAL_OCCUPIED_S = 8.0  # an unmapped obstacle on the goal this long makes it unreachable
OBSTACLE_CELL_M = 0.2  # seen unmodeled obstacles are remembered in cells of this size
DETOUR_SPEED_M_S = 0.5  # a detour around a person is worth its extra length at this speed
MOVED_ON_M = 0.3  # after waiting for a person, the robot has moved on by this much (m)
IMPROVE_PERIOD_S = 1.0  # at most one deferred refinement per this many sim seconds


def _remaining_length(path: Array, position: Array) -> float:
    """Length (m) of ``path`` (N, 2) from the point of it nearest ``position`` (2,) on."""
    if len(path) < 2:
        return float(np.linalg.norm(path[-1] - position)) if len(path) else 0.0
    starts, ends = path[:-1], path[1:]
    segment = ends - starts
    lengths = np.linalg.norm(segment, axis=1)
    t = np.clip(np.einsum("ij,ij->i", position - starts, segment) / np.maximum(lengths**2, 1e-12),
                0.0, 1.0)
    nearest = starts + t[:, None] * segment
    index = int(np.argmin(np.linalg.norm(nearest - position, axis=1)))
    return float((1.0 - t[index]) * lengths[index] + lengths[index + 1:].sum()
                 + np.linalg.norm(nearest[index] - position))


def planning_collision(scenario: Knowledge) -> MapCollision:
    """The disc robot against the map as the planner sees it.

    Hand-written map segments are wall centre lines, so the robot radius grows by half the
    wall thickness; a ROS map's lines are the wall faces, and only its largest free region
    counts as free (not the inside of a shelf, nor a pocket outside the building).
    ``planner.margin_m`` is the extra clearance paths keep.
    """
    lines, offset = scenario.map.obstacles()
    occupancy = scenario.map.occupancy
    if occupancy is None:
        return MapCollision(lines, scenario.robot.radius + offset, scenario.planner.margin_m)
    field = _FreeField(occupancy)
    return MapCollision(
        lines,
        scenario.robot.radius + offset,
        scenario.planner.margin_m,
        free_region=field.contains,
    )


class _FreeField:
    """The ROS map's largest free region: a point outside it is never free (the inside of a
    shelf, a pocket outside the building), however far from a line."""

    def __init__(self, occupancy: OccupancyMap) -> None:
        self._occupancy = occupancy
        self._region = occupancy.largest_free_region()

    def contains(self, points: Array) -> NDArray[np.bool_]:
        cells = self._occupancy.world_to_cell(points)
        h, w = self._region.shape
        inside = (cells[:, 0] >= 0) & (cells[:, 0] < w) & (cells[:, 1] >= 0) & (cells[:, 1] < h)
        out = np.zeros(cells.shape[0], dtype=bool)
        out[inside] = self._region[cells[inside, 1], cells[inside, 0]]
        return out


def roadmap_size(scenario: Knowledge, collision: MapCollision) -> int:
    """PRM nodes for this map: ``planner.prm_density`` per m^2 of free space, capped at
    ``planner.prm_nodes`` (or that count itself without a density)."""
    spec = scenario.planner
    if spec.prm_density is None:
        return spec.prm_nodes
    occupancy = scenario.map.occupancy
    if occupancy is not None:
        area = float(occupancy.largest_free_region().sum()) * occupancy.resolution**2
    else:
        area = estimate_free_area(collision)
    return prm_node_count(area, spec.prm_density, spec.prm_nodes)


@dataclass
class _Goal:
    id: str
    xy: Array
    event: Event
    started: float
    yaw: float | None = None  # the final heading, rad, world (None: any)
    occupied_since: float | None = None  # sim time an unmapped obstacle was first on it
    person_since: float | None = None  # sim time a person first blocked its path
    declined: tuple[float, float, Array] | None = None  # a declined detour: when, the path
    # length left then (m), the blocked points (K, 2) world
    wait_budget_s: float = 0.0  # how long waiting for the person is worth: the detour's cost


@dataclass
class _Running:
    """Count, mean and max of a stream of numbers, in constant memory."""

    count: int = 0
    total: float = 0.0
    peak: float = -math.inf

    def add(self, value: float) -> None:
        self.count += 1
        self.total += value
        self.peak = max(self.peak, value)

    def mean(self) -> float | None:
        return self.total / self.count if self.count else None

    def max(self) -> float | None:
        return self.peak if self.count else None


@dataclass
class _Counters:
    goals: int = 0
    reached: int = 0
    refused: int = 0
    unreachable: int = 0
    aborted: int = 0
    replans: int = 0
    blocked_events: int = 0
    saves: int = 0
    save_errors: int = 0
    edges_learned: int = 0
    person_waits: int = 0  # detours around a person declined (the robot waited)


class PlannerActor(Actor):
    name = "planner"
    stage = PLANNING  # after the band (which posts path_blocked), before the controller
    writes = ("path/*", "planner/*", "goal/current", "attr/freespace_base/*")
    reads = ("belief/pose", "belief/status", "node/freespace_base")

    def __init__(self, scenario: Knowledge, data_dir: str | Path):
        self.spec = scenario.planner
        self.rate_hz = self.spec.rate_hz
        self.collision = planning_collision(scenario)
        self.prm_nodes = roadmap_size(scenario, self.collision)
        self.store = RoadmapStore(self.collision, data_dir)
        self.planner: GraphPlanner | None = None
        self.roadmap_origin: str | None = None
        self.refused: str | None = None
        self.counters = _Counters()
        self.replan_latency_s = _Running()
        self.replan_wall_ms = _Running()
        self._last_consolidate = 0.0
        self._changes_since_consolidate = 0
        self._last_improve = 0.0
        self._obstacle_cells: dict[tuple[int, int], int] = {}
        self._goal: _Goal | None = None
        self._path_id = 0
        self._path: Array | None = None  # the path last published, (N, 2) world
        self._trail: list[Array] = []
        self._last_learn = 0.0
        self._dirty = False
        self._events: Any = None
        self.save_failure: dict[str, str] | None = None  # the last failed save, until one works
        self._setups = 0

    # --- hooks ----------------------------------------------------------------------------

    def setup(self, ctx: ActorContext) -> None:
        self._events = ctx.bb.queue(GOAL_EVENTS)
        if self.planner is None and self.refused is None:
            self._load(ctx)
        if self.planner is not None:
            self._publish_graph(ctx)
            self._publish_stats(ctx)
        if self._setups > 0:
            self._resume(ctx)
        self._setups += 1

    def _resume(self, ctx: ActorContext) -> None:
        """After a crash: forget what was in memory, take the goal up from the blackboard.

        ``planner/goal`` holds the goal event being served and when it started; the path
        counter continues from ``path/id``. The goal is planned again from the belief now.
        """
        self._goal = None
        self._path_id = int(ctx.bb.get("path/id", self._path_id) or 0)
        saved = ctx.bb.get("planner/goal", None)
        if saved is None or self.planner is None:
            return
        event: Event = saved["event"]
        self._goal = _Goal(event.id, np.asarray(saved["xy"], dtype=float), event, saved["started"])
        ctx.log.info("goal_resumed", goal_id=event.id, x=float(saved["xy"][0]), y=float(saved["xy"][1]))
        self._plan(ctx, self._belief(ctx), parent=event)

    def step(self, ctx: ActorContext) -> None:
        if self.planner is None:
            self._events.drain()
            return
        belief = self._belief(ctx)
        confident = (ctx.bb.get("belief/status", None) or {}).get("confident", True)
        if belief is not None and confident:
            self._record(belief)
        elif not confident:
            self._trail = []  # a belief in doubt is not a driven pose; never learn across it
        events = self._events.drain()
        for event in events:
            if event.type == "goal":
                self._on_goal(ctx, event, belief)
            elif event.type == "goal_cancel":
                self._on_cancel(ctx, event)
            elif event.type == "path_blocked":
                self._on_blocked(ctx, event, belief)
            elif event.type == "localization_recovered" and self._goal is not None:
                # relocalized (after a kidnap, say): the old path starts where the robot is not
                self._plan(ctx, belief, parent=event, replan=True)
        goal = self._goal
        if (goal is not None and belief is not None and goal.declined is not None
                and ctx.now - goal.declined[0] >= self.spec.person_block_s):
            self._after_waiting(ctx, goal, belief)
        if goal is not None and belief is not None and self._reached(ctx, goal, belief):
            self._end_goal(ctx, "goal_reached", "goal reached", belief)
        if ctx.now - self._last_learn >= self.spec.learn_period_s:
            self._learn(ctx)
        if (
            self._changes_since_consolidate
            and ctx.now - self._last_consolidate >= self.spec.consolidate_period_s
        ):
            self._consolidate(ctx)
        elif not events and ctx.now - self._last_improve >= IMPROVE_PERIOD_S:
            self._improve(ctx, belief)
        elif not events and self.planner is not None:
            self.planner.prepare()  # idle: the lookups of a changed graph, a slice at a time

    def teardown(self, ctx: ActorContext) -> None:
        if self._events is not None:
            self._events.close()
        if self.planner is None:
            return
        self._learn(ctx)
        if self._dirty:
            self._save(ctx)

    # --- setup ----------------------------------------------------------------------------

    def _load(self, ctx: ActorContext) -> None:
        try:
            loaded = self.store.load_or_build(
                self.prm_nodes, ctx.rng, k_neighbors=self.spec.k_neighbors,
                doors=self.spec.door_nodes,
            )
        except RoadmapRefused as error:
            self.refused = str(error)
            ctx.log.error("roadmap_refused", file=str(self.store.path), error=self.refused)
            ctx.bb.set("planner/status", {"state": "refused", "message": self.refused})
            ctx.request_stop(False, self.refused)
            return
        ctx.log.info(
            "roadmap_" + loaded.origin,
            file=str(loaded.path),
            nodes=loaded.graph.number_of_nodes(),
            edges=loaded.graph.number_of_edges(),
            message=loaded.message,
        )
        # Iterations bound every search; the wall-clock cap only when paced to real time.
        cap = self.spec.rrt_max_time_s if ctx.paced else None
        budget = RRTBudget(
            max_iterations=self.spec.rrt_max_iterations, max_time_s=cap, step=self.spec.rrt_step_m
        )
        self.planner = GraphPlanner(
            loaded.graph,
            self.collision,
            ctx.rng,
            rrt_budget=budget,
            insert_spacing=self.spec.learn_spacing_m,
            detour_budget=RRTBudget(max_iterations=2000, max_time_s=None if cap is None else 0.5),
            refine_budget=RRTBudget(max_iterations=1500, max_time_s=None if cap is None else 0.25),
            stretch=self.spec.stretch,
        )
        self.roadmap_origin = loaded.origin
        ctx.bb.set(
            "planner/status",
            {
                "state": "ready",
                "roadmap": str(loaded.path),
                "origin": loaded.origin,
                "message": loaded.message,
            },
        )

    # --- events ---------------------------------------------------------------------------

    def _on_goal(self, ctx: ActorContext, event: Event, belief: Array | None) -> None:
        self.counters.goals += 1
        if self._goal is not None:
            self._end_goal(ctx, "goal_aborted", "replaced by a new goal", belief)
        try:
            goal = np.array([float(event.data["x"]), float(event.data["y"])])
        except (KeyError, TypeError, ValueError):
            self._answer(ctx, event, "goal_refused", "a goal needs numbers x and y, metres")
            self.counters.refused += 1
            return
        reason = self.refusal(goal)
        if reason is not None:
            self.counters.refused += 1
            ctx.log.warning("goal_refused", x=float(goal[0]), y=float(goal[1]), reason=reason)
            self._answer(ctx, event, "goal_refused", reason)
            return
        yaw = event.data.get("yaw")
        if yaw is not None:
            try:
                yaw = float(yaw)
            except (TypeError, ValueError):
                yaw = math.nan
            if not math.isfinite(yaw):
                self._answer(ctx, event, "goal_refused", "yaw must be a finite number, rad")
                return
            yaw = wrap_angle(yaw)
        self._goal = _Goal(event.id, goal, event, ctx.now, yaw)
        ctx.bb.set("planner/goal", {"event": event, "xy": goal.copy(), "started": ctx.now})
        ctx.log.info(
            "goal_accepted",
            x=round(float(goal[0]), 3),
            y=round(float(goal[1]), 3),
            goal_id=event.id,
        )
        self._plan(ctx, belief, parent=event)

    def _on_cancel(self, ctx: ActorContext, event: Event) -> None:
        goal = self._goal
        wanted = event.data.get("goal_id")
        if goal is not None and (wanted is None or wanted == goal.id):
            self._end_goal(ctx, "goal_aborted", "cancelled", self._belief(ctx))

    def _on_blocked(self, ctx: ActorContext, event: Event, belief: Array | None) -> None:
        self.counters.blocked_events += 1
        goal = self._goal
        if goal is None or event.data.get("path_id", self._path_id) != self._path_id:
            return  # no goal any more, or about a path already replaced
        assert self.planner is not None
        points = np.asarray(event.data.get("points", []), dtype=float).reshape(-1, 2)
        if len(points) == 0:
            return
        near_goal = np.linalg.norm(points - goal.xy, axis=1) < self.collision.clearance
        self._remember_obstacles(ctx, points[~near_goal] if near_goal.any() else points)
        if near_goal.any():
            # A person may just be passing; something still there after a while stays.
            goal.occupied_since = ctx.now if goal.occupied_since is None else goal.occupied_since
            if ctx.now - goal.occupied_since >= GOAL_OCCUPIED_S:
                self._end_goal(
                    ctx,
                    "goal_unreachable",
                    f"an obstacle that is not in the map has sat on the goal for "
                    f"{ctx.now - goal.occupied_since:.1f} s",
                    belief,
                    parent=event,
                )
                return
        # a box stays; a person standing in the way will move on: a shorter penalty
        person = event.data.get("kind") == "person"
        hold = self.spec.person_block_s if person else self.spec.block_s
        until = ctx.now + hold
        blocked = self.planner.block_edges_near(points, self.spec.block_radius_m, until)
        ctx.log.info("path_blocked", points=len(points), edges=blocked, until=round(until, 3))
        if person and belief is not None and self._wait_for_person(ctx, goal, belief, points):
            return
        self.counters.replans += 1
        began = time.perf_counter()
        if self._plan(ctx, belief, parent=event, replan=True):
            self.replan_latency_s.add(ctx.now - event.stamp)
            self.replan_wall_ms.add((time.perf_counter() - began) * 1e3)

    def _after_waiting(self, ctx: ActorContext, goal: _Goal, belief: Array) -> None:
        """person_block_s after a declined detour: if the robot has moved on along its path
        (the person let it pass), nothing to do; else, while the wait so far is shorter than
        the detour would take (``wait_budget_s``: its extra length at DETOUR_SPEED_M_S),
        wait on, looking again every person_block_s; then block the edges again and take
        the detour. Waiting as long as the detour costs and no longer is at most twice the
        better choice, however long the person stays (the ski-rental rule); a fixed 6 s
        sent the robot on an 11 m detour round the flat for someone resting 6 s at the end
        of their walk."""
        assert self.planner is not None and self._path is not None and goal.declined is not None
        _, remaining, points = goal.declined
        goal.declined = None
        if remaining - _remaining_length(self._path, belief) > MOVED_ON_M:
            return
        waited = ctx.now - (goal.person_since if goal.person_since is not None else ctx.now)
        if waited < goal.wait_budget_s:
            goal.declined = (ctx.now, remaining, points)
            ctx.log.info("detour_still_declined", waited_s=round(waited, 3),
                         budget_s=round(goal.wait_budget_s, 3))
            return
        until = ctx.now + self.spec.person_block_s
        self.planner.block_edges_near(points, self.spec.block_radius_m, until)
        goal.person_since = -math.inf  # no more waiting for this goal
        ctx.log.info("detour_taken", waited_s=round(waited, 3))
        self.counters.replans += 1
        self._plan(ctx, belief, parent=goal.event, replan=True)

    def _wait_for_person(
        self, ctx: ActorContext, goal: _Goal, belief: Array, points: Points2
    ) -> bool:
        """Whether to keep the path a person blocks and wait (the band and the controller
        hold while the person is in the way) instead of taking the detour: when driving the
        detour's extra length would take longer than the person is expected to block the
        way (``person_block_s`` at DETOUR_SPEED_M_S), and the person has not blocked this
        goal for longer than the detour costs (or twice person_block_s) already. Every
        ``person_block_s`` the planner looks again by itself (:meth:`_after_waiting`)."""
        assert self.planner is not None
        if goal.person_since is None:
            goal.person_since = ctx.now
        budget = max(2.0 * self.spec.person_block_s, goal.wait_budget_s)
        if ctx.now - goal.person_since > budget or self._path is None:
            return False
        try:
            detour = self._plan_from(belief, goal.xy, ctx.now)
        except PlanningError:
            return True  # nothing else goes there: wait for the person
        remaining = _remaining_length(self._path, belief)
        extra = detour.length - remaining
        if extra <= DETOUR_SPEED_M_S * self.spec.person_block_s:
            return False
        self.counters.person_waits += 1
        goal.wait_budget_s = max(self.spec.person_block_s, extra / DETOUR_SPEED_M_S)
        goal.declined = (ctx.now, remaining, points)
        ctx.log.info("detour_declined", extra_m=round(extra, 3), remaining_m=round(remaining, 3),
                     waiting_s=round(ctx.now - goal.person_since, 3))
        return True

    # --- planning -------------------------------------------------------------------------

    def refusal(self, goal: Array) -> str | None:
        """Why a goal (2,) metres, world, is refused, or None if it may be planned to."""
        collision = self.collision
        if not np.all(np.isfinite(goal)):
            return "goal coordinates must be finite"
        if not collision.inside(goal)[0]:
            b = collision.bounds
            return (
                f"goal ({goal[0]:.3f}, {goal[1]:.3f}) m is outside the map "
                f"[{b[0]:.2f}, {b[2]:.2f}] x [{b[1]:.2f}, {b[3]:.2f}] m"
            )
        if not collision.points_free(goal)[0]:
            distance = float(collision.distance(goal)[0])
            return (
                f"goal ({goal[0]:.3f}, {goal[1]:.3f}) m is {distance:.3f} m from a map "
                f"obstacle; the robot needs {collision.clearance:.3f} m"
            )
        return None

    def _plan(
        self, ctx: ActorContext, belief: Array | None, parent: Event, replan: bool = False
    ) -> bool:
        """Plan from the belief to the current goal; write the path or end the goal."""
        assert self.planner is not None and self._goal is not None
        goal = self._goal
        if belief is None:
            self._end_goal(
                ctx, "goal_unreachable", "no belief of the robot's pose yet", None, parent=parent
            )
            return False
        nodes_before = self.planner.graph.number_of_nodes()
        try:
            result = self._plan_from(belief, goal.xy, ctx.now)
        except (GoalOutsideMap, GoalOccupied) as error:  # pragma: no cover - refused earlier
            self._end_goal(ctx, "goal_refused", str(error), belief, parent=parent)
            return False
        except PlanningError as error:
            self._end_goal(ctx, "goal_unreachable", str(error), belief, parent=parent)
            self._publish_stats(ctx)
            return False
        if result.used_rrt or self.planner.graph.number_of_nodes() != nodes_before:
            self._graph_changed(ctx)
        self._path_id += 1
        path = np.asarray(result.path, dtype=float)
        self._path = path
        ctx.bb.update(
            {
                "path/points": path,
                "path/goal": goal.xy.copy(),
                "path/heading": goal.yaw,
                "path/id": self._path_id,
                "goal/current": goal.xy.copy(),
            }
        )
        ctx.bb.post(
            "path_planned",
            {
                "goal_id": goal.id,
                "path_id": self._path_id,
                "goal": goal.xy.tolist(),
                "length_m": round(result.length, 4),
                "points": len(path),
                "used_rrt": result.used_rrt,
                "replan": replan,
                "through_blocked": result.through_blocked,
            },
            parent=parent,
        )
        ctx.log.info(
            "path_planned",
            path_id=self._path_id,
            length_m=round(result.length, 3),
            used_rrt=result.used_rrt,
            replan=replan,
            through_blocked=result.through_blocked,
        )
        self._publish_stats(ctx)
        return True

    def _plan_from(self, start: Array, goal: Array, now: float) -> PlanResult:
        """GraphPlanner.plan; a start that drifted into a wall's clearance plans from the
        nearest roadmap node in sight and prepends the start."""
        assert self.planner is not None
        try:
            return self.planner.plan(start, goal, now)
        except StartOccupied:
            node = self.planner.reachable_node(start, clearance=0.0)
            if node is None:
                raise
            data = self.planner.graph.nodes[node]
            escape = np.array([data["x"], data["y"]])
            result = self.planner.plan(escape, goal, now)
            return PlanResult(
                np.vstack([start, result.path]),
                result.used_rrt,
                result.nodes_added,
                result.through_blocked,
            )

    def _end_goal(
        self,
        ctx: ActorContext,
        kind: str,
        reason: str,
        belief: Array | None,
        parent: Event | None = None,
    ) -> None:
        goal = self._goal
        assert goal is not None
        self._goal = None
        counter = {
            "goal_reached": "reached",
            "goal_unreachable": "unreachable",
            "goal_refused": "refused",
            "goal_aborted": "aborted",
        }[kind]
        setattr(self.counters, counter, getattr(self.counters, counter) + 1)
        ctx.bb.update(
            {
                "path/points": np.empty((0, 2)),
                "path/goal": None,
                "goal/current": None,
                "planner/goal": None,
                "path/heading": None,
            }
        )
        data: dict[str, Any] = {"reason": reason, "duration_s": round(ctx.now - goal.started, 4)}
        if belief is not None:
            data["belief"] = [round(float(v), 4) for v in belief]
        self._answer(ctx, goal.event, kind, reason, data, parent=parent)
        log = ctx.log.info if kind in ("goal_reached", "goal_aborted") else ctx.log.warning
        log(kind, goal_id=goal.id, reason=reason)
        self._learn(ctx)

    def _answer(
        self,
        ctx: ActorContext,
        goal_event: Event,
        kind: str,
        reason: str,
        data: dict[str, Any] | None = None,
        parent: Event | None = None,
    ) -> None:
        payload = {
            "goal_id": goal_event.id,
            "x": goal_event.data.get("x"),
            "y": goal_event.data.get("y"),
            "reason": reason,
            **(data or {}),
        }
        ctx.bb.post(kind, payload, parent=parent or goal_event)

    # --- learning and the graph -----------------------------------------------------------

    def _reached(self, ctx: ActorContext, goal: _Goal, belief: Array) -> bool:
        """Within ``goal_tolerance_m``; a goal with a heading also needs the controller's
        docking to have stood the base on it (within DOCK_TOLERANCE_M and _RAD)."""
        distance = float(np.linalg.norm(belief - goal.xy))
        if goal.yaw is None:
            return distance <= self.spec.goal_tolerance_m
        estimate = ctx.bb.get("belief/pose", None)
        yaw = float(estimate.pose[2])
        return (distance <= DOCK_TOLERANCE_M + 0.005
                and abs(wrap_angle(yaw - goal.yaw)) <= DOCK_TOLERANCE_RAD + 0.01)

    def _belief(self, ctx: ActorContext) -> Array | None:
        estimate = ctx.bb.get("belief/pose", None)
        return None if estimate is None else np.asarray(estimate.pose[:2], dtype=float)

    def _record(self, belief: Array) -> None:
        if not self._trail or np.linalg.norm(belief - self._trail[-1]) >= TRAIL_STEP_M:
            self._trail.append(belief.copy())

    def _learn(self, ctx: ActorContext) -> None:
        """Learn the recorded belief positions into G_B and save it if it grew."""
        self._last_learn = ctx.now
        if self.planner is None or len(self._trail) < 2:
            return
        trail: Points2 = np.vstack(self._trail)
        self._trail = [self._trail[-1]]  # the next stretch continues from here
        nodes, edges = self.planner.learn(trail, self.spec.learn_spacing_m)
        self.counters.edges_learned += edges
        if nodes or edges:
            ctx.log.info(
                "path_learned",
                poses=len(trail),
                nodes=nodes,
                edges=edges,
                components=self.planner.components(),
            )
            self._graph_changed(ctx)
            self._publish_stats(ctx)
        else:
            self._dirty = True  # traversal counts were learned: saved at teardown

    def _consolidate(self, ctx: ActorContext) -> None:
        """Merge near-duplicate nodes and drop redundant edges of the learned graph."""
        assert self.planner is not None
        self._last_consolidate = ctx.now
        self._changes_since_consolidate = 0
        graph = self.planner.graph
        before = (graph.number_of_nodes(), graph.number_of_edges())
        began = time.perf_counter()
        done = self.planner.consolidate(self.spec.merge_distance_m)
        ctx.log.info(
            "roadmap_consolidated",
            nodes=f"{before[0]}->{graph.number_of_nodes()}",
            edges=f"{before[1]}->{graph.number_of_edges()}",
            merged=done.nodes_merged,
            dropped_edges=done.edges_dropped,
            wall_ms=round((time.perf_counter() - began) * 1e3, 1),
        )
        self._graph_changed(ctx, count=False)
        self._publish_stats(ctx)

    def _improve(self, ctx: ActorContext, belief: Array | None) -> None:
        """One deferred refinement; replan the current goal when the graph got a shorter way."""
        assert self.planner is not None
        self._last_improve = ctx.now
        if not self.planner.pending_refinements:
            return
        if not self.planner.improve():
            return
        self._graph_changed(ctx)
        if self._goal is not None and belief is not None:
            self._plan(ctx, belief, parent=self._goal.event, replan=True)

    def _remember_obstacles(self, ctx: ActorContext, points: Points2) -> None:
        """Keep the cells of laser points the map lacks; publish their centres."""
        cells = self._obstacle_cells
        before = len(cells)
        for key in map(tuple, np.floor(points / OBSTACLE_CELL_M).astype(int).tolist()):
            cells[key] = cells.get(key, 0) + 1  # bounded: one entry per cell of the map
        if len(cells) != before:
            centres = (np.array(list(cells), dtype=float) + 0.5) * OBSTACLE_CELL_M
            ctx.bb.set("planner/obstacles", centres.reshape(-1, 2))

    def _graph_changed(self, ctx: ActorContext, count: bool = True) -> None:
        self._changes_since_consolidate += int(count)
        self._dirty = True
        self._save(ctx)
        self._publish_graph(ctx)

    def _save(self, ctx: ActorContext) -> None:
        assert self.planner is not None
        try:
            self.store.save(self.planner.graph)
        except OSError as error:
            self.counters.save_errors += 1
            self.save_failure = {"file": str(self.store.path), "error": os_error_text(error)}
            ctx.log.error("roadmap_save_failed", **self.save_failure)
            return
        self._dirty = False
        self.save_failure = None
        self.counters.saves += 1

    def unsaved(self) -> dict[str, str] | None:
        """``{"file", "error"}`` when the run ends with learning that could not be saved."""
        return self.save_failure if self._dirty else None

    def _publish_graph(self, ctx: ActorContext) -> None:
        assert self.planner is not None
        graph = self.planner.graph
        ids, xy = node_positions(graph)
        row = {node: index for index, node in enumerate(ids)}
        edges = np.array([(row[u], row[v]) for u, v in graph.edges], dtype=np.int64).reshape(-1, 2)
        attributes = {
            "nodes": xy,
            "edges": edges,
            "components": self.planner.components(),
            "clearance": self.collision.clearance,
            "map_key": self.store.key,
            "file": str(self.store.path),
        }
        if ctx.bb.has(f"node/{FREESPACE_NODE}"):
            ctx.bb.set_attributes(FREESPACE_NODE, attributes)
        else:
            ctx.bb.add_node(FREESPACE_NODE, NodeType.FREESPACE, "world", None, attributes)

    def stats(self) -> dict[str, Any]:
        """The report's ``planner`` block (without the band's counters)."""
        planner = self.planner
        latency = self.replan_latency_s
        counters = self.counters
        block: dict[str, Any] = {
            "roadmap": str(self.store.path),
            "roadmap_origin": self.roadmap_origin,
            "save_errors": self.counters.save_errors,
            "unsaved": self.unsaved(),
            "refused": self.refused,
            "goals": counters.goals,
            "goals_reached": counters.reached,
            "goals_refused": counters.refused,
            "goals_unreachable": counters.unreachable,
            "goals_aborted": counters.aborted,
            "path_blocked_events": counters.blocked_events,
            "replans": counters.replans,
            "person_waits": counters.person_waits,
            "replan_latency_s_max": _round(latency.max(), 6),
            "replan_latency_s_mean": _round(latency.mean(), 6),
            "replan_wall_ms_max": _round(self.replan_wall_ms.max(), 3),
        }
        if planner is not None:
            block.update(
                {
                    "queries": planner.stats.queries,
                    "rrt_calls": planner.stats.rrt_calls,
                    "rrt_failures": planner.stats.rrt_failures,
                    "nodes_added_by_rrt": planner.stats.nodes_added,
                    "nodes_learned": planner.stats.nodes_learned,
                    "edges_learned": self.counters.edges_learned,
                    "rrt_detours": planner.stats.detours,
                    "rrt_refinements": planner.stats.refinements,
                    "rrt_refinements_inserted": planner.stats.refinements_inserted,
                    "consolidations": planner.stats.consolidations,
                    "nodes_merged": planner.stats.nodes_merged,
                    "edges_pruned": planner.stats.edges_pruned,
                    "obstacle_cells": len(self._obstacle_cells),
                    "graph_nodes": planner.graph.number_of_nodes(),
                    "graph_edges": planner.graph.number_of_edges(),
                    "graph_components": planner.components(),
                }
            )
        return block

    def _publish_stats(self, ctx: ActorContext) -> None:
        ctx.bb.set("planner/stats", self.stats())


def _round(value: float | None, digits: int) -> float | None:
    return None if value is None else round(value, digits)

"""The `controller` actor: the single writer of the base velocity command ``cmd/base``.

Whatever drives the base goes through here, so one place can stop it. In order of
precedence each tick:

1. a ``stop`` event halts the base until ``resume``;
2. the task's tele-operation command (``task/teleop``, open-loop drive tasks) is forwarded;
3. otherwise a path is followed with the paper's eq. 1 (:class:`robocog.navigation.controller.
   PathController`) on the belief (``belief/pose``). The path is the elastic band
   (``band/nodes``, (N, 2) world, written by the band actor) when it is present, newer
   than the task's route and fresh; else the task's route (``task/route``, a
   :class:`RouteRequest`), consumed monotonically by :class:`robocog.navigation.route.RouteProgress`
   so that a route looping through the same rooms is followed pass by pass.

While the localizer is not confident (``belief/status``: converging, or lost) the base is
held still: driving on an unconverged belief would be driving blind. So it is while the laser
is stale (its latest scan older than ``SCAN_STALE_PERIODS`` laser periods: no scans, or a
driver repeating an old one): the controller posts ``scan_stale`` ``{scan_stamp}`` and
commands zero at its first tick after, and ``scan_fresh`` when scans come back. The base
translates along the path (omnidirectional following, within 90 deg of its heading:
``OMNI_CONE``); the advance speed is scaled down, and stopped, by what the laser sees in the
direction of travel (free travel of the robot's disc that way,
:func:`robocog.navigation.controller.front_distance` on the rotated returns). Returns the map does not explain (people,
unmodeled boxes: farther than ``UNMODELED_M`` from every wall face, placed by the belief)
get a wider berth, a corridor ``PERSON_MARGIN_M`` wider each side and earlier stopping,
so the robot stops before it stands in a crossing person's way; what it would only pass
beside (outside its own disc) slows it but does not stop it. People here are polite:
one whose next step would touch the robot waits. A robot stopped within that reach would
wait for the person forever; so after ``BACKOFF_AFTER_S`` blocked, the robot backs off a
little along its heading (if the laser shows the sides behind it clear, and neither the map's
walls nor the returns it saw there lately stand behind it), or, the way back closed, steps out
toward the way with the most room (:mod:`robocog.navigation.escape`), then resumes.

Along the band, the crossing policy (:mod:`robocog.navigation.crossing`) looks at the
tracker's moving tracks (``people/tracks``): it slows or stops the advance while someone will
cross the path ahead (mode ``waiting``), keeps the pace of someone walking ahead, and steps
the base aside (``giving_way``, a velocity in any direction: the base is omnidirectional)
from someone who would walk into it even if it stood still, unless driving its path on
carries it out of their way; cornered, it stands. Waiting for
a person does not count toward the back-off, which is for the laser's own stop. Cornered,
the base turns on the spot toward a way out the laser cannot see yet (behind it).

Keys written: ``cmd/base`` (:class:`Twist`), ``controller/state`` (mode string: idle,
stopped, teleop, no_scan, holding, following, blocked, waiting, giving_way, backing_off, arrived) and
``controller/status`` (which path, progress, whether its goal is reached, back-offs).

Long: the precedence above and the laser's safety checks on every command are one tick's
decision and read best in one place; the geometry lives in robocog.navigation.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from actors.runtime import Actor, ActorContext
from robocog.keys import CONTROL
from robocog.mapping.segment_grid import SegmentGrid
from robocog.navigation.crossing import CrossingConfig, CrossingDecision, decide, unseen
from robocog.navigation.escape import (
    ObstacleMemory,
    choose_escape,
    escape_room,
    in_blind_sector,
    room_toward,
)
from robocog.geometry import (
    apply_transform,
    point_segment_distance,
    pose2_to_matrix,
    segment_samples,
)
from robocog.messages import Scan, Twist
from robocog.navigation.controller import (
    DOCK_RADIUS_M,
    ControllerConfig,
    PathController,
    dock_command,
    front_distance,
    goal_within_free_travel,
)
from robocog.navigation.route import RouteProgress
from robocog.scenario import Knowledge

BAND_FRESH_S = 1.0  # band nodes older than this (sim seconds) are not followed
SCAN_FRESH_S = 0.5  # without a scan this recent, the way ahead counts as blocked
SCAN_STALE_PERIODS = 2.0  # a scan older than this many laser periods: stop following
UNMODELED_M = 0.12  # a laser return farther than this from the map is an unmodeled obstacle
PERSON_MARGIN_M = 0.15  # extra corridor half-width for unmodeled obstacles
PERSON_STOP_M, PERSON_SLOW_M = 0.25, 0.9  # their stop and slow-down free-travel distances
BESIDE_MIN_SCALE = 0.3  # unmodeled returns the disc only passes beside slow it to this at most
DOCK_PERSON_M = 0.55  # docking holds while an unmodeled return is this close (m, base)
LOOKOUT_M = 1.6  # only returns this close are classified
BACKOFF_AFTER_S = 2.0  # blocked this long: back off
BACKOFF_SPEED = 0.15  # m/s, straight back
BACKOFF_S = 1.5  # for at most this long
BACKOFF_REAR_CLEAR_M = 0.35  # backing off needs this much free travel straight back
BACKOFF_WALL_START_M = 0.12  # ... and this much to the map's walls behind (the laser's blind side)
BACKOFF_WALL_STOP_M = 0.03  # ... and stops this short of them
MEMORY_REACH_M = 1.0  # unexplained returns this close are remembered for the blind sector
TRACKS_FRESH_S = 0.5  # people/tracks older than this are not used
TURN_GAIN = 1.5  # rad/s per rad of heading error, turning to look at a way out
ESCAPE_TURN_FACTOR = 0.0  # turning while stepping aside: off (see the note in _escape_twist)
OMNI_CONE = float(np.radians(60.0))  # translate along the path while it lies this near ahead
DIRECTION_STEP = 0.05  # rad: the safety check is cached per scan and per this much direction


@dataclass(frozen=True)
class RouteRequest:
    """A route for the controller to follow: what the task actor writes to ``task/route``.

    id: distinguishes successive routes. waypoints: (N >= 2, 2) metres, world, read-only.
    max_speed: advance speed cap, m/s. goal_tolerance: metres from the last waypoint.
    """

    id: int
    waypoints: NDArray[np.float64]
    max_speed: float
    goal_tolerance: float = 0.1


class ControllerActor(Actor):
    name = "controller"
    stage = CONTROL
    rate_hz = 20.0
    writes = ("cmd/base", "controller/*")
    reads = (
        "belief/pose",
        "belief/status",
        "laser/scan",
        "band/nodes",
        "task/route",
        "task/teleop",
        "people/tracks",
        "attr/map/*",
        "node/*", "tf/*",
        "path/heading",  # a goal with a final heading: dock to it
        "goal/current",
    )

    def __init__(self, scenario: Knowledge | None = None) -> None:
        robot = scenario.robot if scenario is not None else None
        base = ControllerConfig()
        if robot is not None:
            base = replace(
                base,
                max_speed=robot.max_speed,
                max_angular_speed=min(base.max_angular_speed, robot.max_turn),
                max_linear_acceleration=min(base.max_linear_acceleration, robot.max_accel),
                max_linear_deceleration=min(base.max_linear_deceleration, robot.max_accel),
                max_angular_acceleration=min(
                    base.max_angular_acceleration, robot.max_angular_accel
                ),
                # Stop well before a person's keep-out distance so nobody waits for anybody.
                safety_stop_distance=0.15,
                safety_slow_distance=0.6,
                omni_cone=OMNI_CONE,
            )
        self.base_config = base
        self.radius = robot.radius if robot is not None else 0.3
        laser_hz = robot.laser.rate_hz if robot is not None else 10.0
        self.scan_stale_s = SCAN_STALE_PERIODS / laser_hz
        self._scan_stale = False
        self._stopped = False
        self._events: Any = None
        self._controller = PathController(base)
        self._route: RouteRequest | None = None
        self._progress: RouteProgress | None = None
        self._source = ""
        self._base_T_laser: np.ndarray | None = None
        self._faces = np.zeros((0, 4))
        self._face_index: SegmentGrid | None = None
        self._blocked_since: float | None = None
        self._backoff_until: float | None = None
        self._backoff_way: float | None = None  # base-frame direction of a step out, None: straight back
        self._memory = ObstacleMemory()
        self._safety_cache: tuple[tuple[int, int], tuple[float, float, bool, float]] | None = None
        self.backoffs = 0
        fov_deg = robot.laser.fov_deg if robot is not None else 270.0
        self.crossing_config = CrossingConfig(
            robot_radius=self.radius,
            cruise_speed=min(0.5, base.max_speed),
            field_of_view=float(np.radians(fov_deg)),
        )
        self._crossing = "clear"
        self._escape: np.ndarray | None = None  # the last giving-way velocity, world
        self._points_base = np.zeros((0, 2))
        self.crossing_ticks: dict[str, int] = {}

    def setup(self, ctx: ActorContext) -> None:
        bb = ctx.bb
        self._events = bb.queue(["stop", "resume"])
        self._controller.reset()
        self._base_T_laser = np.asarray(bb.transform("base_link", "laser_link"))
        if bb.has("attr/map/faces"):
            self._faces = np.asarray(bb.get("attr/map/faces"), dtype=float).reshape(-1, 4)
            self._face_index = SegmentGrid(self._faces, cell_m=1.0)
        self._blocked_since = self._backoff_until = None

    def step(self, ctx: ActorContext) -> None:
        assert self._events is not None
        for event in self._events.drain():
            self._stopped = event.type == "stop"
        bb = ctx.bb
        teleop = bb.get("task/teleop", None)
        status: dict[str, Any] = {}
        if self._stopped:
            command, mode = Twist(), "stopped"
            self._controller.reset()
        elif teleop is not None:
            command, mode = teleop, "teleop"
        else:
            command, mode, status = self._follow(ctx)
        bb.update({"cmd/base": command, "controller/state": mode, "controller/status": status})

    def teardown(self, ctx: ActorContext) -> None:
        ctx.bb.set("cmd/base", Twist())
        if self._events is not None:
            self._events.close()

    # -- path following ---------------------------------------------------------------

    def _dock(self, ctx: ActorContext) -> tuple[Twist, str, dict[str, Any]] | None:
        """Near a goal with a heading (``path/heading``), stand on it: position and yaw at
        once (:func:`dock_command`); None when there is no such goal or it is not near.
        Holds still while a return the map does not explain (a person) is within
        DOCK_PERSON_M of the base."""
        bb = ctx.bb
        heading = bb.get("path/heading", None)
        goal = bb.get("goal/current", None)
        belief = bb.get("belief/pose", None)
        if heading is None or goal is None or belief is None:
            return None
        pose = np.asarray(belief.pose, dtype=float)
        if float(np.hypot(*(np.asarray(goal[:2]) - pose[:2]))) > DOCK_RADIUS_M:
            return None
        self._controller.reset()
        status = {"source": "dock", "heading": float(heading)}
        if self._person_near(ctx, pose):
            return Twist(), "blocked", {**status, "goal_reached": False}
        command, there = dock_command(pose, np.array([goal[0], goal[1], heading]))
        return command, "arrived" if there else "docking", {**status, "goal_reached": there}

    def _person_near(self, ctx: ActorContext, pose: NDArray[np.float64]) -> bool:
        scan: Scan | None = ctx.bb.get("laser/scan", None)
        if scan is None or self._base_T_laser is None:
            return False
        points = apply_transform(self._base_T_laser, scan.points())[:, :2]
        points = points[np.linalg.norm(points, axis=1) < DOCK_PERSON_M]
        if not len(points) or not self._faces.shape[0]:
            return bool(len(points))
        world = apply_transform(
            pose2_to_matrix(pose), np.column_stack([points, np.zeros(len(points))])
        )[:, :2]
        return bool((point_segment_distance(world, self._faces).min(axis=1) > UNMODELED_M).any())

    def _follow(self, ctx: ActorContext) -> tuple[Twist, str, dict[str, Any]]:
        docked = self._dock(ctx)
        if docked is not None:
            return docked
        bb = ctx.bb
        path, source, status = self._current_path(ctx)
        if path is None:
            self._controller.reset()
            return self._standing(ctx)
        if self._stale_scan(ctx):
            self._controller.reset()
            return Twist(), "no_scan", {**status, "waiting_for": "laser"}
        belief = bb.get("belief/pose", None)
        localization = bb.get("belief/status", None) or {}
        if belief is None or not localization.get("confident", True):
            self._controller.reset()
            return Twist(), "holding", {**status, "waiting_for": "localization"}
        pose = np.asarray(belief.pose, dtype=float)
        if self._progress is not None and source == "route":
            self._progress.update(pose)
            path = self._progress.remaining()
            status["progress_m"] = round(self._progress.s, 4)
            status["left_m"] = round(self._progress.left, 4)
        direction = self._controller.motion_direction(pose, path)
        clearance, scale, rear_clear, behind = self._safety_now(ctx, pose, direction)
        status["front_m"] = _rounded(clearance)
        moving = np.array([pose[0], pose[1], pose[2] + direction])  # yaw: the way it moves
        if scale < 1.0 and source == "band" and len(path) and goal_within_free_travel(
            moving, path[-1], clearance, self._controller.config.goal_tolerance
        ):
            # the goal is nearer than what stands beyond it: creep up to the plain safety stop
            scale = self._controller.safety_scale(clearance)
        status["backoffs"] = self.backoffs
        backoff = self._backing_off(ctx.now, scale, rear_clear, behind, pose, direction)
        if backoff is not None:
            self._controller.reset()
            status["goal_reached"] = False
            return backoff, "backing_off", status
        crossing = self._crossing_now(ctx, pose, path) if source == "band" else None
        if crossing is not None and crossing.mode != "clear":
            status["crossing"] = crossing.mode
            status["crossing_track"] = crossing.track_id
            if crossing.escape is not None:
                self._controller.reset()
                status["goal_reached"] = False
                return self._escape_twist(pose, crossing.escape), "giving_way", status
            if crossing.mode == "cornered" or crossing.turn is not None:
                # cornered, or waiting on someone's line with the way off it unseen: turn,
                # standing, toward a way the laser cannot see yet
                self._controller.reset()
                status["goal_reached"] = False
                return Twist(0.0, 0.0, self._turn_rate(pose, crossing.turn)), "waiting", status
        people_scale = 1.0 if crossing is None else crossing.scale
        twist = self._controller.command(pose, path, ctx.dt, speed_scale=scale * people_scale)
        progress = self._progress if source == "route" else None
        if self._controller.goal_reached and progress is not None and not progress.reaches_end():
            progress.pass_window_end()  # at a reversal of the route: on to the next leg
            self._controller.goal_reached = False
            twist = self._controller.command(pose, progress.remaining(), ctx.dt, speed_scale=scale)
        reached = self._controller.goal_reached and (
            source != "route" or (self._progress is not None and self._progress.reaches_end())
        )
        status["goal_reached"] = bool(reached)
        if reached:
            mode = "arrived"
        elif scale == 0.0:
            mode = "blocked"
        elif people_scale == 0.0:
            mode = "waiting"
        else:
            mode = "following"
        return Twist(twist.vx, twist.vy, twist.wz), mode, status

    def _stale_scan(self, ctx: ActorContext) -> bool:
        """Whether the latest scan is older than two laser periods; posts the transitions."""
        scan: Scan | None = ctx.bb.get("laser/scan", None)
        stale = scan is None or ctx.now - scan.stamp > self.scan_stale_s + 1e-9
        if stale != self._scan_stale:
            self._scan_stale = stale
            stamp = None if scan is None else round(float(scan.stamp), 6)
            if stale:
                ctx.log.warning("scan_stale", scan_stamp=stamp)
            ctx.bb.post("scan_stale" if stale else "scan_fresh", {"scan_stamp": stamp})
        return stale

    def _current_path(
        self, ctx: ActorContext
    ) -> tuple[NDArray[np.float64] | None, str, dict[str, Any]]:
        """The path to follow now, which source it is, and the status fields naming it."""
        bb = ctx.bb
        route: RouteRequest | None = bb.get("task/route", None)
        if route is not self._route:
            self._start_route(route)
        if bb.has("band/nodes"):
            band = bb.entry("band/nodes")
            newer = band.version > bb.key_version("task/route")
            nodes = np.asarray(band.value, dtype=float).reshape(-1, 2)
            if newer and ctx.now - band.stamp <= BAND_FRESH_S and nodes.shape[0] >= 1:
                self._use_source("band")
                return nodes, "band", {"source": "band", "version": band.version}
        if route is None:
            return None, "", {}
        self._use_source("route")
        return self._progress.remaining() if self._progress else None, "route", {
            "source": "route",
            "route_id": route.id,
        }

    def _start_route(self, route: RouteRequest | None) -> None:
        self._route = route
        self._progress = None if route is None else RouteProgress(route.waypoints)
        config = self.base_config
        if route is not None:
            config = replace(
                config,
                max_speed=min(route.max_speed, config.max_speed),
                goal_tolerance=route.goal_tolerance,
            )
        self._controller = PathController(config)

    def _use_source(self, source: str) -> None:
        if source != self._source:
            self._source = source
            self._controller.goal_reached = False

    def _safety_now(
        self, ctx: ActorContext, pose: NDArray[np.float64], direction: float = 0.0
    ) -> tuple[float, float, bool, float]:
        """:meth:`_safety` on the latest scan toward ``direction`` (radians, base frame: where
        the base translates), computed once per scan and direction step (the laser is slower).

        No scan, or none for ``SCAN_FRESH_S``: the way counts as blocked, both ways.
        """
        scan: Scan | None = ctx.bb.get("laser/scan", None)
        if scan is None or ctx.now - scan.stamp > SCAN_FRESH_S:
            return 0.0, 0.0, False, 0.0
        key = (ctx.bb.key_version("laser/scan"), int(round(direction / DIRECTION_STEP)))
        if self._safety_cache is not None and self._safety_cache[0] == key:
            return self._safety_cache[1]
        assert self._base_T_laser is not None
        if self._safety_cache is None or self._safety_cache[0][0] != key[0]:
            self._points_base = apply_transform(self._base_T_laser, scan.points())[:, :2]
            self._remember(ctx.now, pose)
        result = self._safety(self._points_base, pose, key[1] * DIRECTION_STEP)
        self._safety_cache = (key, result)
        return result

    def _safety(
        self, points: NDArray[np.float64], pose: NDArray[np.float64], direction: float = 0.0
    ) -> tuple[float, float, bool, float]:
        """Free travel (m) toward ``direction``, the speed scale, whether the laser shows room
        to back off, and the free travel (m) straight back to the map's walls.

        points: (K, 2) laser returns in the base frame; pose: the belief (3,), world;
        direction: radians, base frame, where the base translates (0: straight ahead).
        """
        c, s = np.cos(direction), np.sin(direction)
        along = points @ np.array([[c, -s], [s, c]])  # x along the direction of travel
        clearance = front_distance(along, self.radius)
        scale = self._controller.safety_scale(clearance)
        wide = self.radius + PERSON_MARGIN_M
        near = (along[:, 0] > 0.0) & (np.abs(along[:, 1]) < wide) & (along[:, 0] < LOOKOUT_M)
        candidates = points[near]
        faces = self._faces_near(pose) if self._faces.shape[0] else self._faces
        if candidates.shape[0] and self._faces.shape[0]:
            world = apply_transform(
                pose2_to_matrix(pose), np.column_stack([candidates, np.zeros(len(candidates))])
            )[:, :2]
            explained = (
                point_segment_distance(world, faces).min(axis=1) <= UNMODELED_M
                if faces.shape[0]
                else np.zeros(len(world), dtype=bool)
            )
            unexplained = along[near][~explained]
            # what the disc would hit gets the wider berth and the earlier stop; what it only
            # passes beside (the face of a box it drives along, 1-15 cm off) slows it, never
            # stops it: stopped by that, a base standing beside an unmodeled box could not
            # drive along it, and stood wedged by the box for minutes
            hit = np.abs(unexplained[:, 1]) < self.radius
            travel = front_distance(unexplained[hit], wide)
            beside = front_distance(unexplained[~hit], wide)
            person_scale = (travel - PERSON_STOP_M) / (PERSON_SLOW_M - PERSON_STOP_M)
            beside_scale = (beside - PERSON_STOP_M) / (PERSON_SLOW_M - PERSON_STOP_M)
            scale = min(scale, float(np.clip(person_scale, 0.0, 1.0)),
                        float(np.clip(beside_scale, BESIDE_MIN_SCALE, 1.0)))
            clearance = min(clearance, travel)
        # Backing off sweeps the disc straight back: mirror the scan and look ahead. The laser
        # is blind behind the base, so the map's walls there count too (a door jamb behind
        # the robot was backed into).
        rear = front_distance(points * np.array([-1.0, 1.0]), self.radius)
        behind = np.inf  # free travel straight back to the map's walls (known exactly)
        if faces.shape[0]:
            walls = _wall_points_in_base(faces, pose)
            if walls.shape[0]:
                behind = front_distance(walls * np.array([-1.0, 1.0]), self.radius)
        return clearance, scale, rear > BACKOFF_REAR_CLEAR_M, behind

    def _standing(self, ctx: ActorContext) -> tuple[Twist, str, dict[str, Any]]:
        """No path: stand, unless someone walks at the robot; then step out of their way."""
        belief = ctx.bb.get("belief/pose", None)
        localization = ctx.bb.get("belief/status", None) or {}
        if belief is None or not localization.get("confident", True):
            return Twist(), "idle", {}
        pose = np.asarray(belief.pose, dtype=float)
        self._safety_now(ctx, pose)  # refreshes the laser points in the base frame
        crossing = self._crossing_now(ctx, pose, pose[:2].reshape(1, 2))
        if crossing is not None and crossing.mode == "cornered" and crossing.turn is not None:
            status = {"crossing": crossing.mode, "crossing_track": crossing.track_id}
            return Twist(0.0, 0.0, self._turn_rate(pose, crossing.turn)), "waiting", status
        if crossing is None or crossing.escape is None:
            return Twist(), "idle", {}
        status = {"crossing": crossing.mode, "crossing_track": crossing.track_id}
        return self._escape_twist(pose, crossing.escape), "giving_way", status

    def _crossing_now(
        self, ctx: ActorContext, pose: NDArray[np.float64], path: NDArray[np.float64]
    ) -> CrossingDecision | None:
        """The crossing policy on the tracker's fresh tracks (None without any)."""
        bb = ctx.bb
        if not bb.has("people/tracks"):
            return None
        entry = bb.entry("people/tracks")
        if ctx.now - entry.stamp > TRACKS_FRESH_S or not entry.value:
            self._crossing = "clear"
            self._escape = None
            return None
        last = self._controller.last_command
        decision = decide(
            pose, path, list(entry.value), self._points_base, self.crossing_config,
            previous=self._crossing, previous_escape=self._escape,
            speed=float(np.hypot(last.vx, last.vy)),
        )
        self._crossing = decision.mode
        self._escape = decision.escape
        self.crossing_ticks[decision.mode] = self.crossing_ticks.get(decision.mode, 0) + 1
        return decision

    def _escape_twist(self, pose: NDArray[np.float64], escape: NDArray[np.float64]) -> Twist:
        """The base command for a world escape velocity (2,). Turning toward a way the
        laser cannot see while stepping there (``ESCAPE_TURN_FACTOR``) is off: in the
        apartment, a turn at 1 rad/s while sidestepping between a box and a person was
        followed by the localizer doubting and losing itself; stepping is limited to
        ``blind_room_m`` that way instead. The step slows and stops for what the laser sees
        that way, and the map's walls, as the advance along a path does."""
        speed = float(np.hypot(*escape))
        if speed > self.base_config.max_speed:
            escape = np.asarray(escape, dtype=float) * (self.base_config.max_speed / speed)
        c, s = np.cos(pose[2]), np.sin(pose[2])
        vx = float(c * escape[0] + s * escape[1])
        vy = float(-s * escape[0] + c * escape[1])
        # the laser's (and the map's) stop applies to a step aside as to the path: a step at
        # 0.6 m/s, kept while the crossing policy saw room, once ran the base into a wall
        points = np.vstack([self._points_base, self._walls_in_base(pose)])
        room = room_toward(points, float(np.arctan2(vy, vx)), self.radius)
        scale = self._controller.safety_scale(room)
        vx, vy = vx * scale, vy * scale
        wz = 0.0
        if unseen(float(pose[2]), escape, self.crossing_config):
            wz = ESCAPE_TURN_FACTOR * self._turn_rate(
                pose, float(np.arctan2(escape[1], escape[0]))
            )
        return Twist(vx, vy, wz)

    def _turn_rate(self, pose: NDArray[np.float64], heading: float | None) -> float:
        """Turn rate (rad/s) toward a world heading (0 without one), within the limits."""
        if heading is None:
            return 0.0
        error = float(np.arctan2(np.sin(heading - pose[2]), np.cos(heading - pose[2])))
        limit = self.base_config.max_angular_speed
        return float(np.clip(TURN_GAIN * error, -limit, limit))

    def _faces_near(self, pose: NDArray[np.float64]) -> NDArray[np.float64]:
        """The wall faces within reach of the lookout (those that can explain a return)."""
        reach = LOOKOUT_M + 0.2
        near = (
            self._face_index.near(pose[:2], reach)
            if self._face_index is not None
            else np.arange(self._faces.shape[0])
        )
        faces = self._faces[near]
        distance = point_segment_distance(pose[:2], faces)[0]
        return faces[distance < reach]

    def _remember(self, now: float, pose: NDArray[np.float64]) -> None:
        """Adds the scan's unexplained returns within MEMORY_REACH_M to the obstacle memory
        (world frame): what the base may back into once it no longer sees it."""
        points = self._points_base
        near = np.hypot(points[:, 0], points[:, 1]) < MEMORY_REACH_M
        if not np.any(near):
            self._memory.add(np.zeros((0, 2)), now, pose[:2])
            return
        world = apply_transform(
            pose2_to_matrix(pose), np.column_stack([points[near], np.zeros(int(near.sum()))])
        )[:, :2]
        faces = self._faces_near(pose) if self._faces.shape[0] else self._faces
        if faces.shape[0]:
            world = world[point_segment_distance(world, faces).min(axis=1) > UNMODELED_M]
        self._memory.add(world, now, pose[:2])

    def _unseen_points(self, now: float, pose: NDArray[np.float64]) -> NDArray[np.float64]:
        """What stands where the laser does not look (base frame, (M, 2)): the map's walls
        near the base and the remembered returns in the laser's blind sector."""
        remembered = _in_base(self._memory.recent(now), pose)
        cfg = self.crossing_config
        blind = in_blind_sector(
            np.arctan2(remembered[:, 1], remembered[:, 0]), cfg.field_of_view, cfg.blind_margin
        )
        return np.vstack([self._walls_in_base(pose), remembered[blind]])

    def _walls_in_base(self, pose: NDArray[np.float64]) -> NDArray[np.float64]:
        """The map's wall faces near the base, sampled, in the base frame ((M, 2) metres)."""
        if self._faces.shape[0] == 0:
            return np.zeros((0, 2))
        return _wall_points_in_base(self._faces_near(pose), pose)

    def _backing_off(
        self, now: float, scale: float, rear_clear: bool, behind: float,
        pose: NDArray[np.float64], direction: float,
    ) -> Twist | None:
        """The back-off command, if the base backs off now (else None): blocked for
        BACKOFF_AFTER_S, straight back when the laser shows the sides behind it clear and
        the map's walls and the remembered returns behind (where the laser is blind) leave
        BACKOFF_WALL_START_M; stopping BACKOFF_WALL_STOP_M short of them. With the way back
        closed, it steps out toward the way with the most room instead
        (:func:`robocog.navigation.escape.choose_escape`; an omnidirectional base wedged
        beside a box, with someone waiting for it, used to stand there for good)."""
        if self._backoff_until is not None:
            if now < self._backoff_until and self._backoff_room(now, pose, rear_clear, behind):
                return self._backoff_twist()
            self._backoff_until = None
            self._blocked_since = None
        if scale > 0.0:
            self._blocked_since = None
            return None
        if self._blocked_since is None:
            self._blocked_since = now
        if now - self._blocked_since < BACKOFF_AFTER_S:
            return None
        unseen_points = self._unseen_points(now, pose)
        if rear_clear and behind > BACKOFF_WALL_START_M and (
            escape_room(unseen_points * np.array([-1.0, 1.0]), self.radius) > BACKOFF_WALL_START_M
        ):
            self._backoff_way = None
        else:
            cfg = self.crossing_config
            choice = choose_escape(
                self._points_base, unseen_points, direction + np.pi, self.radius,
                cfg.field_of_view, cfg.blind_margin, BACKOFF_REAR_CLEAR_M,
            )
            if choice is None:
                return None
            self._backoff_way = choice[0]
        self._backoff_until = now + BACKOFF_S
        self.backoffs += 1
        return self._backoff_twist()

    def _backoff_room(
        self, now: float, pose: NDArray[np.float64], rear_clear: bool, behind: float
    ) -> bool:
        """Whether the back-off under way still has room to go on."""
        unseen_points = self._unseen_points(now, pose)
        if self._backoff_way is None:
            return rear_clear and behind > BACKOFF_WALL_STOP_M and (
                escape_room(unseen_points * np.array([-1.0, 1.0]), self.radius)
                > BACKOFF_WALL_STOP_M
            )
        points = np.vstack([self._points_base, unseen_points])
        return room_toward(points, self._backoff_way, self.radius) > BACKOFF_WALL_STOP_M

    def _backoff_twist(self) -> Twist:
        """Straight back at BACKOFF_SPEED, or along the step-out direction."""
        if self._backoff_way is None:
            return Twist(-BACKOFF_SPEED, 0.0, 0.0)
        return Twist(
            BACKOFF_SPEED * float(np.cos(self._backoff_way)),
            BACKOFF_SPEED * float(np.sin(self._backoff_way)), 0.0,
        )


def _rounded(value: float) -> float | None:
    return round(value, 4) if np.isfinite(value) else None


WALL_SAMPLE_M = 0.02  # wall faces are sampled this densely for the rear check


def _wall_points_in_base(
    faces: NDArray[np.float64], pose: NDArray[np.float64]
) -> NDArray[np.float64]:
    """Points every WALL_SAMPLE_M along wall faces (F, 4) world, in the base frame at pose
    (3,) (metres)."""
    if faces.shape[0] == 0:
        return np.zeros((0, 2))
    world, _ = segment_samples(faces[:, :2], faces[:, 2:], WALL_SAMPLE_M)
    return _in_base(world, pose)


def _in_base(world: NDArray[np.float64], pose: NDArray[np.float64]) -> NDArray[np.float64]:
    """World points (K, 2) in the base frame at pose (3,) (metres)."""
    c, s = np.cos(pose[2]), np.sin(pose[2])
    d = np.asarray(world, dtype=float).reshape(-1, 2) - pose[:2]
    return np.column_stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]])

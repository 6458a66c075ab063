"""The `band` actor: the planned path grounded in the laser field (paper 2.5, Quinlan & Khatib).

At its rate (>= 10 Hz) it takes the planner's ``path/points`` (a new version of it or of
``path/id`` restarts the band along it), the robot's belief and the latest ``laser/scan``,
whose returns are taken into the world through the InnerModel (``transform("world",
"laser_link", ...)``) once per scan, and relaxes :class:`robocog.navigation.band.ElasticBand`. The map's wall faces are passed
too, so the band keeps off walls the laser does not see at the moment (behind the robot).

Keys written: ``band/nodes`` (N, 2) metres world, ``nodes[0]`` the robot (empty when there is
no band: no path, or the goal reached), ``band/length`` metres, ``band/state`` (blocked,
reason, clearance, deformation, the path id it follows), ``band/stats`` (counters).

Events posted:

- ``path_blocked`` ``{points, reason, kind, path_id, min_clearance_m}`` when the band cannot keep
  clearance, or was dragged too far off the plan, *because of something the map lacks*: the
  points are the laser returns that are not explained by the map (farther than
  ``UNMODELED_M`` from every wall face) near the band. A band squeezed only by mapped walls
  (a narrow door the planner chose knowingly) is reported in ``band/state`` but not posted, so
  the planner is not sent away from the only door. At most one per path and one per
  ``blocked_holdoff_s``.
- ``band_deformed`` ``{deformation_m, path_id}`` each time the band's deformation rises above
  ``deformed_event_m`` (re-armed when it falls below half of it).

People: the tracker's moving tracks (``people/tracks``) are added to the laser field as rings
where each will be in 0.5 s, so the band bends around a person *and* where the person
is going; but not someone walking across the plan (more than ``CROSSING_ANGLE`` off its
direction where they are nearest to it, :func:`crossers`): their returns are left out of the
field, and the controller's crossing policy waits for them or passes. A band bent round a
crosser was pushed ahead of them and round the end of a pacing person's walk (1.5 m more in
the crowded flat), or toward another door and back (4 m), though a second later the plan was
free again. Unexplained returns seen in the last ``BEHIND_KEEP_S`` within ``BEHIND_REACH_M``
that the laser cannot see now (its blind sector behind, judged from the laser's own pose)
stay in the field: turning on the spot, the robot lost the person behind it, the band cut
through where they stood, and turning back brought them into view again.

A blocked band is posted only after ``BLOCKED_CONFIRM_S`` and only for what stands still
(:func:`static_blockers`): returns of someone walking, or who was seen walking and has stood
for less than ``STANDING_PERSON_S``, are left to the controller's crossing policy; and
only when those static returns lie on the plan itself (within the robot's radius plus
``STATIC_ON_PLAN_M``): a band squeezed onto a box beside the plan by a person walking past
is not a blocked path (the box did not move; the planner's path is as good as before). The
event's ``kind`` says ``"obstacle"`` or ``"person"`` (someone standing in the way for long),
and the planner's penalty depends on it.

Events handled: ``goal_reached`` and ``goal_aborted`` drop the band.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from actors.runtime import Actor, ActorContext
from robocog.keys import PLANNING
from robocog.navigation.band import BandConfig, BandState, ElasticBand
from robocog.navigation.escape import ObstacleMemory, in_blind_sector
from robocog.mapping.segment_grid import SegmentGrid
from robocog.geometry import Array, Points2, point_segment_distance
from robocog.scenario import Knowledge

UNMODELED_M = 0.12  # a laser return this far from every map face is something the map lacks
SCAN_MAX_AGE_S = 0.5  # an older scan is not used
BLOCK_POINTS = 60  # at most this many points ride on a path_blocked event
EMPTY = np.empty((0, 2))
TRACKS_MAX_AGE_S = 0.5  # older people/tracks are not used
PREDICT_S = (0.5,)  # a moving track's predicted positions the band keeps clear of
RING_POINTS = 12  # each predicted person is a ring of this many points
TRACK_MARGIN_M = 0.15  # a return this close to a track's disc belongs to it
MIN_BLOCK_POINTS = 3  # fewer unexplained returns are noise, not an obstacle
CROSSING_ANGLE = float(np.radians(50.0))  # a walk this far off the plan's direction crosses it
BLOCKED_CONFIRM_S = 1.0  # blocked this long before path_blocked is posted
STATIC_OBSTACLE_S = 3.0  # an object never seen walking blocks once it stood this long
STANDING_PERSON_S = 8.0  # someone seen walking blocks only after standing this long
STATIC_ON_PLAN_M = 0.1  # static returns this close to the robot's disc on the plan block it
SAME_PLACE_M = 0.6  # blockers this close to the last ones posted are the same place...
SAME_PLACE_S = 10.0  # ...and are not posted again this soon (the planner knows them)
BEHIND_KEEP_S = 5.0  # unexplained returns now in the laser's blind sector stay this long...
BEHIND_REACH_M = 1.5  # ...within this distance of the robot
VIEW_MARGIN = float(np.radians(5.0))  # a point this far inside the laser's view is surely seen


class BandActor(Actor):
    name = "band"
    stage = PLANNING
    writes = ("band/*",)
    reads = (
        "belief/pose", "laser/scan", "path/points", "path/id", "people/tracks", "node/*", "tf/*",
    )

    def __init__(self, scenario: Knowledge):
        spec = scenario.band
        self.spec = spec
        self.rate_hz = spec.rate_hz
        self.config = BandConfig(
            robot_radius=scenario.robot.radius,
            influence_distance=spec.influence_distance_m,
            max_deformation=spec.max_deformation_m,
        )
        self.faces = scenario.map.faces()
        self._face_index = SegmentGrid(self.faces, cell_m=1.0)
        self.band = ElasticBand(self.config)
        self.deformations = 0
        self.blocked_events = 0
        self.blocked_steps = 0
        self.max_deformation_m = 0.0
        self._path_version = -1
        self._path_id: int | None = None
        self._scan_stamp: float | None = None
        self._scan_world: Points2 = EMPTY
        self._last_blocked_post = -np.inf
        self._posted_for: int | None = None
        self._deformed_armed = True
        self._events: Any = None
        self._blocked_since: float | None = None
        self._last_place: np.ndarray | None = None
        self.blocks_by_people = 0  # band blocked steps whose blockers were all people
        self.field_of_view = float(np.radians(scenario.robot.laser.fov_deg))
        self._behind = ObstacleMemory(keep_s=BEHIND_KEEP_S, reach_m=BEHIND_REACH_M)
        self._behind_stamp: float | None = None

    def setup(self, ctx: ActorContext) -> None:
        self._events = ctx.bb.queue(["goal_reached", "goal_aborted"])
        self._path_version = -1  # (re)start from the planner's current path

    def step(self, ctx: ActorContext) -> None:
        bb = ctx.bb
        if self._events.drain():
            self._drop()
        # A replan may give the very same points (the only way): path/id still says "new".
        version = max(bb.key_version("path/points"), bb.key_version("path/id"))
        if version != self._path_version:
            self._path_version = version
            self._take_path(bb.get("path/points", EMPTY), bb.get("path/id", None))
        estimate = bb.get("belief/pose", None)
        if estimate is None or len(self.band.nodes) == 0:
            self._write(ctx, None)
            return
        robot = np.asarray(estimate.pose[:2], dtype=float)
        obstacles = self._laser_world(ctx)
        tracks = self._tracks(ctx)
        faces = self._faces_near(robot)
        behind = self._remembered_behind(ctx, np.asarray(estimate.pose, dtype=float),
                                         obstacles, tracks or [], faces)
        crossing = crossers(tracks or [], self.band.plan_from(robot))
        if crossing:
            obstacles = _off_tracks(obstacles, crossing)
        predicted = predicted_rings([t for t in tracks or [] if t not in crossing])
        field = np.vstack([obstacles, behind, predicted])
        state = self.band.update(robot, field, faces)
        self._write(ctx, state)
        if state.done:
            return
        self._check_deformation(ctx, state)
        if state.blocked:
            self.blocked_steps += 1
            if self._blocked_since is None:
                self._blocked_since = ctx.now
            if ctx.now - self._blocked_since >= BLOCKED_CONFIRM_S:
                self._maybe_post_blocked(ctx, state, obstacles, tracks)
        else:
            self._blocked_since = None

    def teardown(self, ctx: ActorContext) -> None:
        if self._events is not None:
            self._events.close()

    # --- inputs ---------------------------------------------------------------------------

    def _tracks(self, ctx: ActorContext) -> list[dict[str, Any]] | None:
        """The tracker's confirmed tracks, if fresh (``people/tracks``); None when no
        tracker writes them (or they are stale): then nothing is known to walk."""
        if not ctx.bb.has("people/tracks"):
            return None
        entry = ctx.bb.entry("people/tracks")
        if ctx.now - entry.stamp > TRACKS_MAX_AGE_S:
            return None
        return list(entry.value or [])

    def _take_path(self, points: Any, path_id: Any) -> None:
        path = np.asarray(points if points is not None else EMPTY, dtype=float).reshape(-1, 2)
        if len(path) < 2:
            self._drop()
            return
        self.band.set_path(path)
        self._path_id = None if path_id is None else int(path_id)
        self._deformed_armed = True

    def _drop(self) -> None:
        self.band.clear()
        self._path_id = None

    def _laser_world(self, ctx: ActorContext) -> Points2:
        """The latest scan's returns (K, 2) metres, world; transformed once per scan."""
        scan = ctx.bb.get("laser/scan", None)
        if scan is None or ctx.now - scan.stamp > SCAN_MAX_AGE_S:
            return EMPTY
        if scan.stamp != self._scan_stamp:
            self._scan_stamp = scan.stamp
            points = scan.points()
            self._scan_world = (
                ctx.bb.transform("world", "laser_link", points)[:, :2] if len(points) else EMPTY
            )
        return self._scan_world

    def _remembered_behind(
        self, ctx: ActorContext, pose: Array, laser: Points2, tracks: list[Any], faces: Points2
    ) -> Points2:
        """Unexplained returns (K, 2), world, seen in the last BEHIND_KEEP_S within
        BEHIND_REACH_M of the robot that now lie in the laser's blind sector, off every moving
        track (their rings stand for them). A robot turning on the spot toward its path lost
        sight of the person standing behind it: the band, relaxed without them, cut straight
        through where they stood, and turning back to follow it brought them into view
        again, a limit cycle that held the robot for minutes. ``faces``: :meth:`_faces_near`."""
        robot = pose[:2]
        world_T_laser = np.asarray(ctx.bb.transform("world", "laser_link"), dtype=float)
        origin = world_T_laser[:2, 3]
        yaw = float(np.arctan2(world_T_laser[1, 0], world_T_laser[0, 0]))

        def seen(points: Points2) -> NDArray[np.bool_]:
            """Surely in the laser's view now: bearing from the laser itself (it sits ahead of
            the base's centre, so from the centre a point 129 deg round is 143 deg round from
            the laser, out of its 270 deg) and VIEW_MARGIN inside the edge."""
            offset = points - origin
            c, s = np.cos(yaw), np.sin(yaw)
            bearing = np.arctan2(c * offset[:, 1] - s * offset[:, 0],
                                 c * offset[:, 0] + s * offset[:, 1])
            blind = in_blind_sector(bearing, self.field_of_view, VIEW_MARGIN)
            return ~np.asarray(blind, dtype=bool)

        if self._scan_stamp is not None and self._scan_stamp != self._behind_stamp:
            # what the laser surely looks at now is what this scan says; the rest is remembered
            self._behind_stamp = self._scan_stamp
            self._behind.forget(seen)
            near = EMPTY
            if len(laser):
                near = laser[np.linalg.norm(laser - robot, axis=1) < BEHIND_REACH_M]
            if len(near) and len(faces):
                near = near[point_segment_distance(near, faces).min(axis=1) > UNMODELED_M]
            self._behind.add(near, ctx.now, robot)
        remembered = self._behind.recent(ctx.now)
        if len(remembered) == 0:
            return EMPTY
        remembered = remembered[~seen(remembered)]
        moving = [t for t in tracks if t.get("moving")]
        if moving and len(remembered):
            remembered = _off_tracks(remembered, moving)
        return remembered

    def _faces_near(self, robot: Array) -> Points2:
        """Map wall faces in the grid cells within reach of the band (robot first, then its
        nodes): along the band, not in its bounding box, which for a band across a building
        holds hundreds of faces the band never comes near."""
        nodes = self.band.nodes
        points = np.vstack([robot, nodes]) if len(nodes) else robot.reshape(1, 2)
        reach = self.config.influence_distance
        if len(points) < 2:
            lo, hi = points.min(axis=0) - reach, points.max(axis=0) + reach
            _, near = self._face_index.candidates(lo.reshape(1, 2), hi.reshape(1, 2))
        else:
            _, near = self._face_index.corridor_candidates(points[:-1], points[1:], reach)
        return self.faces[np.unique(near)]

    # --- outputs --------------------------------------------------------------------------

    def _write(self, ctx: ActorContext, state: BandState | None) -> None:
        if state is None or state.done:
            nodes, length = EMPTY, 0.0
            summary: dict[str, Any] = {
                "active": False,
                "done": bool(state and state.done),
                "blocked": False,
                "path_id": self._path_id,
            }
        else:
            nodes, length = state.nodes, state.length
            summary = {
                "active": True,
                "done": False,
                "blocked": state.blocked,
                "reason": state.blocked_reason,
                "min_clearance_m": round(float(min(state.min_clearance, 1e3)), 4),
                "deformation_m": round(state.deformation, 4),
                "path_id": self._path_id,
            }
        ctx.bb.update(
            {
                "band/nodes": nodes,
                "band/length": round(float(length), 4),
                "band/state": summary,
                "band/stats": self.stats(),
            }
        )

    def stats(self) -> dict[str, Any]:
        return {
            "deformations": self.deformations,
            "blocked_events": self.blocked_events,
            "blocked_steps": self.blocked_steps,
            "max_deformation_m": round(self.max_deformation_m, 4),
            "blocked_by_people_steps": self.blocks_by_people,
            "reseeds": self.band.reseeds,
            "restores": self.band.restores,
        }

    def _check_deformation(self, ctx: ActorContext, state: BandState) -> None:
        self.max_deformation_m = max(self.max_deformation_m, state.deformation)
        threshold = self.spec.deformed_event_m
        if self._deformed_armed and state.deformation > threshold:
            self._deformed_armed = False
            self.deformations += 1
            ctx.bb.post(
                "band_deformed",
                {"deformation_m": round(state.deformation, 4), "path_id": self._path_id},
            )
        elif state.deformation < 0.5 * threshold:
            self._deformed_armed = True

    def _maybe_post_blocked(
        self, ctx: ActorContext, state: BandState, laser: Points2,
        tracks: list[dict[str, Any]] | None,
    ) -> None:
        if self._path_id is None or self._posted_for == self._path_id:
            return
        if ctx.now - self._last_blocked_post < self.spec.blocked_holdoff_s:
            return
        points = self.blocking_points(state, laser)
        if len(points) == 0:
            return  # squeezed by mapped walls only: the planner knows them
        points, kind = static_blockers(points, tracks)
        if len(points) < MIN_BLOCK_POINTS:
            self.blocks_by_people += 1
            return  # someone walking (or who just stopped): wait or pass, do not replan
        robot = state.nodes[0]
        plan = self.band.plan_from(robot)
        plan_segments = np.hstack([plan[:-1], plan[1:]])
        near_plan = point_segment_distance(points, plan_segments).min(axis=1) < (
            self.config.robot_radius + STATIC_ON_PLAN_M
        )
        if np.count_nonzero(near_plan) < MIN_BLOCK_POINTS:
            # the static things are off the plan: the band was squeezed onto them by someone
            # walking by (or is still bent around them); that is the crossing policy's case
            self.blocks_by_people += 1
            return
        centre = points.mean(axis=0)
        if (
            self._last_place is not None
            and np.linalg.norm(centre - self._last_place) < SAME_PLACE_M
            and ctx.now - self._last_blocked_post < SAME_PLACE_S
        ):
            return  # the planner was told of this place and chose this path anyway
        self._last_place = centre
        self._posted_for = self._path_id
        self._last_blocked_post = ctx.now
        self.blocked_events += 1
        ctx.bb.post(
            "path_blocked",
            {
                "points": np.round(points, 4).tolist(),
                "reason": state.blocked_reason,
                "kind": kind,
                "path_id": self._path_id,
                "min_clearance_m": round(float(state.min_clearance), 4),
                "deformation_m": round(state.deformation, 4),
            },
        )
        ctx.log.info(
            "path_blocked",
            reason=state.blocked_reason,
            kind=kind,
            points=len(points),
            at=[round(float(v), 2) for v in centre],
            path_id=self._path_id,
        )

    def blocking_points(self, state: BandState, laser: Points2) -> Points2:
        """Laser returns (K, 2) the map does not explain, near the band ahead of the robot.

        For a clearance block: within the robot radius plus a margin of the band; for a band
        dragged off the plan: within the influence distance of it.
        """
        if len(laser) == 0 or len(state.nodes) < 2:
            return EMPTY
        band = np.hstack([state.nodes[:-1], state.nodes[1:]])
        reach = (
            self.config.robot_radius + 0.15
            if state.blocked_reason == "clearance"
            else self.config.influence_distance
        )
        near = laser[point_segment_distance(laser, band).min(axis=1) < reach]
        if len(near) == 0:
            return EMPTY
        faces = self.faces
        unmodeled = near[point_segment_distance(near, faces).min(axis=1) > UNMODELED_M]
        if len(unmodeled) > BLOCK_POINTS:
            unmodeled = unmodeled[np.linspace(0, len(unmodeled) - 1, BLOCK_POINTS).astype(int)]
        return unmodeled


def _track_radius(track: dict[str, Any]) -> float:
    return float(np.clip(0.5 * float(track.get("width", 0.5)), 0.15, 0.35))


def crossers(tracks: list[dict[str, Any]], plan: Points2) -> list[dict[str, Any]]:
    """The moving tracks that walk across the plan (N, 2), world, where they are nearest to
    it: their velocity more than CROSSING_ANGLE off the plan's direction there."""
    plan = np.asarray(plan, dtype=float).reshape(-1, 2)
    if len(plan) < 2:
        return []
    segments = np.hstack([plan[:-1], plan[1:]])
    out = []
    for track in tracks:
        velocity = np.array([track["vx"], track["vy"]], dtype=float)
        speed = float(np.hypot(*velocity))
        if not track.get("moving") or speed < 1e-6:
            continue
        position = np.array([[track["x"], track["y"]]], dtype=float)
        nearest = int(np.argmin(point_segment_distance(position, segments)[0]))
        tangent = plan[nearest + 1] - plan[nearest]
        norm = float(np.hypot(*tangent))
        if norm < 1e-9:
            continue
        if abs(float(tangent @ velocity)) / (norm * speed) < np.cos(CROSSING_ANGLE):
            out.append(track)
    return out


def _off_tracks(points: Points2, tracks: list[dict[str, Any]]) -> Points2:
    """The points (K, 2) not on the discs (plus TRACK_MARGIN_M) of ``tracks``."""
    if len(points) == 0:
        return points
    centres = np.array([[t["x"], t["y"]] for t in tracks], dtype=float)
    reach = np.array([_track_radius(t) + TRACK_MARGIN_M for t in tracks])
    distance = np.linalg.norm(points[:, None, :] - centres[None, :, :], axis=-1)
    return points[np.all(distance > reach[None, :], axis=1)]


def predicted_rings(tracks: list[dict[str, Any]]) -> Points2:
    """Points (K, 2), world: rings where each moving track will be in PREDICT_S seconds."""
    rings = []
    angles = np.linspace(0.0, 2.0 * np.pi, RING_POINTS, endpoint=False)
    circle = np.column_stack([np.cos(angles), np.sin(angles)])
    for track in tracks:
        if not track.get("moving"):
            continue
        centre = np.array([track["x"], track["y"]], dtype=float)
        velocity = np.array([track["vx"], track["vy"]], dtype=float)
        for ahead in PREDICT_S:
            rings.append(centre + ahead * velocity + _track_radius(track) * circle)
    return np.vstack(rings) if rings else EMPTY


def static_blockers(
    points: Points2, tracks: list[dict[str, Any]] | None
) -> tuple[Points2, str]:
    """The blocking returns (K, 2) that are static obstacles, and what they are.

    A return on the disc of a track that walks, or that was seen walking and has stood for
    less than STANDING_PERSON_S, or of anything standing for less than STATIC_OBSTACLE_S,
    is dropped: that is for the controller to wait for, not for the planner to avoid. So
    is a return on no confirmed track: nothing is known to stand there yet (a person whose
    track was lost behind a door jamb is seen again as new returns; taken for a box, they
    sent the robot round the flat). What is left is ``"person"`` when a track seen walking
    (standing long, say in a door) holds some of it, else ``"obstacle"`` (a box, furniture
    the map lacks). ``tracks`` None (no tracker in the run): every return is an obstacle.
    """
    if len(points) == 0 or tracks is None:
        return points, "obstacle"
    if not tracks:
        return points[:0], "obstacle"
    centres = np.array([[t["x"], t["y"]] for t in tracks], dtype=float)
    # a person's disc; a thing never seen walking holds all of its cluster (a wide box)
    reach = np.array([
        (_track_radius(t) if t.get("moved") else 0.5 * float(t.get("width", 0.5)))
        + TRACK_MARGIN_M
        for t in tracks
    ])
    distance = np.linalg.norm(points[:, None, :] - centres[None, :, :], axis=-1)
    owner = np.where(distance <= reach[None, :], distance, np.inf)
    nearest = np.argmin(owner, axis=1)
    owned = np.isfinite(owner[np.arange(len(points)), nearest])
    keep = owned.copy()
    person = False
    for index, track in enumerate(tracks):
        mine = owned & (nearest == index)
        if not mine.any():
            continue
        standing = float(track.get("static_s", 0.0))
        if track.get("moving"):
            keep[mine] = False
        elif track.get("moved"):
            if standing < STANDING_PERSON_S:
                keep[mine] = False
            else:
                person = True
        elif standing < STATIC_OBSTACLE_S:
            keep[mine] = False
    return points[keep], "person" if person else "obstacle"

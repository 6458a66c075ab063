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

- ``path_blocked`` ``{points, reason, path_id, min_clearance_m}`` when the band cannot keep
  clearance, or was dragged too far off the plan, *because of something the map lacks*: the
  points are the laser returns that are not explained by the map (farther than
  ``UNMODELED_M`` from every wall face) near the band. A band squeezed only by mapped walls
  (a narrow door the planner chose knowingly) is reported in ``band/state`` but not posted, so
  the planner is not sent away from the only door. At most one per path and one per
  ``blocked_holdoff_s``.
- ``band_deformed`` ``{deformation_m, path_id}`` each time the band's deformation rises above
  ``deformed_event_m`` (re-armed when it falls below half of it).

Events handled: ``goal_reached`` and ``goal_aborted`` drop the band.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from actors.runtime import Actor, ActorContext
from robocog.navigation.band import BandConfig, BandState, ElasticBand
from robocog.localization.cgr import wall_faces
from robocog.geometry import Array, Points2, point_segment_distance
from robocog.scenario import Knowledge

UNMODELED_M = 0.12  # a laser return this far from every map face is something the map lacks
SCAN_MAX_AGE_S = 0.5  # an older scan is not used
BLOCK_POINTS = 60  # at most this many points ride on a path_blocked event
EMPTY = np.empty((0, 2))


class BandActor(Actor):
    name = "band"
    priority = 25  # after the localizer, before the planner (which answers path_blocked)
    writes = ("band/*",)
    reads = ("belief/pose", "laser/scan", "path/points", "path/id", "node/*", "tf/*")

    def __init__(self, scenario: Knowledge):
        spec = scenario.band
        self.spec = spec
        self.rate_hz = spec.rate_hz
        self.config = BandConfig(
            robot_radius=scenario.robot.radius,
            influence_distance=spec.influence_distance_m,
            max_deformation=spec.max_deformation_m,
        )
        self.faces = wall_faces(scenario.map.known_segments(), scenario.map.wall_thickness)
        self._face_lo = np.minimum(self.faces[:, :2], self.faces[:, 2:])
        self._face_hi = np.maximum(self.faces[:, :2], self.faces[:, 2:])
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
        state = self.band.update(robot, obstacles, self._faces_near(robot))
        self._write(ctx, state)
        if state.done:
            return
        self._check_deformation(ctx, state)
        if state.blocked:
            self.blocked_steps += 1
            self._maybe_post_blocked(ctx, state, obstacles)

    def teardown(self, ctx: ActorContext) -> None:
        if self._events is not None:
            self._events.close()

    # --- inputs ---------------------------------------------------------------------------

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

    def _faces_near(self, robot: Array) -> Points2:
        """Map wall faces whose box comes within reach of the band."""
        nodes = self.band.nodes
        points = np.vstack([nodes, robot]) if len(nodes) else robot.reshape(1, 2)
        reach = self.config.influence_distance
        lo, hi = points.min(axis=0) - reach, points.max(axis=0) + reach
        near = np.all(self._face_hi >= lo, axis=1) & np.all(self._face_lo <= hi, axis=1)
        return self.faces[near]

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

    def _maybe_post_blocked(self, ctx: ActorContext, state: BandState, laser: Points2) -> None:
        if self._path_id is None or self._posted_for == self._path_id:
            return
        if ctx.now - self._last_blocked_post < self.spec.blocked_holdoff_s:
            return
        points = self.blocking_points(state, laser)
        if len(points) == 0:
            return  # squeezed by mapped walls only: the planner knows them
        self._posted_for = self._path_id
        self._last_blocked_post = ctx.now
        self.blocked_events += 1
        ctx.bb.post(
            "path_blocked",
            {
                "points": np.round(points, 4).tolist(),
                "reason": state.blocked_reason,
                "path_id": self._path_id,
                "min_clearance_m": round(float(state.min_clearance), 4),
                "deformation_m": round(state.deformation, 4),
            },
        )
        ctx.log.info(
            "path_blocked", reason=state.blocked_reason, points=len(points), path_id=self._path_id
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

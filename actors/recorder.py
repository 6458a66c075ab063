"""The `recorder` actor: the blackboard, as Foxglove channels (``--record``, ``--foxglove``).

Evaluator side, like the evaluator: it is built from the knowledge *and* the world (the
boxes, the people's sizes), reads the truth (``truth/*``, under the run's ``read_truth``
grant), steers nothing and writes no key. It steps last at the driver's
rate and logs a channel only when its key's version moved, so a quiet key costs one integer
comparison per step; ``/tf`` (map -> odom -> base_link and the truth) goes out every step.
Static things (walls, boxes, the robot's fixed frames) are repeated every ``REPEAT_S`` sim
seconds so that a viewer that joins late, or seeks in the file, still sees them.
The messages themselves are built by :class:`robocog.recording.Recorder`.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from robocog.keys import EVALUATION
from actors.runtime import Actor, ActorContext
from robocog.geometry import compose2, relative2
from robocog.recording import (
    BASE_FRAME,
    MAP_FRAME,
    ODOM_FRAME,
    TRUTH_PREFIX,
    Recorder,
    transform,
    transform2,
)
from robocog.innermodel import RobotFrames
from robocog.scenario import Knowledge, World

REPEAT_S = 10.0  # sim seconds between repeats of the static channels
TRACKED_PEOPLE_KEY = "people/tracks"  # (N, >=2) x, y in the world, if a tracker writes it


class RecorderActor(Actor):
    name = "recorder"
    stage = EVALUATION  # after the evaluator and the arm recorder: this instant is on the board
    reads = (
        "truth/*",  # needs the run's READ_TRUTH grant, like the evaluator
        "tf/*", "odom/pose", "laser/scan", "belief/pose", "localizer/particles", "path/points",
        "band/nodes", "goal/current", "attr/freespace_base/*", "attr/freespace_arm/*",
        "camera/image", TRACKED_PEOPLE_KEY,
    )
    writes = ()

    def __init__(self, knowledge: Knowledge, world: World, frames: RobotFrames,
                 recorder: Recorder):
        self.frames = frames
        self.rate_hz = knowledge.sim.driver_hz
        self.recorder = recorder
        self.segments = np.asarray(knowledge.map.array(), dtype=float)
        self.wall = (knowledge.map.wall_thickness, knowledge.map.wall_height)
        self.boxes = [
            {"center": list(b.center), "size": list(b.size), "yaw": float(b.yaw),
             "height": float(b.height)}
            for b in world.boxes
        ]
        self.person_radius = [float(p.radius) for p in world.people]
        self._versions: dict[str, int] = {}
        self._map_T_odom = np.asarray(knowledge.robot.belief, dtype=float)
        self._fixed: list[tuple[str, str]] = []  # (parent, child) below base_link, not joints
        self._moving: list[tuple[str, str]] = []
        self._laser_frame = "laser_link"
        self._camera_frame = "camera_optical_frame"
        self._last_repeat = -np.inf
        self._events: Any = None

    def setup(self, ctx: ActorContext) -> None:
        self._events = ctx.bb.queue(None)
        self._fixed, self._moving = [], []
        for frame in self.frames.frames:  # parent before child
            if frame.name == BASE_FRAME:
                continue
            moving = frame.name in self.frames.joint_nodes
            (self._moving if moving else self._fixed).append((frame.parent, frame.name))
            if frame.node_type == "Laser":
                self._laser_frame = frame.name
        names = {child for _, child in self._fixed + self._moving}
        if self._laser_frame not in names:
            self._laser_frame = BASE_FRAME
        if self._camera_frame not in names:
            self._camera_frame = BASE_FRAME

    def _changed(self, ctx: ActorContext, key: str) -> bool:
        version = ctx.bb.key_version(key)
        if version == 0 or version == self._versions.get(key, 0):
            return False
        self._versions[key] = version
        return True

    def step(self, ctx: ActorContext) -> None:
        bb, t, rec = ctx.bb, ctx.now, self.recorder
        repeat = t - self._last_repeat >= REPEAT_S
        if repeat:
            self._last_repeat = t
            rec.walls(t, self.segments, *self.wall)
            rec.world_objects(t, self.boxes, bb.get("truth/target", None))
        elif self._changed(ctx, "truth/target"):
            rec.world_objects(t, self.boxes, bb.get("truth/target", None))
        belief_changed = self._changed(ctx, "belief/pose")
        if belief_changed:
            # map_T_odom = map_T_base(belief) * inverse(odom_T_base): the localizer's correction
            belief = bb.get("belief/pose")
            odom = bb.get("odom/pose", None)
            if odom is not None:
                self._map_T_odom = compose2(np.asarray(belief.pose), relative2(odom, np.zeros(3)))
            rec.belief_pose(belief.stamp, belief.pose, belief.cov)
        self._frames(ctx, repeat)
        if self._changed(ctx, "laser/scan"):
            scan = bb.get("laser/scan")
            rec.laser(scan.stamp, self._laser_frame, scan.ranges, scan.angles)
        if self._changed(ctx, "localizer/particles"):
            rec.particle_poses(t, bb.get("localizer/particles"))
        if self._changed(ctx, "path/points"):
            rec.path(t, bb.get("path/points"))
        if self._changed(ctx, "band/nodes"):
            rec.band_nodes(t, bb.get("band/nodes"))
        if self._changed(ctx, "goal/current"):
            goal = bb.get("goal/current")
            if goal is not None:
                rec.goal_pose(t, goal)
        if self._changed(ctx, "attr/freespace_base/edges"):
            rec.graph(t, bb.get("attr/freespace_base/nodes"), bb.get("attr/freespace_base/edges"))
        if self._changed(ctx, "attr/freespace_arm/nodes"):
            rec.grid(t, bb.get("attr/freespace_arm/nodes"))
        people = self._changed(ctx, "truth/people")
        if self._changed(ctx, TRACKED_PEOPLE_KEY) or people:
            rec.persons(t, bb.get("truth/people", None), self.person_radius,
                        _xy_rows(bb.get(TRACKED_PEOPLE_KEY, None)))
        if self._changed(ctx, "camera/image"):
            image = bb.get("camera/image")
            rec.camera(image.stamp, self._camera_frame, image.rgb, image.K)
        for event in self._events.drain():
            rec.event(event.stamp, event.type, event.source, event.data)

    def _frames(self, ctx: ActorContext, repeat: bool) -> None:
        bb, t = ctx.bb, ctx.now
        odom = bb.get("odom/pose", None)
        if odom is None:
            return
        batch = [
            transform2(t, MAP_FRAME, ODOM_FRAME, self._map_T_odom),
            transform2(t, ODOM_FRAME, BASE_FRAME, odom),
        ]
        truth = bb.get("truth/pose", None)
        if truth is not None:
            batch.append(transform2(t, MAP_FRAME, TRUTH_PREFIX + BASE_FRAME, truth))
        if self._changed(ctx, "truth/hand") or (repeat and bb.has("truth/hand")):
            hand = bb.get("truth/hand", None)
            if hand is not None:
                batch.append(transform(t, MAP_FRAME, TRUTH_PREFIX + "hand", np.asarray(hand)))
        if repeat:
            batch.extend(transform(t, p, c, bb.get(f"tf/{c}")) for p, c in self._fixed)
        for parent, child in self._moving:
            if self._changed(ctx, f"tf/{child}") or repeat:
                batch.append(transform(t, parent, child, bb.get(f"tf/{child}")))
        self.recorder.frames(t, batch)

    def teardown(self, ctx: ActorContext) -> None:
        if self._events is not None:
            self._events.close()
            self._events = None


def _xy_rows(value: Any) -> np.ndarray | None:
    """A tracker's people as (N, 2) x, y: an array, or a list of {x, y} mappings."""
    if value is None:
        return None
    if isinstance(value, np.ndarray):
        return value.reshape(len(value), -1)[:, :2] if len(value) else np.empty((0, 2))
    rows = [(float(v["x"]), float(v["y"])) for v in value if "x" in v and "y" in v]
    return np.asarray(rows, dtype=float).reshape(-1, 2)


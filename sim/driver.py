"""The `sim` actor: the door to the simulator, and the only actor that owns sensor keys.

It steps pybullet (through :class:`sim.world.SimWorld`) by exactly the ticks the
clock advanced since its previous step, applies the latest base and joint commands, and
publishes what a real robot's drivers would: odometry, laser scans, joint states, camera
images on request. Ground truth goes under ``truth/`` keys, which only the evaluator may
read (the blackboard refuses others).

Keys written: ``odom/pose`` (x, y, yaw in the odometry frame, integrated from noisy wheel
increments), ``laser/scan`` (:class:`robocog.messages.Scan`, at the laser's rate),
``joints/state`` (name -> measured angle, rad), ``camera/image``, the transforms of the
robot's movable joints in the InnerModel, and ``truth/*``.
Keys read: ``cmd/base`` (:class:`Twist`), ``cmd/joints/{head,arm,gripper}`` (name -> target
angle, rad, or finger opening, m).
Events handled: ``camera_request`` ``{width, height, fov_deg, roi?}`` (render the head
camera at the next step; ``roi`` [u0, v0, u1, v1] pixels: read out only that window, the
rest black, for a fraction of the render's cost, see :meth:`SimWorld.render_camera`);
``arm_calibration`` ``{level, backlash_rad?}`` (inject that level's calibration errors into
the simulated arm, :meth:`SimWorld.set_arm_calibration`; answered by ``arm_calibrated``
``{level}``); ``target_marker`` ``{x, y, z, roll, pitch, yaw, frame: "base_link"}`` (world
set-up of the arm experiment: draw the target's two visual-only marker tags for that hand pose, and
publish it as ``truth/target``; ``{"hide": true}`` removes it); ``object_place`` ``{name, x, y,
yaw?}`` (world set-up of a bring trial: stand the object there on its table; the new place is
world truth, published with the others as ``truth/objects`` name -> {pose, touches_robot}).
Events posted: ``collision`` ``{with, link, robot_at_fault}`` (the robot started touching a
body, as a bumper would tell, and which of its links touched; ``robot_at_fault`` is the
simulator's judgement, for the evaluator).

Faults (the scenario's ``[[faults]]``, world like the boxes, see :mod:`sim.faults`) are
applied here to what is published: a kidnap teleports the robot (odometry unaware), a laser
dropout publishes no scan, a freeze the last one again with its old stamp, a camera
blackout black images, an odometry slip scaled increments. Nothing about them is posted on
the blackboard: the robot must notice by itself; the evaluator keeps the record.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from actors.runtime import Actor, ActorContext
from robocog.keys import SENSORS
from robocog.arm.experiment import event_to_pose, target_T_markers
from robocog.geometry import compose2
from robocog.innermodel import RobotFrames, joint_node_transforms
from robocog.messages import CameraImage, Scan, Twist, frozen_array
from robocog.scenario import Scenario
from sim.faults import FaultSchedule


class SimActor(Actor):
    name = "sim"
    stage = SENSORS
    reads = ("cmd/base", "cmd/joints/arm", "cmd/joints/head", "cmd/joints/gripper")

    def __init__(
        self,
        scenario: Scenario,
        scenario_path: str | Path,
        frames: RobotFrames,
        *,
        gui: bool = False,
        asset_dir: Path | None = None,
        ray_threads: int | None = None,
    ):
        self.scenario = scenario
        self.ray_threads = ray_threads  # None: the world's default (two on two cores)
        self.scenario_path = Path(scenario_path)
        self.frames = frames
        self.gui = gui
        self.asset_dir = asset_dir
        self.rate_hz = scenario.sim.driver_hz
        self.writes = (
            "odom/pose",
            "laser/scan",
            "joints/state",
            "camera/image",
            "truth/*",
            *[f"tf/{node}" for node in frames.joint_nodes],
        )
        self._world: Any = None
        self._odom = np.zeros(3)
        self._scan_every = max(1, round(self.rate_hz / scenario.robot.laser.rate_hz))
        self._steps = 0
        self._camera_requests: Any = None
        self._arm_events: Any = None
        self._target_T_markers: dict[int, np.ndarray] | None = None
        self._published_joints: dict[str, float] = {}
        self._faults = FaultSchedule(scenario.faults)
        self._last_scan: Scan | None = None
        self._stepping = (0, 0, 0.0)  # glides, physics steps, glided share: kept at close

    @property
    def world(self) -> Any:
        """The live SimWorld (for the evaluator's and tests' eyes only)."""
        return self._world

    def report(self) -> dict[str, Any]:
        """How physics was stepped (the report's ``sim`` block): ``glides`` (driver ticks
        taken as one kinematic glide of the base, :mod:`sim.stepping`), ``physics_steps``
        (bullet steps at the physics rate) and ``glided_share``, the part of the sim time
        the glides covered."""
        glides, fine, share = self._stepping_now()
        return {"glides": int(glides), "physics_steps": int(fine),
                "glided_share": round(share, 4)}

    def _stepping_now(self) -> tuple[int, int, float]:
        """(glides, physics steps, glided share) of the live world, or as it was closed."""
        if self._world is not None:
            self._stepping = (*self._world.step_counts, self._world.glided_share)
        return self._stepping

    def setup(self, ctx: ActorContext) -> None:
        from sim.world import SimWorld  # the only pybullet door

        if self._world is None:
            self._world = SimWorld(
                self.scenario,
                self.scenario_path,
                gui=self.gui,
                rng=ctx.rng,
                asset_dir=self.asset_dir,
                ray_threads=self.ray_threads,
            )
        self._camera_requests = ctx.bb.queue(["camera_request"])
        self._arm_events = ctx.bb.queue(["arm_calibration", "target_marker", "object_place"])
        ctx.bb.set("truth/arm_calibration", self._world.arm_calibration.as_dict())
        self._publish(ctx, scan=True)

    def step(self, ctx: ActorContext) -> None:
        world = self._world
        for event in self._arm_events.drain():
            self._on_arm_event(ctx, event)
        command = ctx.bb.get("cmd/base", Twist())
        world.set_base_command(command.vx, command.vy, command.wz)
        targets: dict[str, float] = {}
        for key in ("cmd/joints/head", "cmd/joints/arm", "cmd/joints/gripper"):
            targets.update(ctx.bb.get(key, {}))
        if targets:
            world.set_joint_targets(targets)
        world.step(max(1, ctx.ticks_elapsed))
        self._steps += 1
        scan_now = self._steps % self._scan_every == 0
        self._integrate_odometry(ctx.now)
        destination = self._faults.kidnap_due(ctx.now, scan_now)
        if destination is not None:
            world.teleport(*destination)
            ctx.log.warning("fault_kidnap", to=[round(float(v), 3) for v in destination])
        self._publish(ctx, scan=scan_now)
        requests = self._camera_requests.drain()
        if requests:
            self._render(ctx, [request.data for request in requests])

    def teardown(self, ctx: ActorContext) -> None:
        if self._world is not None:
            self._world.set_base_command(0.0, 0.0, 0.0)
        if self._camera_requests is not None:
            self._camera_requests.close()
        if self._arm_events is not None:
            self._arm_events.close()

    def close(self) -> None:
        """Release the simulator; called by the application after the run."""
        if self._world is not None:
            self._stepping_now()  # kept for the report
            self._world.close()
            self._world = None

    def _integrate_odometry(self, now: float) -> None:
        """Add the wheel odometry since the last call (scaled while an odometry slip lasts)."""
        delta = np.asarray(self._world.odometry_delta(), dtype=float)
        self._odom = compose2(self._odom, self._faults.odometry_scale(now) * delta)

    def _publish(self, ctx: ActorContext, *, scan: bool) -> None:
        world = self._world
        self._integrate_odometry(ctx.now)
        joints = {name: position for name, (position, _velocity) in world.joint_states().items()}
        values: dict[str, Any] = {
            "odom/pose": frozen_array(self._odom),
            "joints/state": joints,
            "truth/pose": frozen_array(world.true_pose()),
            "truth/collisions": world.collision_count,
            "truth/collisions_at_fault": world.collisions_at_fault,
            "truth/base_collisions": world.base_collision_count,
        }
        moved = {
            name: q for name, q in joints.items()
            if abs(q - self._published_joints.get(name, np.inf)) > 1e-5
        }
        if moved:
            self._published_joints.update(moved)
            for node, transform in joint_node_transforms(self.frames, moved).items():
                values[f"tf/{node}"] = transform
        if scan:
            mode = self._faults.laser_mode(ctx.now)
            if mode == "ok" or self._last_scan is None:
                ranges, angles = world.scan()
                self._last_scan = Scan(ctx.now, frozen_array(ranges), frozen_array(angles))
            if mode != "dropout":
                values["laser/scan"] = self._last_scan  # frozen: the old scan, old stamp
            values["truth/people"] = frozen_array(world.people_positions())
            values["truth/clearance"] = float(world.min_clearance())
            if world.object_names():
                values["truth/objects"] = {
                    name: {"pose": frozen_array(world.true_object_pose(name)),
                           "touches_robot": world.object_touches_robot(name)}
                    for name in world.object_names()
                }
        ctx.bb.update(values)
        contacts = world.new_contacts_attributed()
        for (body, at_fault), link in zip(contacts, world.last_contact_links, strict=False):
            at_fault = bool(at_fault)  # a numpy bool from the contact geometry
            ctx.bb.post("collision", {"with": body, "link": link, "robot_at_fault": at_fault})
            ctx.log.warning("collision", body=body, link=link, robot_at_fault=at_fault)

    def _on_arm_event(self, ctx: ActorContext, event: Any) -> None:
        """World set-up for arm work: calibration errors, the target marker."""
        world = self._world
        if event.type == "arm_calibration":
            level = int(event.data.get("level", 0))
            backlash = event.data.get("backlash_rad")
            world.set_arm_calibration(level, None if backlash is None else float(backlash))
            ctx.bb.set("truth/arm_calibration", world.arm_calibration.as_dict())
            ctx.bb.post("arm_calibrated", {"level": level}, parent=event)
            return
        if event.type == "object_place":
            try:
                world.place_object(str(event.data["name"]),
                                   (float(event.data["x"]), float(event.data["y"])),
                                   float(event.data.get("yaw", 0.0)))
            except (KeyError, ValueError, TypeError) as error:
                ctx.log.warning("object_place_refused", error=str(error))
            return
        if event.data.get("hide") or event.data.get("frame", "base_link") != "base_link":
            world.show_target_markers(None)
            ctx.bb.set("truth/target", None)
            return
        if self._target_T_markers is None:
            self._target_T_markers = target_T_markers(self.frames.urdf_path)
        try:
            base_T_target = event_to_pose(event.data)
        except ValueError as error:
            ctx.log.warning("target_marker_refused", error=str(error))
            return
        world_T_target = world.true_base_transform() @ base_T_target
        world.show_target_markers(
            {tag: world_T_target @ pose for tag, pose in self._target_T_markers.items()}
        )
        ctx.bb.set("truth/target", frozen_array(world_T_target))

    def _render(self, ctx: ActorContext, requests: list[Any]) -> None:
        """One image for this tick's requests: the last one's size and field of view; read
        out only within a window when every request of that size asked for one (``roi``:
        [u0, v0, u1, v1] pixels), the windows' union, else whole."""
        request = requests[-1]
        width = int(request.get("width", 640))
        height = int(request.get("height", 480))
        fov = float(request.get("fov_deg", 60.0))
        roi = _union_roi(requests, width, height)
        try:
            rgb, depth = self._world.render_camera(width, height, fov, roi)
        except ValueError as error:  # a window off the image: the whole image
            ctx.log.warning("camera_roi_refused", roi=list(roi or ()), error=str(error))
            roi = None
            rgb, depth = self._world.render_camera(width, height, fov)
        if self._faults.camera_black(ctx.now):
            rgb, depth = np.zeros_like(rgb), np.full_like(depth, np.inf)
        K = self._world.camera_intrinsics(width, height, fov)
        ctx.bb.update(
            {
                "camera/image": CameraImage(ctx.now, rgb, depth, frozen_array(K), roi),
                "truth/hand": frozen_array(self._world.true_hand_pose()),
            }
        )


def _union_roi(requests: list[Any], width: int, height: int) -> tuple[int, int, int, int] | None:
    """The bounding window of the requests' ``roi`` (pixels), or None (the whole image) if
    one of the requests of this size asked for all of it or gave no valid window."""
    windows = []
    for request in requests:
        if int(request.get("width", 640)) != width or int(request.get("height", 480)) != height:
            continue  # answered by this image's size anyway: it does not widen the window
        roi = request.get("roi")
        try:
            u0, v0, u1, v1 = (int(value) for value in roi)
        except (TypeError, ValueError):
            return None
        windows.append((u0, v0, u1, v1))
    if not windows:
        return None
    return (min(w[0] for w in windows), min(w[1] for w in windows),
            max(w[2] for w in windows), max(w[3] for w in windows))

"""The localizer actor (CGR fused with odometry), its arithmetic, and AprilLoc.

Whole-actor tests run on the real runtime with a pybullet-free fake robot: its laser is the
analytic ray cast of the world (map faces, optional unmodeled boxes), its odometry the true
motion with seeded slip. A stand-in evaluator is the only reader of ``truth/``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import pytest

from actors.controller import ControllerActor
from actors.localizer import LocalizerActor
from actors.runtime import READ_TRUTH, Actor, ActorContext, Runtime, SimClock
from blackboard import AccessError, Blackboard
from robocog.perception.aprilloc import AprilLocConfig, TagMap, estimate_base_pose, project, wall_tag_pose
from robocog.localization.cgr import wall_faces
from robocog.geometry import box_segments, compose2, pose2_to_matrix, relative2, wrap_angle
from robocog.innermodel import build_innermodel, load_robot_frames
from robocog.localization.fusion import (
    CONVERGING,
    LOST,
    TRACKING,
    Gaussian2,
    LocalizationMonitor,
    MonitorConfig,
    OdometryHistory,
    OdometryModel,
    fuse,
    propagate,
)
from robocog.messages import Scan, Twist, frozen_array
from robocog.localization.raycast import raycast
from robocog.scenario import Scenario, bundled_scenarios_dir, parse_scenario
from robocog.perception.tags import Detection

SMOKE = bundled_scenarios_dir() / "smoke.toml"
ROOM = [
    [0.0, 0.0, 6.0, 0.0], [6.0, 0.0, 6.0, 5.0], [6.0, 5.0, 0.0, 5.0], [0.0, 5.0, 0.0, 0.0],
    [2.5, 4.2, 3.7, 4.2], [2.5, 4.2, 2.5, 4.95], [3.7, 4.2, 3.7, 4.95],
    [0.6, 1.8, 1.4, 1.8], [1.4, 1.8, 1.4, 2.3], [1.4, 2.3, 0.6, 2.3], [0.6, 2.3, 0.6, 1.8],
]
START = (3.0, 1.2, 0.0)


def room_scenario(
    belief: tuple[float, float, float] | None = None, **localization: Any
) -> Scenario:
    robot: dict[str, Any] = {"start": list(START)}
    if belief is not None:
        robot["belief"] = list(belief)
    return parse_scenario(
        {
            "name": "room",
            "map": {"segments": ROOM},
            "robot": robot,
            "localization": localization,
            "tasks": [{"kind": "drive", "commands": [{"duration_s": 1.0}]}],
        }
    )


def room_board(scenario: Scenario) -> Blackboard:
    bb = Blackboard()
    build_innermodel(bb, scenario.knowledge(), load_robot_frames(bundled_scenarios_dir() / "robots/ursus.urdf"))
    return bb


Motion = Callable[[float], Twist]


class FakeRobot(Actor):
    """The driver, without pybullet: integrates a motion, publishes odometry, scans, truth.

    motion: robot-frame twist as a function of sim time; None follows ``cmd/base``.
    blind: sim times (start, end) when every ray returns 0.3 m (a covered laser).
    slip: (time, (dx, dy, dyaw)) an odometry error injected once, robot frame.
    """

    name = "sim"
    priority = 0
    rate_hz = 60.0
    writes = ("odom/pose", "laser/scan", "truth/*")
    reads = ("cmd/base",)

    def __init__(
        self,
        scenario: Scenario,
        motion: Motion | None = None,
        boxes: list[np.ndarray] | None = None,
        blind: tuple[float, float] | None = None,
        slip: tuple[float, tuple[float, float, float]] | None = None,
    ) -> None:
        self.motion = motion
        self.pose = np.asarray(scenario.robot.start, dtype=float)
        self.odom = np.zeros(3)
        self.world = np.vstack(
            [wall_faces(scenario.map.array(), scenario.map.wall_thickness), *(boxes or [])]
        )
        self.angles = np.radians(np.arange(-135.0, 135.01, 0.5))
        self.blind, self.slip = blind, slip
        self._steps = 0
        self._rng: np.random.Generator | None = None

    def setup(self, ctx: ActorContext) -> None:
        self._rng = ctx.rng
        self._publish(ctx, scan=True)

    def step(self, ctx: ActorContext) -> None:
        assert self._rng is not None
        twist = self.motion(ctx.now) if self.motion else ctx.bb.get("cmd/base", Twist())
        dt = ctx.dt
        delta = np.array([twist.vx * dt, twist.vy * dt, twist.wz * dt])
        self.pose = compose2(self.pose, delta)
        travelled = float(np.hypot(delta[0], delta[1]))
        noise = self._rng.normal(0.0, 1.0, 3) * [
            0.02 * np.sqrt(travelled), 0.01 * np.sqrt(travelled),
            0.02 * np.sqrt(abs(delta[2])) + 0.005 * np.sqrt(travelled),
        ]
        measured = delta * 1.01 + noise
        if self.slip is not None and ctx.now >= self.slip[0]:
            measured += np.asarray(self.slip[1])
            self.slip = None
        self.odom = compose2(self.odom, measured)
        self._steps += 1
        self._publish(ctx, scan=self._steps % 6 == 0)

    def _publish(self, ctx: ActorContext, scan: bool) -> None:
        values: dict[str, Any] = {
            "odom/pose": frozen_array(self.odom),
            "truth/pose": frozen_array(self.pose),
        }
        if scan:
            assert self._rng is not None
            laser = compose2(self.pose, np.array([0.22, 0.0, 0.0]))
            ranges = raycast(laser[:2], laser[2] + self.angles, self.world, max_range=10.0)
            ranges = ranges + self._rng.normal(0.0, 0.01, ranges.shape)
            if self.blind is not None and self.blind[0] <= ctx.now < self.blind[1]:
                ranges = np.full_like(ranges, 0.3)
            values["laser/scan"] = Scan(ctx.now, frozen_array(ranges), frozen_array(self.angles))
        ctx.bb.update(values)


class Judge(Actor):
    """The evaluator's stand-in: records truth, belief, localizer status and command."""

    name = "evaluator"
    priority = 90
    rate_hz = 10.0
    reads = ("truth/*", "belief/*", "cmd/base")

    def __init__(self) -> None:
        self.rows: list[dict[str, Any]] = []

    def step(self, ctx: ActorContext) -> None:
        truth = np.asarray(ctx.bb.get("truth/pose"))
        belief = ctx.bb.get("belief/pose").pose
        error = relative2(truth, belief)
        self.rows.append(
            {
                "t": ctx.now,
                "error_m": float(np.hypot(error[0], error[1])),
                "yaw_rad": abs(float(error[2])),
                "status": ctx.bb.get("belief/status"),
                "cmd": ctx.bb.get("cmd/base", Twist()),
            }
        )

    def errors(self, after: float = 0.0) -> np.ndarray:
        return np.array([row["error_m"] for row in self.rows if row["t"] >= after])


async def run_room(
    scenario: Scenario, robot: FakeRobot, seconds: float, extra: list[Actor] | None = None
) -> tuple[Blackboard, Judge, list[str]]:
    bb = room_board(scenario)
    judge = Judge()
    events: list[str] = []
    bb.subscribe(None, lambda event: events.append(event.type))
    actors = [robot, LocalizerActor(scenario.knowledge()), judge, *(extra or [])]
    runtime = Runtime(bb, actors, SimClock(240.0), seed=3, grants={"evaluator": {READ_TRUTH}})
    await runtime.run(seconds)
    return bb, judge, events


def circle(t: float) -> Twist:
    return Twist(0.3, 0.0, 0.25) if t > 0.5 else Twist()  # a 1.2 m circle in the room


# -- the localizer actor -------------------------------------------------------------------


async def test_the_localizer_tracks_a_drive_to_within_a_centimetre() -> None:
    scenario = room_scenario()
    _, judge, events = await run_room(scenario, FakeRobot(scenario, circle), 20.0)
    # the robot is told its start with an error of initial_std (never the truth): the
    # first scans correct it, then the drive is tracked
    assert judge.rows[0]["error_m"] > 0.01
    errors = judge.errors(after=1.0)
    assert errors.mean() < 0.01 and errors.max() < 0.03
    assert np.mean([row["yaw_rad"] for row in judge.rows]) < 0.01
    assert judge.rows[-1]["status"]["state"] == TRACKING
    assert "localization_lost" not in events


async def test_the_localizer_never_reads_ground_truth() -> None:
    scenario = room_scenario()
    bb, _, _ = await run_room(scenario, FakeRobot(scenario, circle), 3.0)
    assert bb.readers_of("truth/") <= {"evaluator"}
    assert "localizer" in bb.readers_of("laser/")
    with pytest.raises(AccessError):
        bb.client("localizer", writes=LocalizerActor.writes).get("truth/pose")


async def test_a_belief_half_a_metre_and_0_3_rad_off_converges_within_ten_seconds() -> None:
    scenario = room_scenario(belief=(2.0, 0.9, 0.3), initial_std=(0.4, 0.4, 0.3))
    _, judge, events = await run_room(scenario, FakeRobot(scenario, lambda t: Twist()), 10.0)
    assert judge.rows[0]["error_m"] > 0.45
    assert judge.errors(after=10.0 - 1e-9).max() < 0.05
    converged = next(row["t"] for row in judge.rows if row["status"]["state"] == TRACKING)
    assert converged < 10.0
    assert judge.errors(after=converged).max() < 0.05
    assert "localization_converged" in events


async def test_a_covered_laser_is_detected_as_lost_and_recovered_after_an_odometry_jump() -> None:
    scenario = room_scenario()
    robot = FakeRobot(scenario, circle, blind=(3.0, 6.0), slip=(4.0, (0.0, 0.25, 0.1)))
    _, judge, events = await run_room(scenario, robot, 14.0)
    assert events.index("localization_lost") < events.index("localization_recovered")
    lost_at = next(row["t"] for row in judge.rows if row["status"]["state"] == LOST)
    assert 3.0 + scenario.localization.lost_after_s - 0.2 <= lost_at <= 6.0
    assert max(judge.errors(after=5.0)) > 0.2  # the slip really moved the belief off
    assert judge.errors(after=12.0).max() < 0.05
    assert judge.rows[-1]["status"]["state"] == TRACKING


async def test_unmodeled_boxes_in_the_laser_do_not_pull_the_belief() -> None:
    scenario = room_scenario()
    boxes = [box_segments(np.array(c), np.array([0.5, 0.5]), 0.3) for c in ((3.5, 1.2), (2.0, 3.0))]
    _, judge, _ = await run_room(scenario, FakeRobot(scenario, circle, boxes=boxes), 15.0)
    assert judge.errors().mean() < 0.015


async def test_the_controller_holds_the_base_still_until_the_localizer_is_confident() -> None:
    scenario = room_scenario(belief=(2.0, 0.9, 0.3), initial_std=(0.4, 0.4, 0.3))
    from actors.controller import RouteRequest

    class RouteGiver(Actor):
        name, priority, rate_hz, writes = "task", 10, 20.0, ("task/*",)

        def setup(self, ctx: ActorContext) -> None:
            route = RouteRequest(1, frozen_array([[1.5, 1.0], [4.5, 1.0]]), 0.4)
            ctx.bb.set("task/route", route)

    robot = FakeRobot(scenario)  # follows cmd/base
    _, judge, _ = await run_room(
        scenario, robot, 6.0, extra=[RouteGiver(), ControllerActor(scenario.knowledge())]
    )
    unconfident = [row for row in judge.rows if not row["status"]["confident"]]
    assert unconfident, "the localizer needs some updates to become confident"
    assert all(row["cmd"] == Twist() for row in unconfident)
    assert any(row["cmd"].vx > 0.1 for row in judge.rows)
    assert robot.pose[0] > 2.0


# -- fusion, propagation, monitoring -------------------------------------------------------


def test_fusion_weights_the_more_certain_estimate_more() -> None:
    belief = Gaussian2(np.array([0.0, 0.0, 0.0]), np.diag([1.0, 1.0, 1.0]))
    fused = fuse(belief, np.array([1.0, 1.0, 0.5]), np.diag([0.01, 0.01, 0.01]))
    np.testing.assert_allclose(fused.mean, [1.0 / 1.01, 1.0 / 1.01, 0.5 / 1.01], atol=1e-9)
    assert fused.position_std < 0.1
    equal = fuse(belief, np.array([1.0, 0.0, 0.0]), np.eye(3))
    np.testing.assert_allclose(equal.mean, [0.5, 0.0, 0.0], atol=1e-12)


def test_fusion_averages_yaw_across_the_wrap_around() -> None:
    belief = Gaussian2(np.array([0.0, 0.0, np.pi - 0.1]), np.eye(3))
    fused = fuse(belief, np.array([0.0, 0.0, -np.pi + 0.1]), np.eye(3))
    assert abs(abs(fused.mean[2]) - np.pi) < 1e-9


def test_odometry_propagation_moves_the_belief_and_grows_its_covariance() -> None:
    model = OdometryModel()
    belief = Gaussian2(np.array([1.0, 2.0, np.pi / 2]), np.diag([1e-4, 1e-4, 1e-4]))
    moved = propagate(belief, np.array([1.0, 0.0, 0.0]), model)
    np.testing.assert_allclose(moved.mean, [1.0, 3.0, np.pi / 2], atol=1e-12)
    assert moved.cov[0, 0] > belief.cov[0, 0] + 1e-4  # the yaw uncertainty swings it sideways
    assert np.linalg.det(moved.cov) > np.linalg.det(belief.cov)


def test_the_monitor_converges_then_loses_and_recovers() -> None:
    monitor = LocalizationMonitor(MonitorConfig(converged_updates=3, lost_after_s=1.0))
    changes = [monitor.update(t * 0.1, 0.9, 0.01, 0.005) for t in range(3)]
    assert changes[-1] == TRACKING and monitor.confident
    assert monitor.converged_at == pytest.approx(0.2)
    bad = [monitor.update(1.0 + t * 0.1, 0.05, 0.01, np.inf) for t in range(11)]
    assert bad.count(LOST) == 1 and bad.index(LOST) == 10 and not monitor.confident
    good = [monitor.update(3.0 + t * 0.1, 0.9, 0.01, 0.005) for t in range(5)]
    assert good[-1] == TRACKING and monitor.lost_count == 1


def test_a_large_correction_does_not_count_toward_convergence() -> None:
    monitor = LocalizationMonitor(MonitorConfig(converged_updates=3))
    assert all(monitor.update(t * 0.1, 0.9, 0.01, 0.3) is None for t in range(20))
    assert not monitor.confident


def test_odometry_history_interpolates_between_stamps() -> None:
    history = OdometryHistory()
    history.add(0.0, np.array([0.0, 0.0, 0.0]))
    history.add(1.0, np.array([1.0, 0.0, 0.5]))
    np.testing.assert_allclose(history.at(1.0), [1.0, 0.0, 0.5])
    halfway = history.at(0.5)
    assert halfway is not None and halfway[2] == pytest.approx(0.25)
    assert history.at(1.5) is None


# -- AprilLoc -------------------------------------------------------------------------------

K = np.array([[208.0, 0.0, 160.0], [0.0, 208.0, 119.0], [0.0, 0.0, 1.0]])
BASE_T_CAMERA = np.array(
    [[0.0, 0.0, 1.0, 0.065], [-1.0, 0.0, 0.0, 0.0], [0.0, -1.0, 0.0, 1.35], [0.0, 0.0, 0.0, 1.0]]
)


class Tag:
    def __init__(self, tag_id: int, position: tuple[float, float, float], yaw: float) -> None:
        self.id, self.position, self.yaw, self.size = tag_id, position, yaw, 0.3


def synthetic_detections(pose: np.ndarray, tag_map: TagMap) -> list[Detection]:
    """Exact detections of the tags a camera at base ``pose`` sees (no noise, no offset)."""
    detections = []
    for tag_id in tag_map.world_T_tag:
        corners = project(pose, tag_map.corners_world(tag_id), BASE_T_CAMERA, K)
        if np.all(np.isfinite(corners)):
            camera_T_world = np.linalg.inv(pose2_to_matrix(pose) @ BASE_T_CAMERA)
            camera_T_tag = camera_T_world @ tag_map.world_T_tag[tag_id]
            detections.append(Detection(tag_id, corners, camera_T_tag, 0.0))
    return detections


def test_apriltag_pose_from_two_tags_recovers_the_base_pose() -> None:
    tag_map = TagMap.from_specs([Tag(0, (3.0, 0.5, 1.2), np.pi), Tag(1, (3.0, -0.4, 1.2), np.pi)])
    truth = np.array([1.0, 0.1, 0.1])
    config = AprilLocConfig(corner_offset_px=0.0, max_position_std_m=0.1)
    detections = synthetic_detections(truth, tag_map)
    estimate = estimate_base_pose(detections, tag_map, BASE_T_CAMERA, K, config)
    assert estimate is not None and set(estimate.tags) == {0, 1}
    np.testing.assert_allclose(estimate.pose, truth, atol=1e-6)


def test_a_lone_far_tag_seen_head_on_is_refused_as_ambiguous() -> None:
    tag_map = TagMap.from_specs([Tag(0, (4.0, 0.0, 1.2), np.pi)])
    truth = np.array([0.5, 0.0, 0.0])
    detections = synthetic_detections(truth, tag_map)
    for detection in detections:  # a quarter-pixel of detector noise
        detection.corners[:] += np.array([[0.25, 0.0], [0.0, 0.25], [-0.25, 0.0], [0.0, -0.25]])
    config = AprilLocConfig(corner_offset_px=0.0, max_position_std_m=10.0, max_yaw_std_rad=10.0)
    assert estimate_base_pose(detections, tag_map, BASE_T_CAMERA, K, config) is None


def test_the_tag_map_places_tags_as_the_simulator_draws_them() -> None:
    from sim.world import wall_tag_pose as simulator_pose

    placements = (((4.95, 0.9, 1.2), np.pi), ((0.05, 5.3, 1.2), 0.0), ((6.3, 3.4, 1.2), -1.2))
    for position, yaw in placements:
        expected = simulator_pose(position, yaw)
        np.testing.assert_allclose(wall_tag_pose(position, yaw), expected, atol=1e-12)


def test_apriltag_pose_from_a_rendered_image_is_within_a_centimetre() -> None:
    import pybullet as pb

    from sim.world import SimWorld
    from robocog.geometry import invert_transform
    from robocog.scenario import load_scenario
    from robocog.perception.tags import detect_tags

    path = bundled_scenarios_dir() / "apartment_tour.toml"
    scenario = load_scenario(path)
    tag_map = TagMap.from_specs(scenario.world.tags)
    with SimWorld(scenario, path, rng=np.random.default_rng(0)) as world:
        x, y, yaw = 3.6, 0.9, 0.0  # in the living room, facing the pair of tags on x = 5
        pb.resetBasePositionAndOrientation(
            world.robot, [x, y, 0.101], [0.0, 0.0, np.sin(yaw / 2), np.cos(yaw / 2)],
            physicsClientId=world._client,
        )
        rgb, _ = world.render_camera(320, 240, 60.0)
        camera_matrix = world.camera_intrinsics(320, 240, 60.0)
        base_T_camera = invert_transform(world.true_base_transform()) @ world.true_link_pose(
            "camera_optical_frame"
        )
        detections = detect_tags(rgb, camera_matrix, None, tag_map.size_m)
        estimate = estimate_base_pose(detections, tag_map, base_T_camera, camera_matrix)
        truth = world.true_pose()
    assert estimate is not None and len(estimate.tags) >= 2
    assert np.hypot(*(estimate.pose[:2] - truth[:2])) < 0.01
    assert abs(wrap_angle(estimate.pose[2] - truth[2])) < 0.01


def test_an_occluded_scan_is_coasted_over_while_tracking_then_lost_after_blind_max_m() -> None:
    # A box and a person right in front hide the walls: nothing contradicts the belief, so
    # it coasts on odometry (no state change) until the robot has moved blind_max_m.
    monitor = LocalizationMonitor(MonitorConfig(converged_updates=3, lost_after_s=1.0,
                                                blind_max_m=0.5))
    for t in range(3):
        monitor.update(t * 0.1, 0.9, 0.01, 0.005)
    assert monitor.confident
    coasted = [monitor.update(1.0 + t * 0.1, 0.1, 0.01, np.inf, consistent=False,
                              occluded=True, moved_m=0.04) for t in range(12)]
    assert coasted == [None] * 12 and monitor.confident and monitor.blind
    assert monitor.blind_updates == 12
    # past 0.5 m of blind travel the updates are bad as before, and lost after lost_after_s
    later = [monitor.update(2.2 + t * 0.1, 0.1, 0.01, np.inf, consistent=False,
                            occluded=True, moved_m=0.04) for t in range(12)]
    assert LOST in later and not monitor.confident


def test_a_scan_that_sees_through_a_wall_is_never_coasted_over() -> None:
    monitor = LocalizationMonitor(MonitorConfig(converged_updates=3))
    for t in range(3):
        monitor.update(t * 0.1, 0.9, 0.01, 0.005)
    assert monitor.update(1.0, 0.6, 0.01, 0.005, consistent=False, occluded=False) == CONVERGING
    assert not monitor.blind


async def test_cgr_insisting_on_a_pose_odometry_cannot_reach_is_refused_while_the_scan_fits() -> None:
    # In a repeating place (a warehouse aisle's shelf units) CGR can lock one period on and
    # insist on it; the scan fits the belief as well, so odometry decides. Here CGR's answer
    # is shifted 1 m for 4 s: the belief must not follow it.
    import dataclasses

    class Insisting(LocalizerActor):
        def setup(self, ctx: ActorContext) -> None:
            super().setup(ctx)
            real = self._filter.update

            def shifted(ranges: np.ndarray, angles: np.ndarray):
                result = real(ranges, angles)
                if 4.0 <= self.now <= 8.0:
                    return dataclasses.replace(result, mean=result.mean + np.array([1.0, 0.0, 0.0]))
                return result

            self._filter.update = shifted

        def step(self, ctx: ActorContext) -> None:
            self.now = ctx.now
            super().step(ctx)

    scenario = room_scenario()
    bb = room_board(scenario)
    judge = Judge()
    localizer = Insisting(scenario.knowledge())
    runtime = Runtime(bb, [FakeRobot(scenario, circle), localizer, judge], SimClock(240.0), seed=3,
                      grants={"evaluator": {READ_TRUTH}})
    await runtime.run(10.0)
    assert judge.errors(after=3.0).max() < 0.05
    assert judge.rows[-1]["status"]["aliases_refused"] >= 1
    assert judge.rows[-1]["status"]["state"] == TRACKING

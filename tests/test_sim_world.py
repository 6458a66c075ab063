"""SimWorld: the pybullet world behaves like the robot and the room a scenario describes."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pybullet as pb
import pytest

from sim.world import PERSON_TURN_BACK_S, SimWorld, camera_intrinsics
from robocog.geometry import compose2, invert_transform, make_transform, rot_axis, wrap_angle
from robocog.scenario import Scenario, parse_scenario
from robocog.perception.tags import BLACK_FRACTION, HAND_TAG_ID, detect_tags, tag_image, write_tag_texture

SCENARIO_PATH = Path(__file__).resolve().parent.parent / "scenarios" / "test_sim_world.toml"
ROOM = [[0.0, 0.0, 6.0, 0.0], [6.0, 0.0, 6.0, 4.0], [6.0, 4.0, 0.0, 4.0], [0.0, 4.0, 0.0, 0.0]]
WALL_FACE_EAST = 5.95  # x of the inner face of the wall on x = 6 (thickness 0.1)
BASE_RADIUS = 0.28  # m, the URDF's base cylinder
LASER_X = 0.22  # m, laser ahead of the base centre
QUIET_LASER = {"noise_std_m": 0.0}
NO_ODOMETRY_NOISE = {
    "translation_per_m": 0.0,
    "rotation_per_rad": 0.0,
    "rotation_per_m": 0.0,
    "bias_scale": 0.0,
}


def scenario(
    start: tuple[float, float, float] = (3.0, 2.0, 0.0),
    *,
    segments=ROOM,
    wall_height: float = 1.0,
    world: dict[str, Any] | None = None,
    **robot: Any,
) -> Scenario:
    return parse_scenario(
        {
            "name": "sim_world_test",
            "map": {"segments": segments, "wall_height": wall_height},
            "world": world or {},
            "robot": {"start": list(start), **robot},
            "tasks": [{"kind": "drive", "commands": [{"vx": 0.0, "duration_s": 1.0}]}],
        }
    )


def make_world(spec: Scenario, seed: int = 0) -> SimWorld:
    return SimWorld(spec, SCENARIO_PATH, rng=np.random.default_rng(seed))


def seconds(world: SimWorld, duration: float) -> None:
    world.step(round(duration / world.physics_dt))


def rotation_angle(a: np.ndarray, b: np.ndarray) -> float:
    """Angle (rad) of the rotation between the 3x3 parts of two poses."""
    cosine = (np.trace(a[:3, :3].T @ b[:3, :3]) - 1.0) / 2.0
    return float(np.arccos(np.clip(cosine, -1.0, 1.0)))


# ---- laser ------------------------------------------------------------------------------


def test_the_front_beam_measures_the_wall_two_metres_ahead():
    with make_world(scenario((WALL_FACE_EAST - 2.0, 2.0, 0.0))) as world:
        ranges, angles = world.scan()
        front = int(np.argmin(np.abs(angles)))
        left = int(np.argmin(np.abs(angles - math.pi / 2)))
        noise = world.robot_spec.laser.noise_std_m
        assert ranges[front] == pytest.approx(2.0 - LASER_X, abs=4 * noise)
        assert ranges[left] == pytest.approx(3.95 - 2.0, abs=4 * noise)


def test_a_scan_has_541_beams_over_270_degrees_and_no_return_reads_inf():
    laser = {"max_range_m": 1.5, **QUIET_LASER}
    with make_world(scenario((3.0, 2.0, 0.0), laser=laser)) as world:
        ranges, angles = world.scan()
    assert ranges.shape == angles.shape == (541,)
    assert angles[0] == pytest.approx(-0.75 * math.pi) and angles[-1] == pytest.approx(
        0.75 * math.pi
    )
    assert np.all(np.diff(angles) == pytest.approx(math.radians(0.5)))
    assert np.isinf(ranges[270])  # the wall ahead is 2.73 m away, beyond 1.5 m
    assert np.isinf(ranges).sum() > 400


def test_the_robot_never_sees_its_own_body_in_the_scan():
    big_room = [
        [-10.0, -10.0, 10.0, -10.0],
        [10.0, -10.0, 10.0, 10.0],
        [10.0, 10.0, -10.0, 10.0],
        [-10.0, 10.0, -10.0, -10.0],
    ]
    poses = [
        {},
        {"arm_joint_2": 1.5, "arm_joint_4": 1.5},
        {"arm_joint_1": -1.5, "arm_joint_2": 1.0},
        {"head_pan_joint": 1.5, "head_tilt_joint": 1.2},
    ]
    with make_world(scenario((0.0, 0.0, 0.3), segments=big_room, laser=QUIET_LASER)) as world:
        for targets in poses:
            world.set_joint_targets(targets)
            seconds(world, 1.5)
            ranges, _ = world.scan()
            assert np.all(ranges > 9.0)  # only the walls, about 10 m away


def test_the_laser_sees_unmodeled_boxes_and_people():
    world_spec = {
        "boxes": [{"center": [4.5, 2.0], "size": [0.4, 0.4]}],
        "people": [{"path": [[3.0, 3.2], [3.0, 3.3]], "speed": 0.1, "radius": 0.25}],
    }
    with make_world(scenario((3.0, 2.0, 0.0), world=world_spec, laser=QUIET_LASER)) as world:
        ranges, angles = world.scan()
        front = int(np.argmin(np.abs(angles)))
        left = int(np.argmin(np.abs(angles - math.pi / 2)))
        assert ranges[front] == pytest.approx(4.5 - 0.2 - (3.0 + LASER_X), abs=1e-3)
        # the person stands at (3.0, 3.2), seen from the laser at (3.22, 2.0)
        distance_to_centre = math.hypot(3.0 - 3.22, 3.2 - 2.0)
        assert ranges[left] < distance_to_centre


def test_a_scan_split_over_two_ray_threads_reads_the_same_ranges_as_one():
    world_spec = {
        "boxes": [{"center": [4.5, 2.0], "size": [0.4, 0.4]}, {"center": [1.5, 3.0], "size": [0.3, 0.6]}],
        "people": [{"path": [[3.0, 3.2], [3.0, 3.3]], "speed": 0.1, "radius": 0.25}],
    }
    spec = scenario((3.0, 2.0, 0.4), world=world_spec, laser=QUIET_LASER)
    scans = []
    for threads in (1, 2):
        with SimWorld(spec, SCENARIO_PATH, rng=np.random.default_rng(0), ray_threads=threads) as world:
            assert world.ray_threads == threads
            scans.append(world.scan()[0])
    assert np.isfinite(scans[0]).sum() > 300
    np.testing.assert_array_equal(scans[0], scans[1])


# ---- odometry ---------------------------------------------------------------------------


def drive_pattern(world: SimWorld, readings: list[tuple[float, float, float]]) -> None:
    for command in [(0.5, 0.0, 0.0), (0.3, 0.2, 0.8), (0.0, -0.4, -1.0), (0.4, 0.0, 0.5)]:
        world.set_base_command(*command)
        for _ in range(30):  # 1.5 s at 20 Hz
            seconds(world, 0.05)
            readings.append(world.odometry_delta())


def test_zero_noise_odometry_equals_the_true_motion():
    start = (2.0, 1.5, 0.3)
    with make_world(scenario(start, odometry_noise=NO_ODOMETRY_NOISE)) as world:
        readings: list[tuple[float, float, float]] = []
        drive_pattern(world, readings)
        pose = np.array(start)
        for delta in readings:
            pose = compose2(pose, np.array(delta))
        truth = world.true_pose()
    assert np.linalg.norm(truth[:2] - np.array(start[:2])) > 1.0  # it did move
    np.testing.assert_allclose(pose[:2], truth[:2], atol=1e-9)
    assert wrap_angle(pose[2] - truth[2]) == pytest.approx(0.0, abs=1e-9)


def test_noisy_odometry_is_the_same_for_a_seed_and_drifts_from_the_truth():
    noise = {"translation_per_m": 0.05, "rotation_per_rad": 0.05, "rotation_per_m": 0.02}
    runs = []
    for _ in range(2):
        with make_world(scenario((2.0, 1.5, 0.3), odometry_noise=noise), seed=11) as world:
            readings: list[tuple[float, float, float]] = []
            drive_pattern(world, readings)
            runs.append(np.array(readings))
            truth = world.true_pose()
    np.testing.assert_array_equal(runs[0], runs[1])
    pose = np.array([2.0, 1.5, 0.3])
    for delta in runs[0]:
        pose = compose2(pose, delta)
    assert 1e-4 < np.linalg.norm(pose[:2] - truth[:2]) < 0.5


def test_odometry_bias_scales_the_motion():
    noise = {**NO_ODOMETRY_NOISE, "bias_scale": 0.1}
    with make_world(scenario((2.0, 2.0, 0.0), odometry_noise=noise)) as world:
        world.set_base_command(0.5, 0.0, 0.0)
        seconds(world, 2.0)
        dx, _, _ = world.odometry_delta()
        moved = world.true_pose()[0] - 2.0
    assert dx == pytest.approx(1.1 * moved, rel=1e-9)


# ---- base -------------------------------------------------------------------------------


def test_the_base_accelerates_within_its_limits_and_holds_the_speed_limit():
    with make_world(scenario((1.0, 2.0, 0.0), max_accel=1.0, max_speed=0.6)) as world:
        world.set_base_command(2.0, 0.0, 0.0)  # beyond max_speed: clamped to 0.6
        previous = 0.0
        for _ in range(int(0.3 / world.physics_dt)):
            world.step()
            applied = world.applied_base_velocity[0]
            assert applied - previous <= 1.0 * world.physics_dt + 1e-12
            previous = applied
        assert world.true_velocity()[0] == pytest.approx(0.3, abs=0.03)
        seconds(world, 1.0)
        assert world.applied_base_velocity[0] == pytest.approx(0.6)
        assert world.true_velocity()[0] == pytest.approx(0.6, abs=0.03)


def test_turning_ramps_at_the_angular_limit_and_is_clamped():
    with make_world(scenario((3.0, 2.0, 0.0), max_turn=1.0, max_angular_accel=2.0)) as world:
        world.set_base_command(0.0, 0.0, 5.0)
        seconds(world, 0.25)
        assert world.applied_base_velocity[2] == pytest.approx(0.5, abs=0.01)
        seconds(world, 1.0)
        assert world.true_velocity()[2] == pytest.approx(1.0, abs=0.02)


def test_driving_into_a_wall_records_one_contact_and_stops_there():
    with make_world(scenario((WALL_FACE_EAST - 1.0, 2.0, 0.0))) as world:
        world.set_base_command(0.5, 0.0, 0.0)
        seconds(world, 4.0)
        x, y, yaw = world.true_pose()
        assert x == pytest.approx(WALL_FACE_EAST - BASE_RADIUS, abs=0.01)
        assert abs(y - 2.0) < 0.01 and abs(yaw) < 0.01
        assert world.collision_count == 1
        assert world.new_contacts() == ["wall_1"]
        assert world.new_contacts() == []
        assert world.true_base_transform()[2, 2] > 0.9999  # still upright
        assert world.min_clearance() < 0.005


def test_backing_off_and_hitting_again_counts_a_second_contact():
    with make_world(scenario((WALL_FACE_EAST - 0.5, 2.0, 0.0))) as world:
        world.set_base_command(0.5, 0.0, 0.0)
        seconds(world, 1.5)
        world.set_base_command(-0.5, 0.0, 0.0)
        seconds(world, 1.0)
        world.set_base_command(0.5, 0.0, 0.0)
        seconds(world, 2.0)
        assert world.new_contacts() == ["wall_1", "wall_1"]


def test_min_clearance_is_the_gap_from_the_base_to_the_nearest_obstacle():
    with make_world(scenario((WALL_FACE_EAST - 0.6, 2.0, 0.0))) as world:
        assert world.min_clearance() == pytest.approx(0.6 - BASE_RADIUS, abs=0.003)
    with make_world(scenario((3.0, 2.0, 0.0))) as world:
        assert world.min_clearance() == 1.0  # nothing within a metre


# ---- arm and head -----------------------------------------------------------------------


def test_joint_targets_are_reached_and_reported():
    with make_world(scenario()) as world:
        targets = {"arm_joint_2": 0.5, "arm_joint_4": 1.0, "head_tilt_joint": 0.4}
        world.set_joint_targets(targets)
        seconds(world, 2.0)
        states = world.joint_states()
        assert set(states) == set(world.joint_names) and len(states) == 11
        for name, target in targets.items():
            assert states[name][0] == pytest.approx(target, abs=0.01)
            assert abs(states[name][1]) < 0.05
        with pytest.raises(KeyError, match="no_such_joint"):
            world.set_joint_targets({"no_such_joint": 0.0})


# ---- people -----------------------------------------------------------------------------


def test_a_person_waits_instead_of_walking_into_the_robot():
    person = {"path": [[3.0, 0.6], [3.0, 3.4]], "speed": 1.0, "radius": 0.25}
    with make_world(scenario((3.0, 2.0, 0.0), world={"people": [person]})) as world:
        nearest = math.inf
        waited = False
        for _ in range(80):
            seconds(world, 0.05)
            position = world.people_positions()[0]
            nearest = min(nearest, float(np.linalg.norm(position - world.true_pose()[:2])))
            waited |= world.people_waiting()[0]
        assert waited
        assert nearest >= 0.25 + world.robot_spec.radius + 0.05 - 1e-6
        assert world.collision_count == 0


def test_a_person_kept_waiting_by_a_robot_that_does_not_move_turns_round():
    # the robot stands still in the person's way (a 4 h soak: cornered between a wall, a box
    # and them, it could not make way, and they waited 2 cm from the end of their walk for
    # good); after PERSON_TURN_BACK_S of waiting they walk back the way they came
    person = {"path": [[3.0, 0.6], [3.0, 3.4]], "speed": 1.0, "radius": 0.25}
    with make_world(scenario((3.0, 2.0, 0.0), world={"people": [person]})) as world:
        seconds(world, 2.0)
        assert world.people_waiting()[0]
        stuck = world.people_positions()[0].copy()
        seconds(world, PERSON_TURN_BACK_S - 2.5)
        np.testing.assert_allclose(world.people_positions()[0], stuck, atol=1e-9)
        seconds(world, 2.0)
        assert not world.people_waiting()[0]
        assert world.people_positions()[0][1] < stuck[1] - 0.3  # back toward where they came from
        assert world.collision_count == 0


def test_a_person_walks_back_and_forth_along_the_path():
    person = {"path": [[1.0, 1.0], [2.0, 1.0], [2.0, 2.0]], "speed": 1.0, "pause_s": 0.5}
    with make_world(scenario((4.5, 3.0, 0.0), world={"people": [person]})) as world:
        seconds(world, 1.5)
        np.testing.assert_allclose(world.people_positions()[0], [2.0, 1.5], atol=0.01)
        seconds(world, 1.0)  # reaches the end at 2.0 s, pauses until 2.5 s
        np.testing.assert_allclose(world.people_positions()[0], [2.0, 2.0], atol=0.01)
        seconds(world, 1.0)
        np.testing.assert_allclose(world.people_positions()[0], [2.0, 1.0], atol=0.01)


def test_driving_into_a_standing_person_counts_a_contact_with_that_person():
    person = {"path": [[4.5, 2.0], [4.5, 2.05]], "speed": 0.01, "radius": 0.25}
    with make_world(scenario((3.0, 2.0, 0.0), world={"people": [person]})) as world:
        world.set_base_command(0.4, 0.0, 0.0)
        seconds(world, 4.0)
        assert world.new_contacts() == ["person_0"]
        assert world.true_pose()[0] == pytest.approx(4.5 - 0.25 - BASE_RADIUS, abs=0.06)


# ---- camera -----------------------------------------------------------------------------


@pytest.mark.parametrize("offset", [0.25, 0.75])
def test_camera_intrinsics_put_edges_where_the_renderer_draws_them(offset):
    """A thin box's edges, placed ``offset`` px right of and below the principal point."""
    width, height, distance = 160, 120, 1.0
    K = camera_intrinsics(width, height, 60.0)
    focal, cx, cy = K[0, 0], K[0, 2], K[1, 2]
    start = (1.0, 2.0, 0.0)
    with make_world(scenario(start)) as world:
        seconds(world, 0.5)
        camera = world.true_link_pose("camera_optical_frame")[:3, 3]
    edge_y = camera[1] - offset * distance / focal  # image x grows toward world -y
    top = camera[2] - offset * distance / focal  # image y grows downward
    box = {
        "center": [camera[0] + distance + 0.005, edge_y - 1.0],
        "size": [0.01, 2.0],
        "height": top,
    }
    with make_world(scenario(start, wall_height=0.5, world={"boxes": [box]})) as world:
        seconds(world, 0.5)
        np.testing.assert_allclose(
            world.true_link_pose("camera_optical_frame")[:3, 3], camera, atol=1e-6
        )
        _, depth = world.render_camera(width, height, 60.0)
    on_box = depth < 1.5
    first_column = int(np.argmax(on_box[height - 5]))
    first_row = int(np.argmax(on_box[:, width - 5]))
    assert first_column - 1 < cx + offset <= first_column
    assert first_row - 1 < cy + offset <= first_row
    assert depth[height - 5, width - 5] == pytest.approx(distance, abs=0.005)


def test_the_camera_sees_nothing_of_the_bodies_only_rays_and_contacts_use():
    """The laser's proxy mesh (and a ROS map's wall compounds) have no visual shape; pybullet
    would draw their collision shapes instead, a second white copy of the walls over the real
    ones. Removing them must change no pixel of what the camera sees."""
    box = {"center": [4.5, 2.0], "size": [0.6, 0.6]}
    with make_world(scenario((1.0, 2.2, 0.0), world={"boxes": [box]})) as world:
        seconds(world, 0.3)
        ray_only = [body for body, name in world._body_names.items() if name == "laser_proxy"]
        assert ray_only
        rgb, depth = world.render_camera(160, 120, 60.0)
        for body in ray_only:
            pb.removeBody(body, physicsClientId=world._client)
        rgb_without, depth_without = world.render_camera(160, 120, 60.0)
    np.testing.assert_array_equal(rgb, rgb_without)
    np.testing.assert_array_equal(depth, depth_without)


def test_the_camera_detects_a_wall_tag_at_its_true_pose():
    """A 0.16 m tag 1 m away, seen 0.4 rad off its normal (head-on views pin its tilt less)."""
    tag = {"id": 17, "position": [WALL_FACE_EAST, 2.0, 1.3], "yaw": math.pi, "size": 0.16}
    view = 0.4
    start = (WALL_FACE_EAST - math.cos(view), 2.0 + math.sin(view), -view)
    with make_world(scenario(start, wall_height=2.0, world={"tags": [tag]})) as world:
        seconds(world, 0.3)
        rgb, _ = world.render_camera(640, 480, 60.0)
        detections = detect_tags(rgb, camera_intrinsics(640, 480, 60.0), None, 0.16)
        assert [d.id for d in detections] == [17]
        seen = world.true_link_pose("camera_optical_frame") @ detections[0].camera_T_tag
        truth = world.wall_tag_poses()[17]
    assert np.linalg.norm(seen[:3, 3] - truth[:3, 3]) < 0.02
    assert rotation_angle(seen, truth) < 0.05


def test_the_camera_sees_the_hand_tag_when_the_hand_is_before_the_chest():
    pose = {
        "arm_joint_2": 0.4,
        "arm_joint_4": 1.3,
        "arm_joint_6": 0.3,
        "head_tilt_joint": 0.75,
        "head_pan_joint": -0.35,
    }
    with make_world(scenario()) as world:
        world.set_joint_targets(pose)
        seconds(world, 2.0)
        rgb, _ = world.render_camera(640, 480, 60.0)
        K = camera_intrinsics(640, 480, 60.0)
        detections = detect_tags(rgb, K, None, {HAND_TAG_ID: world.hand_tag_size})
        assert [d.id for d in detections] == [HAND_TAG_ID]
        camera_T_truth = (
            invert_transform(world.true_link_pose("camera_optical_frame"))
            @ world.true_hand_tag_pose()
        )
    seen = detections[0].camera_T_tag
    assert np.linalg.norm(seen[:3, 3] - camera_T_truth[:3, 3]) < 0.01
    assert rotation_angle(seen, camera_T_truth) < 0.05


def test_a_window_render_is_the_whole_image_cut_to_it_and_finds_the_same_hand_pose():
    """A region-of-interest readout (render_camera(roi=...)): the window holds the whole
    render's pixels (to one intensity level), the rest is black without depth, and the hand
    tag's pose measured in it is the whole image's."""
    from robocog.perception.roi import points_window, square_corners

    pose = {"arm_joint_2": 0.4, "arm_joint_4": 1.3, "arm_joint_6": 0.3,
            "head_tilt_joint": 0.75, "head_pan_joint": -0.35}
    K = camera_intrinsics(640, 480, 60.0)
    with make_world(scenario()) as world:
        world.set_joint_targets(pose)
        seconds(world, 2.0)
        rgb, depth = world.render_camera(640, 480, 60.0)
        camera_T_tag = (invert_transform(world.true_link_pose("camera_optical_frame"))
                        @ world.true_hand_tag_pose())
        roi = points_window(square_corners(camera_T_tag, world.hand_tag_size), K, 640, 480, 0.03)
        assert roi is not None
        u0, v0, u1, v1 = roi
        assert (u1 - u0) * (v1 - v0) < 0.1 * 640 * 480
        cut_rgb, cut_depth = world.render_camera(640, 480, 60.0, roi)
    assert cut_rgb.shape == rgb.shape and cut_depth.shape == depth.shape
    window = np.abs(cut_rgb[v0:v1, u0:u1].astype(int) - rgb[v0:v1, u0:u1])
    assert window.max() <= 1 and np.mean(window.max(axis=2) == 0) > 0.99
    outside = np.ones(depth.shape, dtype=bool)
    outside[v0:v1, u0:u1] = False
    assert not cut_rgb[outside].any() and np.isinf(cut_depth[outside]).all()
    whole = detect_tags(rgb, K, None, {HAND_TAG_ID: world.hand_tag_size})
    cut = detect_tags(cut_rgb, K, None, {HAND_TAG_ID: world.hand_tag_size})
    assert [d.id for d in cut] == [HAND_TAG_ID] == [d.id for d in whole]
    assert np.linalg.norm(cut[0].camera_T_tag[:3, 3] - whole[0].camera_T_tag[:3, 3]) < 5e-4
    assert rotation_angle(cut[0].camera_T_tag, whole[0].camera_T_tag) < 5e-3


def test_a_render_has_the_requested_size_and_metric_depth():
    with make_world(scenario((WALL_FACE_EAST - 2.0, 2.0, 0.0), wall_height=2.0)) as world:
        rgb, depth = world.render_camera(320, 240, 60.0)
        camera_x = world.true_link_pose("camera_optical_frame")[0, 3]
    assert rgb.shape == (240, 320, 3) and rgb.dtype == np.uint8
    assert depth.shape == (240, 320) and depth.dtype == np.float32
    assert depth[119, 160] == pytest.approx(WALL_FACE_EAST - camera_x, abs=0.005)


# ---- worlds -----------------------------------------------------------------------------


def test_two_worlds_in_one_process_do_not_interfere():
    with (
        make_world(scenario((2.0, 2.0, 0.0))) as first,
        make_world(scenario((2.0, 2.0, 0.0))) as second,
    ):
        first.set_base_command(0.5, 0.0, 0.0)
        seconds(first, 1.0)
        seconds(second, 1.0)
        assert first.true_pose()[0] > 2.3
        assert second.true_pose()[0] == pytest.approx(2.0, abs=1e-3)
        assert first.time == second.time == pytest.approx(1.0)


def test_the_same_seed_and_commands_give_the_same_run():
    person = {"path": [[1.0, 3.0], [5.0, 3.0]], "speed": 0.7}
    runs = []
    for _ in range(2):
        with make_world(scenario((1.0, 1.0, 0.0), world={"people": [person]}), seed=5) as world:
            readings: list[tuple[float, float, float]] = []
            drive_pattern(world, readings)
            ranges, _ = world.scan()
            runs.append((np.array(readings), ranges, world.true_pose(), world.people_positions()))
    for first, second in zip(*runs, strict=True):
        np.testing.assert_array_equal(first, second)


def test_a_missing_urdf_is_a_clear_error():
    with pytest.raises(FileNotFoundError, match="no_such_robot.urdf"):
        make_world(scenario(urdf="robots/no_such_robot.urdf"))


# ---- tags (robocog.perception.tags, the textures and the detector the simulator relies on) ---------


def test_a_tag_plate_is_the_black_square_inside_a_one_cell_white_border():
    image = tag_image(42, pixels=200)
    assert image.shape == (200, 200) and image.dtype == np.uint8
    border = 200 // 10
    assert np.all(image[:border] == 255) and np.all(image[:, -border:] == 255)
    assert np.all(image[border, border:-border] == 0)  # the black frame starts one cell in
    assert BLACK_FRACTION == pytest.approx(0.8)


def test_tag_textures_are_written_once_and_reused(tmp_path):
    first = write_tag_texture(5, tmp_path)
    stamp = first.stat().st_mtime_ns
    second = write_tag_texture(5, tmp_path)
    assert first == second and first.suffix == ".png"
    assert second.stat().st_mtime_ns == stamp


def test_an_unknown_tag_id_is_refused():
    with pytest.raises(ValueError, match="587"):
        tag_image(587)


def test_detect_tags_recovers_the_pose_of_a_synthetic_tag():
    """A plate warped into a 640x480 view by a known camera_T_tag comes back as that pose."""
    K = np.array([[500.0, 0.0, 320.0], [0.0, 500.0, 240.0], [0.0, 0.0, 1.0]])
    size = 0.1
    plate = size / BLACK_FRACTION
    camera_T_tag = make_transform(
        rot_axis(np.array([0.0, 1.0, 0.0]), 0.5) @ rot_axis(np.array([1.0, 0.0, 0.0]), np.pi),
        np.array([0.05, -0.03, 0.6]),
    )  # facing the camera (tag z toward it), turned 0.5 rad about the vertical
    pixels = 400
    # plate pixel (u, v) -> tag frame point (x right, y up), then through K
    to_tag = np.array(
        [[plate / pixels, 0.0, -plate / 2], [0.0, -plate / pixels, plate / 2], [0.0, 0.0, 1.0]]
    )
    columns = camera_T_tag[:3, [0, 1, 3]]
    homography = K @ columns @ to_tag
    view = cv2.warpPerspective(
        tag_image(9, pixels), homography, (640, 480), flags=cv2.INTER_AREA, borderValue=128
    )
    detections = detect_tags(view, K, None, size)
    assert [d.id for d in detections] == [9]
    seen = detections[0].camera_T_tag
    assert np.linalg.norm(seen[:3, 3] - camera_T_tag[:3, 3]) < 0.003
    assert rotation_angle(seen, camera_T_tag) < 0.02

"""Eq. 1 path controller: inhibition by curvature and offset, limits, goal, safety."""

from __future__ import annotations

import numpy as np

from robocog.navigation.band import ElasticBand
from robocog.navigation.controller import (
    ControllerConfig,
    PathController,
    Twist,
    front_distance,
    path_geometry,
)
from robocog.navigation.freespace import MapCollision, build_prm
from robocog.geometry import point_segment_distance
from robocog.navigation.planner import GraphPlanner

STRAIGHT = np.array([[0.0, 0.0], [6.0, 0.0]])


def settle(
    controller: PathController, pose: np.ndarray, path: np.ndarray, ticks: int = 60
) -> Twist:
    """Command the same situation until the acceleration limits have caught up."""
    twist = Twist(0.0, 0.0, 0.0)
    for _ in range(ticks):
        twist = controller.command(pose, path, 0.1)
    return twist


def test_on_a_straight_path_the_robot_drives_at_full_speed() -> None:
    config = ControllerConfig()
    twist = settle(PathController(config), np.array([0.0, 0.0, 0.0]), STRAIGHT)
    assert abs(twist.vx - config.max_speed) < 1e-9
    assert abs(twist.wz) < 1e-9 and abs(twist.vy) < 1e-9


def test_speed_falls_on_a_tightly_curved_path() -> None:
    curve = np.array([[0.0, 0.0], [0.3, 0.0], [0.3, 0.3], [0.0, 0.3], [0.0, 3.0]])
    gentle = np.column_stack([np.linspace(0.0, 6.0, 30), 0.05 * np.linspace(0.0, 6.0, 30) ** 1.2])
    pose = np.array([0.0, 0.0, 0.0])
    curved = settle(PathController(), pose, curve)
    straight = settle(PathController(), pose, gentle)
    assert path_geometry(pose, curve, 0.8).curvature > 2.0
    assert curved.vx < 0.3 * straight.vx


def test_speed_falls_when_far_off_the_path_and_the_robot_turns_toward_it() -> None:
    near = settle(PathController(), np.array([0.0, -0.05, 0.0]), STRAIGHT)
    far = settle(PathController(), np.array([0.0, -1.5, 0.0]), STRAIGHT)
    assert far.vx < 0.5 * near.vx
    assert far.wz > 0.0  # path on the left: turn left
    assert far.vy > 0.0  # and a small lateral correction toward it


def test_a_robot_facing_away_turns_on_the_spot() -> None:
    twist = settle(PathController(), np.array([0.0, 0.0, np.pi]), STRAIGHT)
    assert abs(twist.vx) < 0.01
    assert abs(twist.wz) == PathController().config.max_angular_speed


def test_signed_offset_and_heading_error_follow_the_conventions() -> None:
    geometry = path_geometry(np.array([1.0, -0.5, 0.3]), STRAIGHT, 0.8)
    assert abs(geometry.offset - 0.5) < 1e-12  # path on the robot's left: positive
    assert abs(geometry.heading_error + 0.3) < 1e-12
    assert abs(geometry.remaining - 5.0) < 1e-12


def test_the_robot_slows_near_the_goal_and_stops_within_tolerance() -> None:
    controller = PathController()
    far = settle(controller, np.array([0.0, 0.0, 0.0]), STRAIGHT)
    close = settle(controller, np.array([5.8, 0.0, 0.0]), STRAIGHT)
    assert close.vx < 0.5 * far.vx and not controller.goal_reached
    stopped = controller.command(np.array([5.95, 0.0, 0.0]), STRAIGHT, 0.1)
    assert stopped == Twist(0.0, 0.0, 0.0) and controller.goal_reached


def test_an_empty_path_stops_the_robot() -> None:
    controller = PathController()
    settle(controller, np.array([0.0, 0.0, 0.0]), STRAIGHT)
    assert controller.command(np.array([0.0, 0.0, 0.0]), np.empty((0, 2)), 0.1) == Twist(
        0.0, 0.0, 0.0
    )


def test_acceleration_is_limited() -> None:
    config = ControllerConfig(max_linear_acceleration=0.5)
    controller = PathController(config)
    first = controller.command(np.array([0.0, 0.0, 0.0]), STRAIGHT, 0.1)
    second = controller.command(np.array([0.0, 0.0, 0.0]), STRAIGHT, 0.1)
    assert abs(first.vx - 0.05) < 1e-9 and abs(second.vx - 0.1) < 1e-9


def test_safety_scale_stops_the_advance_when_something_is_close_ahead() -> None:
    controller = PathController()
    config = controller.config
    assert controller.safety_scale(config.safety_stop_distance - 0.01) == 0.0
    assert controller.safety_scale(float("inf")) == 1.0
    assert (
        0.0
        < controller.safety_scale(0.5 * (config.safety_stop_distance + config.safety_slow_distance))
        < 1.0
    )
    settle(controller, np.array([0.0, 0.0, 0.0]), STRAIGHT)
    stopped = controller.command(np.array([0.0, 0.0, 0.0]), STRAIGHT, 0.1, speed_scale=0.0)
    assert stopped.vx == 0.0 and stopped.vy == 0.0


def test_front_distance_is_the_free_travel_of_the_robot_disc() -> None:
    points = np.array([[2.0, 0.0], [0.5, 1.0], [-0.3, 0.0], [1.2, -0.18], [0.8, 0.4]])
    assert abs(front_distance(points, radius=0.3) - (1.2 - 0.24)) < 1e-12
    assert front_distance(np.array([[0.1, 0.0]]), radius=0.3) == 0.0
    assert front_distance(np.empty((0, 2)), radius=0.3) == float("inf")


def test_closed_loop_the_robot_follows_an_l_shaped_path_to_the_goal() -> None:
    path = np.array([[0.0, 0.0], [3.0, 0.0], [3.0, 3.0]])
    controller = PathController()
    _, worst = drive_closed_loop(controller, np.array([0.0, 0.2, 0.3]), path)
    assert controller.goal_reached
    assert worst < 0.25


def drive_closed_loop(
    controller: PathController, pose: np.ndarray, path: np.ndarray, dt: float = 0.05
) -> tuple[float, float]:
    """Integrate the controller's commands (an ideal omnidirectional base) until the goal or
    60 s: (time taken s, worst distance m from the path after the first 2 s)."""
    worst = 0.0
    for tick in range(1200):
        twist = controller.command(pose, path, dt)
        if controller.goal_reached:
            break
        c, s = np.cos(pose[2]), np.sin(pose[2])
        pose = pose + dt * np.array(
            [c * twist.vx - s * twist.vy, s * twist.vx + c * twist.vy, twist.wz]
        )
        if tick > 40:
            worst = max(
                worst,
                float(point_segment_distance(pose[:2], np.hstack([path[:-1], path[1:]])).min()),
            )
    return tick * dt, worst


def laser_scan(origin: np.ndarray, segments: np.ndarray, rays: int = 361) -> np.ndarray:
    """World-frame hits (K, 2) of rays all around origin against segments (M, 4)."""
    angles = np.linspace(-np.pi, np.pi, rays, endpoint=False)
    direction = np.column_stack([np.cos(angles), np.sin(angles)])
    start, edge = segments[:, :2], segments[:, 2:] - segments[:, :2]
    w = start - origin  # (M, 2)
    denominator = (
        direction[:, None, 0] * edge[None, :, 1] - direction[:, None, 1] * edge[None, :, 0]
    )
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (w[None, :, 0] * edge[None, :, 1] - w[None, :, 1] * edge[None, :, 0]) / denominator
        u = (w[None, :, 0] * direction[:, None, 1] - w[None, :, 1] * direction[:, None, 0]) / (
            denominator
        )
    hit = (t > 0.0) & (u >= 0.0) & (u <= 1.0) & np.isfinite(t)
    rng = np.where(hit, t, np.inf).min(axis=1)
    seen = np.isfinite(rng)
    return origin + rng[seen, None] * direction[seen]


def test_planner_band_and_controller_drive_through_a_door_without_touching_walls() -> None:
    segments = np.array(
        [
            [0.0, 0.0, 8.0, 0.0],
            [8.0, 0.0, 8.0, 4.0],
            [8.0, 4.0, 0.0, 4.0],
            [0.0, 4.0, 0.0, 0.0],
            [4.0, 0.0, 4.0, 1.5],
            [4.0, 2.5, 4.0, 4.0],
        ]
    )
    collision = MapCollision(segments, 0.3, 0.05)
    planner = GraphPlanner(
        build_prm(collision, 300, np.random.default_rng(0)), collision, np.random.default_rng(0)
    )
    pose = np.array([1.0, 0.8, 0.0])
    band, controller = ElasticBand(), PathController()
    band.set_path(planner.plan(pose[:2], np.array([7.0, 3.2])).path)
    dt, closest_wall = 0.05, np.inf
    for _ in range(1200):
        hits = laser_scan(pose[:2], segments)
        state = band.update(pose[:2], hits, segments)
        if band.done:
            break
        c, s = np.cos(pose[2]), np.sin(pose[2])
        in_base = (hits - pose[:2]) @ np.array([[c, -s], [s, c]])
        scale = controller.safety_scale(front_distance(in_base, radius=0.32))
        twist = controller.command(pose, state.nodes, dt, scale)
        pose = pose + dt * np.array(
            [c * twist.vx - s * twist.vy, s * twist.vx + c * twist.vy, twist.wz]
        )
        closest_wall = min(closest_wall, float(point_segment_distance(pose[:2], segments).min()))
    assert band.done
    assert np.linalg.norm(pose[:2] - [7.0, 3.2]) < 0.15
    assert closest_wall > 0.3


def test_a_goal_in_front_of_a_box_is_within_free_travel_and_one_beyond_it_is_not() -> None:
    from robocog.navigation.controller import goal_within_free_travel

    pose = np.array([0.0, 0.0, 0.0])
    # the box leaves 0.25 m of free travel; the goal 0.3 m ahead needs 0.2 m (tolerance 0.1)
    assert goal_within_free_travel(pose, np.array([0.3, 0.02]), 0.25, 0.1)
    assert not goal_within_free_travel(pose, np.array([0.5, 0.0]), 0.25, 0.1)  # past the box
    assert not goal_within_free_travel(pose, np.array([0.3, 0.3]), 0.25, 0.1)  # off the heading
    assert not goal_within_free_travel(pose, np.array([-0.3, 0.0]), 0.25, 0.1)  # behind


# ---- omnidirectional following (omni_cone > 0: what the controller actor uses) -------------

OMNI = ControllerConfig(omni_cone=float(np.radians(60.0)))


def test_omni_a_robot_heading_askew_translates_along_the_path_at_full_speed() -> None:
    pose = np.array([0.0, 0.0, 0.6])  # 34 degrees off the path, within the cone
    controller = PathController(OMNI)
    twist = settle(controller, pose, STRAIGHT)
    c, s = np.cos(pose[2]), np.sin(pose[2])
    world = np.array([c * twist.vx - s * twist.vy, s * twist.vx + c * twist.vy])
    assert abs(np.hypot(*world) - OMNI.max_speed) < 1e-6
    assert abs(world[1]) < 1e-6 and world[0] > 0.0  # along the path, not along the heading
    assert twist.wz < 0.0  # and the heading turns to the path
    assert abs(controller.motion_direction(pose, STRAIGHT) + 0.6) < 1e-9


def test_omni_a_path_behind_the_robot_is_turned_to_first_never_driven_backward() -> None:
    pose = np.array([0.0, 0.0, np.pi])
    controller = PathController(OMNI)
    twist = settle(controller, pose, STRAIGHT)
    assert np.hypot(twist.vx, twist.vy) < 0.01 and abs(twist.wz) == OMNI.max_angular_speed
    assert abs(controller.motion_direction(pose, STRAIGHT)) <= np.pi / 2 + 1e-9


def test_omni_a_bend_keeps_the_lateral_acceleration_within_its_limit() -> None:
    radius = 0.5
    angles = np.linspace(-np.pi / 2, np.pi / 2, 60)
    bend = np.column_stack([radius * np.cos(angles), radius * np.sin(angles) + radius])
    pose = np.array([bend[10, 0], bend[10, 1], float(angles[10] + np.pi / 2)])
    twist = settle(PathController(OMNI), pose, bend)
    speed = float(np.hypot(twist.vx, twist.vy))
    assert speed ** 2 / radius <= OMNI.max_lateral_acceleration * 1.15
    assert speed > 0.3


def test_omni_closed_loop_follows_an_l_shaped_path_faster_than_eq1() -> None:
    path = np.array([[0.0, 0.0], [3.0, 0.0], [3.0, 3.0]])
    times, worsts = {}, {}
    for name, config in (("eq1", ControllerConfig()), ("omni", OMNI)):
        controller = PathController(config)
        times[name], worsts[name] = drive_closed_loop(controller, np.array([0.0, 0.2, 2.0]), path)
        assert controller.goal_reached, name
    assert worsts["omni"] < 0.25  # eq. 1 swings 0.29 m wide, turning while it drives
    assert times["omni"] < 0.85 * times["eq1"]

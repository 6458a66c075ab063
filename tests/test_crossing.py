"""The crossing policy's giving way, on hand-made tracks and laser returns (no simulator)."""

from __future__ import annotations

import math

import numpy as np

from robocog.navigation.crossing import CrossingConfig, decide

CONFIG = CrossingConfig()


def wall(x0: float, y0: float, x1: float, y1: float, step: float = 0.02) -> np.ndarray:
    n = int(math.hypot(x1 - x0, y1 - y0) / step) + 1
    return np.column_stack([np.linspace(x0, x1, n), np.linspace(y0, y1, n)])


def walker(x: float, y: float, vx: float, vy: float, **extra: object) -> dict[str, object]:
    return {"id": 1, "x": x, "y": y, "vx": vx, "vy": vy, "moving": True, "moved": True,
            "static_s": 0.0, **extra}


def test_in_a_door_the_robot_gets_out_of_the_walkers_way_ahead_of_them() -> None:
    # jambs 0.45 m either side along x; someone walks down through the door at the robot
    points = np.vstack([wall(0.45, -0.4, 0.45, 0.4), wall(-0.45, -0.4, -0.45, 0.4)])
    pose = np.array([0.0, 0.0, 0.0])
    decision = decide(pose, pose[:2].reshape(1, 2), [walker(0.0, 1.2, 0.0, -0.5)], points, CONFIG)
    assert decision.mode == "giving_way"
    assert decision.escape[1] < -0.3 and abs(decision.escape[0]) < 0.05  # down, ahead of them


def test_in_the_open_the_robot_steps_aside_from_the_walkers_line() -> None:
    pose = np.array([0.0, 0.0, 0.0])
    decision = decide(pose, pose[:2].reshape(1, 2), [walker(1.5, 0.1, -0.5, 0.0)],
                      np.zeros((0, 2)), CONFIG)
    assert decision.mode == "giving_way"
    assert decision.escape[1] < -0.3  # away from their line, which passes 0.1 m to its left


def test_a_chosen_way_out_is_kept_while_it_has_room() -> None:
    pose = np.array([0.0, 0.0, 0.0])
    straight_at = [walker(1.5, 0.0, -0.5, 0.0)]  # on neither side
    first = decide(pose, pose[:2].reshape(1, 2), straight_at, np.zeros((0, 2)), CONFIG)
    other_way = -first.escape
    kept = decide(pose, pose[:2].reshape(1, 2), straight_at, np.zeros((0, 2)), CONFIG,
                  previous="giving_way", previous_escape=other_way)
    np.testing.assert_allclose(kept.escape, other_way)


def test_the_robot_does_not_retreat_into_what_its_laser_cannot_see() -> None:
    # a corridor 0.9 m wide; someone walks at the robot from ahead; behind it is unseen
    points = np.vstack([wall(-1.0, 0.45, 3.0, 0.45), wall(-1.0, -0.45, 3.0, -0.45)])
    points = points[np.abs(np.arctan2(points[:, 1], points[:, 0])) <= math.radians(135.0)]
    pose = np.array([0.0, 0.0, 0.0])
    decision = decide(pose, pose[:2].reshape(1, 2), [walker(1.5, 0.0, -0.5, 0.0)], points, CONFIG)
    assert decision.escape is None or decision.escape[0] > -0.2  # never straight back


def test_someone_who_walked_at_the_robot_and_waits_in_front_of_it_is_given_way() -> None:
    pose = np.array([0.0, 0.0, 0.0])
    waiting = walker(0.0, 0.62, 0.0, 0.0, moving=False, static_s=2.0, walk_vx=0.0, walk_vy=-0.5)
    decision = decide(pose, np.array([[0.0, 2.0]]), [waiting], np.zeros((0, 2)), CONFIG)
    assert decision.mode == "giving_way"
    long_ago = dict(waiting, static_s=30.0)
    assert decide(pose, np.array([[0.0, 2.0]]), [long_ago], np.zeros((0, 2)), CONFIG).mode != (
        "giving_way"
    )


def test_in_a_door_someone_waiting_for_the_robot_is_not_given_way_by_a_useless_side_step() -> None:
    # the robot stands in a door facing down into a room (jambs 0.45 m either side); someone
    # walked up at it and waits 0.07 m in front of its disc. No side step clears their line
    # and back is blind: it must not shuffle left and right in the door (it passes them by
    # its band, or its safety stop and back-off handle it)
    jambs = np.vstack([wall(0.45, -0.4, 0.45, 0.4), wall(-0.45, -0.4, -0.45, 0.4)])
    pose = np.array([0.0, 0.0, -math.pi / 2])
    c, s = math.cos(pose[2]), math.sin(pose[2])
    points = jambs @ np.array([[c, -s], [s, c]])  # world -> base
    points = points[np.abs(np.arctan2(points[:, 1], points[:, 0])) <= math.radians(135.0)]
    waiting = walker(0.0, -0.62, 0.0, 0.0, moving=False, static_s=2.0, walk_vx=0.0, walk_vy=0.5)
    decision = decide(pose, np.array([[0.0, -2.0]]), [waiting], points, CONFIG)
    assert decision.escape is None and decision.mode != "cornered"
    # in the open the same person is given way to, by a step that clears their line
    open_decision = decide(pose, np.array([[0.0, -2.0]]), [waiting], np.zeros((0, 2)), CONFIG)
    assert open_decision.mode == "giving_way" and abs(open_decision.escape[0]) > 0.3


def test_someone_walking_at_where_the_robot_is_is_passed_when_its_path_leads_out_of_their_way(
) -> None:
    # the robot drives east along a corridor at 0.5 m/s; someone comes up out of a door
    # 1.3 m to its south, walking north at where it is now. Driving on takes it out of
    # their way: no step back against its own way
    pose = np.array([0.0, 0.0, 0.0])
    east = np.array([[1.0, 0.0], [4.0, 0.0]])
    out_of_door = [walker(0.0, -1.3, 0.0, 0.5)]
    driving = decide(pose, east, out_of_door, np.zeros((0, 2)), CONFIG, speed=0.5)
    assert driving.escape is None and driving.scale == 1.0
    # standing, or with its path leading into them, it still gives way
    assert decide(pose, east, out_of_door, np.zeros((0, 2)), CONFIG).mode == "giving_way"
    south = np.array([[0.0, -1.0], [0.0, -4.0]])
    into = decide(np.array([0.0, 0.0, -math.pi / 2]), south, out_of_door, np.zeros((0, 2)),
                  CONFIG, speed=0.5)
    assert into.mode == "giving_way"
    # and so it does when someone else stops it (it will not drive on after all)
    ahead = walker(1.4, -1.0, 0.0, 0.5, id=2)  # crosses its path ahead: it slows
    stopped = decide(pose, east, out_of_door + [ahead], np.zeros((0, 2)), CONFIG, speed=0.5)
    assert stopped.mode == "giving_way" and stopped.track_id == 1


def test_waiting_for_someone_paused_at_the_end_of_their_walk_is_done_beside_their_line() -> None:
    # the robot is about to go up through a door; someone walked up through it and paused
    # just beyond it (a pacing person about to walk back down): it steps off their line to
    # wait, sideways (never back down ahead of them), and waits once it is off it
    pose = np.array([0.0, 0.0, math.pi / 2])
    up = np.array([[0.0, 1.0], [0.0, 3.0]])
    paused = walker(0.05, 1.25, 0.0, 0.0, moving=False, static_s=0.5, walk_vx=0.0, walk_vy=0.5)
    step = decide(pose, up, [paused], np.zeros((0, 2)), CONFIG)
    assert step.mode == "giving_way" and abs(step.escape[0]) > 0.3 and abs(step.escape[1]) < 0.05
    beside = np.array([0.8, 0.0, math.pi / 2])
    assert decide(beside, up, [paused], np.zeros((0, 2)), CONFIG).mode == "waiting"


def test_waiting_on_a_paused_persons_line_with_the_way_off_it_unseen_turns_to_look_there() -> None:
    # crowded_flat, seed 23 with glides: in a room below a door, facing east, the robot waits
    # on the line of someone paused just beyond the door (they will walk back down at it).
    # The step off their line, west (away from it), is behind the laser's field of view, and
    # east crosses their line: it waited there, and when they came back it retreated ahead of
    # them to the room's far wall, again and again (120 s, 30 m driven for a 5.5 m goal).
    # Standing, it turns to look west; once it sees room there it steps off the line.
    pose = np.array([5.8, 2.5, 0.2])
    up = np.array([[6.0, 3.2], [7.0, 4.0]])
    paused = walker(6.05, 3.75, 0.0, 0.0, moving=False, static_s=0.5, walk_vx=0.0, walk_vy=0.5)
    east_wall = wall(8.0, 0.0, 8.0, 3.2) - pose[:2]  # in the base frame (yaw 0.2, near enough)
    waiting = decide(pose, up, [paused], east_wall, CONFIG)
    assert waiting.mode == "waiting" and waiting.escape is None
    assert waiting.turn is not None and abs(abs(waiting.turn) - math.pi) < 0.1  # west
    # facing west now, the laser sees the room's width that way: it steps off their line
    turned = np.array([5.8, 2.5, math.pi - 0.3])
    step = decide(turned, up, [paused], np.zeros((0, 2)), CONFIG)
    assert step.mode == "giving_way" and step.escape[0] < -0.3

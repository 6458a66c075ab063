"""Elastic band: forces, contraction, blocking, pruning behind the robot, done at the goal."""

from __future__ import annotations

import numpy as np

from robocog.navigation.band import BandConfig, ElasticBand
from robocog.geometry import point_segment_distance

ROBOT = np.array([0.0, 0.0])


def straight_band(length: float = 4.0) -> ElasticBand:
    band = ElasticBand()
    band.set_path(np.array([[0.0, 0.0], [length, 0.0]]))
    return band


def test_a_point_obstacle_near_the_band_pushes_it_away() -> None:
    band = straight_band()
    obstacle = np.array([[2.0, 0.1]])
    first = band.update(ROBOT, obstacle)
    for _ in range(5):
        state = band.update(ROBOT, obstacle)
    near = np.abs(state.nodes[:, 0] - 2.0) < 0.2
    assert np.all(state.nodes[near, 1] < -0.2)  # pushed to the side away from the point
    assert state.min_clearance > first.min_clearance >= 0.0
    assert state.min_clearance > 0.3 and not state.blocked
    assert 0.3 < state.deformation < 1.0


def test_an_obstacle_sitting_on_the_band_deforms_it_without_raising() -> None:
    band = straight_band()
    on_path = np.array([[2.0, 0.0]])
    states = [band.update(ROBOT, on_path) for _ in range(8)]
    assert states[-1].min_clearance > 0.3 and not states[-1].blocked
    assert states[-1].deformation > 0.3


def test_a_slack_band_contracts_toward_the_straight_line() -> None:
    band = ElasticBand()
    x = np.linspace(0.0, 4.0, 17)
    slack = np.column_stack([x, 0.4 * np.sin(np.pi * x)])
    band.set_path(slack)
    # Corridor walls 0.9 m either side: every node feels them, so no node is dropped as
    # redundant and the band must contract by its internal force.
    walls = np.array([[-1.0, -0.9, 5.0, -0.9], [-1.0, 0.9, 5.0, 0.9]])
    lengths = [band.update(ROBOT, None, walls).length for _ in range(40)]
    slack_length = float(np.linalg.norm(np.diff(slack, axis=0), axis=1).sum())
    assert lengths[0] < slack_length
    assert lengths[-1] < lengths[0]
    assert lengths[-1] < 4.05


def test_a_slack_band_with_nothing_near_snaps_straight() -> None:
    band = ElasticBand()
    x = np.linspace(0.0, 4.0, 17)
    band.set_path(np.column_stack([x, 0.4 * np.sin(np.pi * x)]))
    state = band.update(ROBOT)
    assert abs(state.length - 4.0) < 1e-9
    assert np.allclose(state.nodes[:, 1], 0.0)


def test_a_wall_of_points_across_the_band_blocks_it() -> None:
    band = straight_band()
    wall = np.column_stack([np.full(81, 2.0), np.linspace(-2.0, 2.0, 81)])
    for _ in range(5):
        state = band.update(ROBOT, wall)
    assert state.blocked and state.blocked_reason == "clearance"
    assert state.min_clearance < band.config.robot_radius


def test_a_person_crossing_deforms_the_band_and_it_restores_afterwards() -> None:
    band = straight_band()
    facing = np.linspace(np.pi / 2, 3 * np.pi / 2, 15)  # the half of the person the laser sees
    body = 0.25 * np.column_stack([np.cos(facing), np.sin(facing)])
    deformations = []
    for y in np.arange(1.5, -0.6, -0.1):  # walking across the band at x = 2, then out of sight
        deformations.append(band.update(ROBOT, body + [2.0, y]).deformation)
    for _ in range(60):
        restored = band.update(ROBOT, np.empty((0, 2)))
    assert max(deformations) > 0.3
    assert restored.deformation < 0.05 and not restored.blocked
    assert abs(restored.length - 4.0) < 0.02


def test_a_band_dragged_far_off_the_plan_is_reported_blocked() -> None:
    band = ElasticBand(BandConfig(restore_slack=np.inf))  # never restored to the plan
    band.set_path(np.array([[0.0, 0.0], [4.0, 0.0]]))
    facing = np.linspace(np.pi / 2, 3 * np.pi / 2, 15)
    body = 0.25 * np.column_stack([np.cos(facing), np.sin(facing)])
    states = [band.update(ROBOT, body + [2.0, y]) for y in np.arange(1.5, -3.0, -0.1)]
    assert states[-1].blocked and states[-1].blocked_reason == "deformation"
    assert states[-1].min_clearance > band.config.robot_radius


def test_a_band_swept_along_by_a_person_snaps_back_once_they_are_past_the_plan() -> None:
    band = straight_band()
    facing = np.linspace(np.pi / 2, 3 * np.pi / 2, 15)
    body = 0.25 * np.column_stack([np.cos(facing), np.sin(facing)])
    states = {}
    for y in np.arange(1.5, -3.0, -0.1):  # the same walk, the person still in sight
        states[round(float(y), 1)] = band.update(ROBOT, body + [2.0, y])
    assert max(state.deformation for state in states.values()) > 1.2  # swept along
    assert band.restores >= 1
    # a person 0.7 m past the plan no longer holds the band: it follows the plan again
    assert abs(states[-0.7].length - 4.0) < 0.05 and states[-0.7].deformation < 0.05
    assert not any(state.blocked for y, state in states.items() if y <= -0.7)


def test_map_segments_keep_the_band_off_walls_the_laser_does_not_see() -> None:
    band = straight_band()
    wall = np.array([[1.0, 0.25, 3.0, 0.25]])
    for _ in range(10):
        state = band.update(ROBOT, None, wall)
    assert point_segment_distance(state.nodes[1:-1], wall).min() > 0.3


def test_nodes_the_robot_has_passed_are_deleted() -> None:
    band = straight_band()
    before = band.update(ROBOT)
    after = band.update(np.array([1.5, 0.02]))
    assert np.allclose(after.nodes[0], [1.5, 0.02])
    assert np.all(after.nodes[1:, 0] > 1.5)
    assert after.length < before.length - 1.4


def test_spacing_stays_between_the_gaps() -> None:
    config = BandConfig(min_gap=0.1, max_gap=0.3)
    band = ElasticBand(config)
    band.set_path(np.array([[0.0, 0.0], [0.02, 0.0], [0.05, 0.0], [3.0, 0.0], [3.0, 2.0]]))
    state = band.update(ROBOT, np.array([[1.5, 0.3]]))
    gaps = np.linalg.norm(np.diff(state.nodes, axis=0), axis=1)
    assert gaps.max() <= 0.3 + 1e-9
    assert gaps[1:-1].min() >= 0.1 - 1e-9


def test_the_band_shrinks_to_nothing_at_the_goal() -> None:
    band = straight_band(1.0)
    assert not band.done
    band.update(np.array([0.5, 0.0]))
    state = band.update(np.array([0.95, 0.0]))
    assert band.done and state.done
    assert len(state.nodes) == 0 and state.length == 0.0
    assert len(band.update(np.array([0.95, 0.0])).nodes) == 0


def test_an_update_with_60_nodes_and_a_full_scan_is_quick() -> None:
    import time

    band = ElasticBand()
    x = np.linspace(0.0, 15.0, 60)
    path = np.column_stack([x, 0.3 * np.sin(x)])
    angles = np.linspace(-2.35, 2.35, 541)
    scan = np.column_stack(
        [3.0 * np.cos(angles), 1.2 * np.sign(np.sin(angles)) + 0.2 * np.sin(angles)]
    )
    walls = np.array([[-1.0, -1.3, 16.0, -1.3], [-1.0, 1.3, 16.0, 1.3]])
    times = []
    for _ in range(20):
        band.set_path(path)
        start = time.process_time()  # CPU time: a machine shared with other jobs passes too
        band.update(ROBOT, scan, walls)
        times.append(time.process_time() - start)
    assert np.median(times) < 0.02  # target 5 ms; loose here so a busy CI machine passes

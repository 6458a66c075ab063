"""Global localization: the whole-map search finds a scan's pose, and refuses to guess."""

from __future__ import annotations

import numpy as np

from robocog.localization.cgr import wall_faces
from robocog.localization.global_search import (
    GlobalSearch,
    GlobalSearchConfig,
    scan_consistency,
    scan_points,
)
from robocog.localization.raycast import raycast
from robocog.scenario import bundled_scenarios_dir, load_scenario

BASE_T_LASER = np.array([0.2, 0.0, 0.0])
ANGLES = np.radians(np.arange(-135.0, 135.01, 0.5))


def _scan(faces: np.ndarray, pose: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    x, y, yaw = pose
    origin = np.array([x + 0.2 * np.cos(yaw), y + 0.2 * np.sin(yaw)])
    ranges = raycast(origin, ANGLES + yaw, faces, max_range=10.0)
    return ranges + rng.normal(0.0, 0.01, ranges.shape)


def _search(faces: np.ndarray) -> GlobalSearch:
    return GlobalSearch(faces, BASE_T_LASER, GlobalSearchConfig())


def _apartment_faces() -> np.ndarray:
    scenario = load_scenario(bundled_scenarios_dir() / "apartment_offset.toml")
    return wall_faces(scenario.map.array(), scenario.map.wall_thickness)


def test_the_search_finds_the_pose_in_every_room_of_the_apartment() -> None:
    faces = _apartment_faces()
    search = _search(faces)
    rng = np.random.default_rng(3)
    for truth in ([1.5, 1.5, 0.3], [7.5, 2.0, 2.0], [3.0, 5.0, -1.0], [8.6, 4.4, 1.57]):
        truth = np.asarray(truth)
        ranges = _scan(faces, truth, rng)
        ranges[100:130] = np.minimum(ranges[100:130], 1.0)  # a person in front of the laser
        points = scan_points(ranges, ANGLES, BASE_T_LASER, stride=8)
        result = search.search(points, ranges, ANGLES)
        assert result.accepted, result.reason
        assert np.hypot(*(result.best.pose[:2] - truth[:2])) < 0.05
        assert abs(np.angle(np.exp(1j * (result.best.pose[2] - truth[2])))) < 0.03


def test_a_symmetric_room_stays_ambiguous() -> None:
    # A plain 6 x 4 m box: every pose has a twin turned by pi about the centre.
    segments = np.array(
        [[0.0, 0.0, 6.0, 0.0], [6.0, 0.0, 6.0, 4.0], [6.0, 4.0, 0.0, 4.0], [0.0, 4.0, 0.0, 0.0]]
    )
    faces = wall_faces(segments, 0.1)
    truth = np.array([1.5, 1.2, 0.4])
    ranges = _scan(faces, truth, np.random.default_rng(1))
    result = _search(faces).search(
        scan_points(ranges, ANGLES, BASE_T_LASER, stride=8), ranges, ANGLES
    )
    assert not result.accepted
    assert "ambiguous" in result.reason


def test_a_wrong_pose_contradicts_the_scan_and_the_true_one_does_not() -> None:
    faces = _apartment_faces()
    truth = np.array([1.5, 1.5, 0.3])
    ranges = _scan(faces, truth, np.random.default_rng(2))
    right = scan_consistency(faces, BASE_T_LASER, truth, ranges, ANGLES)
    wrong = scan_consistency(faces, BASE_T_LASER, np.array([7.5, 1.5, 0.3]), ranges, ANGLES)
    assert right.explained > 0.95 and right.contradicted < 0.02
    assert wrong.contradicted > 0.15 and wrong.explained < 0.6


def test_a_person_in_open_floor_beyond_the_lasers_range_of_any_wall_does_not_contradict() -> None:
    # A hall 30 m long: ahead of the robot the map has no wall within the laser's 10 m, so a
    # person there returns where the map predicts nothing. That shortens rays; it is not a
    # wall seen through (the depot's start doubted itself so, with two boxes in view).
    faces = np.array([[0.0, 0.0, 30.0, 0.0], [30.0, 0.0, 30.0, 6.0], [30.0, 6.0, 0.0, 6.0],
                      [0.0, 6.0, 0.0, 0.0]])  # fmt: skip
    pose = np.array([2.0, 3.0, 0.0])
    person = np.array([[4.8, 2.6, 4.8, 3.4], [4.8, 3.4, 5.2, 3.4], [5.2, 3.4, 5.2, 2.6],
                       [5.2, 2.6, 4.8, 2.6]])  # fmt: skip
    ranges = _scan(np.vstack([faces, person]), pose, np.random.default_rng(3))
    seen = scan_consistency(faces, BASE_T_LASER, pose, ranges, ANGLES)
    assert seen.contradicted < 0.02 and seen.explained > 0.6

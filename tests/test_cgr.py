"""Tests for the analytic ray cast and the CGR particle filter (robocog.localization.cgr, robocog.localization.raycast)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from robocog.localization.cgr import CGRConfig, CGRFilter
from robocog.geometry import Array, box_segments, compose2, point_segment_distance, relative2
from robocog.localization.raycast import raycast, raycast_circles, raycast_with_index

BASE_T_LASER = np.array([0.22, 0.0, 0.0])
SCAN_ANGLES = np.linspace(-0.75 * np.pi, 0.75 * np.pi, 541)
TRUE_POSE = np.array([2.0, 1.6, 0.3])


def room_map() -> Array:
    """An L-shaped room (6 x 5 m with a 2 x 2 m corner cut out) and two pieces of furniture."""
    walls = np.array(
        [
            [0.0, 0.0, 6.0, 0.0],
            [6.0, 0.0, 6.0, 3.0],
            [6.0, 3.0, 4.0, 3.0],
            [4.0, 3.0, 4.0, 5.0],
            [4.0, 5.0, 0.0, 5.0],
            [0.0, 5.0, 0.0, 0.0],
        ]
    )
    table = box_segments(np.array([1.0, 3.8]), np.array([0.8, 0.6]), 0.2)
    cabinet = box_segments(np.array([5.0, 0.4]), np.array([1.2, 0.4]), 0.0)
    return np.vstack([walls, table, cabinet])


def simulate_scan(pose: Array, rng: np.random.Generator, noise_m: float = 0.01) -> Array:
    """541 ranges from the laser on a robot at ``pose`` in the room, inf beyond 10 m."""
    laser = compose2(pose, BASE_T_LASER)
    ranges = raycast(laser[:2], laser[2] + SCAN_ANGLES, room_map(), max_range=10.0)
    return ranges + rng.normal(0.0, noise_m, ranges.shape)


def scan_residual(pose: Array, ranges: Array) -> float:
    """Mean distance, metres, from the scan's end points placed by ``pose`` to the map."""
    laser = compose2(pose, BASE_T_LASER)
    usable = np.isfinite(ranges)
    angles = laser[2] + SCAN_ANGLES[usable]
    points = laser[:2] + ranges[usable, None] * np.column_stack([np.cos(angles), np.sin(angles)])
    return float(point_segment_distance(points, room_map()).min(axis=1).mean())


def position_error(pose: Array, truth: Array) -> float:
    error = relative2(truth, pose)
    return float(np.hypot(error[0], error[1]))


def make_filter(config: CGRConfig | None = None, seed: int = 0) -> CGRFilter:
    return CGRFilter(room_map(), BASE_T_LASER, config or CGRConfig(), np.random.default_rng(seed))


# -- ray cast -----------------------------------------------------------------------------


def test_raycast_hits_a_wall_at_its_distance() -> None:
    wall = np.array([[3.0, -4.0, 3.0, 4.0]])
    ranges = raycast(np.array([0.0, 0.0]), np.array([0.0, np.pi / 4]), wall)
    np.testing.assert_allclose(ranges, [3.0, 3.0 * np.sqrt(2.0)], atol=1e-9)


def test_raycast_returns_the_nearer_of_two_parallel_walls() -> None:
    walls = np.array([[5.0, -1.0, 5.0, 1.0], [2.0, -1.0, 2.0, 1.0]])
    ranges, index = raycast_with_index(
        np.array([[0.0, 0.0], [6.0, 0.0]]), np.array([0.0, np.pi]), walls
    )
    assert ranges[0, 0] == pytest.approx(2.0)
    assert index[0, 0] == 1
    assert ranges[1, 1] == pytest.approx(1.0)
    assert index[1, 1] == 0


def test_raycast_miss_is_inf_with_index_minus_one() -> None:
    wall = np.array([[3.0, -1.0, 3.0, 1.0]])
    ranges, index = raycast_with_index(
        np.array([0.0, 0.0]), np.array([np.pi, np.pi / 2, 0.0]), wall, max_range=2.0
    )
    assert np.all(np.isinf(ranges))  # behind, parallel-ish past the end, beyond max_range
    assert np.all(index == -1)


def test_raycast_takes_per_origin_angles_and_broadcasts_shared_ones() -> None:
    wall = np.array([[3.0, -10.0, 3.0, 10.0]])
    origins = np.array([[0.0, 0.0], [1.0, 0.0]])
    shared = raycast(origins, np.array([0.0, 0.1]), wall)
    per_origin = raycast(origins, np.array([[0.0, 0.1], [0.0, 0.1]]), wall)
    assert shared.shape == (2, 2)
    np.testing.assert_allclose(shared, per_origin)
    np.testing.assert_allclose(shared[:, 0], [3.0, 2.0])


def test_raycast_circles_hits_the_near_side_or_from_inside_the_far_side() -> None:
    centers = np.array([[3.0, 0.0]])
    assert raycast_circles(np.array([0.0, 0.0]), np.array([0.0]), centers, 0.5)[0] == pytest.approx(
        2.5
    )
    assert raycast_circles(np.array([3.0, 0.0]), np.array([0.0]), centers, 0.5)[0] == pytest.approx(
        0.5
    )
    assert np.isinf(raycast_circles(np.array([0.0, 0.0]), np.array([np.pi]), centers, 0.5)[0])


# -- refinement and convergence -----------------------------------------------------------


def test_refinement_reduces_the_scan_residual_from_a_perturbed_pose() -> None:
    ranges = simulate_scan(TRUE_POSE, np.random.default_rng(1))
    perturbed = TRUE_POSE + np.array([0.15, -0.1, 0.08])
    cgr = make_filter(replace(CGRConfig(), particles=1))
    cgr.reset(perturbed, np.zeros((3, 3)))
    refined = cgr.update(ranges, SCAN_ANGLES).mean
    before, after = scan_residual(perturbed, ranges), scan_residual(refined, ranges)
    assert after < 0.5 * before
    assert position_error(refined, TRUE_POSE) < position_error(perturbed, TRUE_POSE)


def test_refinement_off_leaves_particles_where_the_motion_model_put_them() -> None:
    cgr = make_filter(replace(CGRConfig(), particles=5, refine=False))
    cgr.reset(TRUE_POSE + np.array([0.1, 0.0, 0.0]), np.diag([0.05, 0.05, 0.02]) ** 2)
    before = cgr.particles
    cgr.update(simulate_scan(TRUE_POSE, np.random.default_rng(2)), SCAN_ANGLES)
    assert {tuple(p) for p in cgr.particles} <= {tuple(p) for p in before}


def test_filter_converges_from_a_start_off_by_30_cm_and_0_2_rad() -> None:
    rng = np.random.default_rng(3)
    cgr = make_filter()
    cgr.reset(TRUE_POSE + np.array([0.3, 0.0, 0.2]), np.diag([0.3, 0.3, 0.2]) ** 2)
    for _ in range(8):
        cgr.predict(np.zeros(3))
        result = cgr.update(simulate_scan(TRUE_POSE, rng), SCAN_ANGLES)
    assert position_error(result.mean, TRUE_POSE) < 0.03
    assert abs(relative2(TRUE_POSE, result.mean)[2]) < 0.01
    assert result.inlier_fraction > 0.8


def test_filter_tracks_a_moving_robot_from_noisy_odometry() -> None:
    rng = np.random.default_rng(4)
    cgr = make_filter()
    truth = np.array([1.0, 1.5, 0.0])
    cgr.reset(truth, np.diag([0.05, 0.05, 0.03]) ** 2)
    step = np.array([0.05, 0.0, 0.02])
    for _ in range(40):
        truth = compose2(truth, step)
        cgr.predict(step * np.array([1.05, 1.0, 0.8]) + np.array([0.0, 0.003, 0.0]))
        result = cgr.update(simulate_scan(truth, rng), SCAN_ANGLES)
        assert position_error(result.mean, truth) < 0.03


def test_a_person_occluding_20_percent_of_the_rays_does_not_drag_the_estimate() -> None:
    rng = np.random.default_rng(5)
    cgr = make_filter()
    cgr.reset(TRUE_POSE + np.array([0.2, -0.1, 0.1]), np.diag([0.2, 0.2, 0.1]) ** 2)
    for _ in range(8):
        ranges = simulate_scan(TRUE_POSE, rng)
        person = slice(200, 200 + len(SCAN_ANGLES) // 5)  # a 54 deg wide block of rays
        ranges[person] = 0.6 + rng.normal(0.0, 0.01, ranges[person].shape)
        cgr.predict(np.zeros(3))
        result = cgr.update(ranges, SCAN_ANGLES)
    assert position_error(result.mean, TRUE_POSE) < 0.03
    assert abs(relative2(TRUE_POSE, result.mean)[2]) < 0.01
    assert 0.6 < result.inlier_fraction < 0.9


def test_a_stationary_robot_keeps_its_estimate() -> None:
    rng = np.random.default_rng(6)
    cgr = make_filter()
    cgr.reset(TRUE_POSE, np.diag([0.02, 0.02, 0.01]) ** 2)
    for _ in range(30):
        cgr.predict(np.zeros(3))
        result = cgr.update(simulate_scan(TRUE_POSE, rng), SCAN_ANGLES)
        assert position_error(result.mean, TRUE_POSE) < 0.01
        assert abs(relative2(TRUE_POSE, result.mean)[2]) < 0.005


def test_in_a_featureless_corridor_only_the_along_axis_stays_uncertain() -> None:
    corridor = np.array([[0.0, 0.0, 30.0, 0.0], [0.0, 2.0, 30.0, 2.0]])  # ends out of range
    truth = np.array([15.0, 1.0, 0.0])
    rng = np.random.default_rng(9)
    cgr = CGRFilter(corridor, BASE_T_LASER, CGRConfig(), np.random.default_rng(0))
    cgr.reset(truth + np.array([0.3, 0.2, 0.1]), np.diag([0.3, 0.3, 0.1]) ** 2)
    laser = compose2(truth, BASE_T_LASER)
    for _ in range(10):
        ranges = raycast(laser[:2], laser[2] + SCAN_ANGLES, corridor, max_range=10.0)
        cgr.predict(np.zeros(3))
        result = cgr.update(ranges + rng.normal(0.0, 0.01, ranges.shape), SCAN_ANGLES)
    error = result.mean - truth
    assert abs(error[1]) < 0.01
    assert abs(error[2]) < 0.005
    assert abs(error[0]) < 0.5  # not pushed along the axis by the refinement ...
    assert np.sqrt(result.cov[0, 0]) > 0.1  # ... and the covariance says it is unknown
    assert np.sqrt(result.cov[1, 1]) < 0.01


def test_a_scan_without_returns_changes_nothing() -> None:
    cgr = make_filter()
    cgr.reset(TRUE_POSE, np.diag([0.05, 0.05, 0.02]) ** 2)
    before = cgr.particles
    result = cgr.update(np.full(541, np.nan), SCAN_ANGLES)
    assert result.rays_used == 0
    assert np.isnan(result.log_likelihood_mean)
    np.testing.assert_array_equal(cgr.particles, before)


# -- motion model, estimate, bookkeeping --------------------------------------------------


def test_predict_applies_the_increment_in_each_particles_frame() -> None:
    quiet = replace(
        CGRConfig(), particles=2, rot_per_rad=0.0, rot_per_m=0.0, trans_per_m=0.0, trans_per_rad=0.0
    )
    cgr = make_filter(quiet)
    cgr.reset(np.array([1.0, 2.0, np.pi / 2]), np.zeros((3, 3)))
    cgr.predict(np.array([1.0, 0.0, 0.5]))
    np.testing.assert_allclose(cgr.particles, [[1.0, 3.0, np.pi / 2 + 0.5]] * 2, atol=1e-12)


def test_predict_spreads_particles_in_proportion_to_the_motion() -> None:
    cgr = make_filter(replace(CGRConfig(), particles=400))
    cgr.reset(np.zeros(3), np.zeros((3, 3)))
    cgr.predict(np.array([1.0, 0.0, 0.0]))
    std = cgr.particles.std(axis=0)
    config = CGRConfig()
    np.testing.assert_allclose(
        std, [config.trans_per_m, config.trans_per_m, config.rot_per_m], rtol=0.2
    )


def test_estimate_uses_a_circular_mean_for_yaw() -> None:
    quiet = replace(CGRConfig(), particles=400)
    cgr = make_filter(quiet)
    cgr.reset(np.array([0.0, 0.0, np.pi]), np.diag([0.0, 0.0, 0.05]) ** 2)
    mean, cov = cgr.estimate()
    assert abs(relative2(np.array([0.0, 0.0, np.pi]), mean)[2]) < 0.01
    assert np.sqrt(cov[2, 2]) == pytest.approx(0.05, rel=0.2)


def test_update_reports_normalised_weights_and_a_positive_ess() -> None:
    cgr = make_filter(replace(CGRConfig(), refine=False))
    cgr.reset(TRUE_POSE, np.diag([0.1, 0.1, 0.05]) ** 2)
    result = cgr.update(simulate_scan(TRUE_POSE, np.random.default_rng(7)), SCAN_ANGLES)
    assert cgr.weights.sum() == pytest.approx(1.0)
    assert 1.0 <= result.ess <= cgr.config.particles
    assert result.rays_used == len(range(0, 541, cgr.config.ray_stride))
    assert result.cov.shape == (3, 3)


def test_same_seed_gives_the_same_estimate() -> None:
    def run() -> Array:
        cgr = make_filter(seed=11)
        cgr.reset(TRUE_POSE + 0.1, np.diag([0.1, 0.1, 0.05]) ** 2)
        cgr.predict(np.array([0.05, 0.0, 0.01]))
        return cgr.update(simulate_scan(TRUE_POSE, np.random.default_rng(8)), SCAN_ANGLES).mean

    np.testing.assert_array_equal(run(), run())


def test_update_before_reset_is_an_error() -> None:
    with pytest.raises(RuntimeError, match="reset"):
        make_filter().update(np.ones(541), SCAN_ANGLES)


def test_config_rejects_nonsense() -> None:
    with pytest.raises(ValueError, match="particles"):
        CGRConfig(particles=0)
    with pytest.raises(ValueError, match="outlier_weight"):
        CGRConfig(outlier_weight=1.0)

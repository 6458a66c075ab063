"""Arm free space G_A: the build, the atomic file (bad ones refused), planning, learning."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from robocog.arm.grid import (
    ArmGrid,
    ArmGridConfig,
    ArmGridCorrupt,
    ArmGridError,
    ArmGridMismatch,
    ArmGridMissing,
    ArmPath,
    StartInCollision,
    TargetUnreachable,
    arm_grid_key,
    build_grid,
)
from robocog.geometry import make_transform, rot_axis
from robocog.arm.kinematics import ArmKinematics, pose_error

URDF = Path(__file__).resolve().parent.parent / "scenarios" / "robots" / "ursus.urdf"
SMALL = ArmGridConfig(lower=(0.40, -0.35, 0.85), upper=(0.50, -0.15, 0.95), resolution=0.05)


@pytest.fixture(scope="module")
def kin() -> ArmKinematics:
    return ArmKinematics(URDF)


@pytest.fixture(scope="module")
def grid(kin) -> ArmGrid:
    return build_grid(kin, SMALL)


@pytest.fixture
def saved(grid, tmp_path) -> Path:
    path = tmp_path / "arm_grid.npz"
    grid.save(path)
    return path


def covered_pair(grid: ArmGrid) -> tuple[int, int]:
    """Two covered cells far apart (opposite corners of the covered set)."""
    cells = grid.covered_cells
    centers = grid.centers[cells]
    a = int(np.argmin(centers.sum(axis=1)))
    b = int(np.argmax(centers.sum(axis=1)))
    return int(cells[a]), int(cells[b])


def assert_path_free(kin: ArmKinematics, path: ArmPath, obstacles=None) -> None:
    for a, b in zip(path.configs[:-1], path.configs[1:], strict=True):
        assert kin.motion_free(a, b, step_rad=0.05, extra_obstacles=obstacles, check_ends=True)
    assert np.all(path.configs >= kin.lower) and np.all(path.configs <= kin.upper)


def test_small_grid_has_the_configured_cells_and_covers_some(grid):
    assert grid.shape == (3, 5, 3)
    assert len(grid.centers) == 45
    assert grid.coverage > 0.5
    stats = grid.stats()
    assert stats["covered_cells"] == len(grid.covered_cells) and stats["edges"] > 0
    assert stats["build_time_s"] > 0.0


def test_every_configuration_reaches_its_cell_pose_without_collision(kin, grid):
    for q, cell in zip(grid.config_q, grid.config_cell, strict=True):
        pos_err, rot_err = pose_error(kin.fk(q), grid.cell_pose(cell))
        assert pos_err <= 1e-4 and rot_err <= 1e-3
        assert not kin.in_collision(q)


def test_configurations_of_one_cell_are_distinct(grid):
    for cell in grid.covered_cells:
        configs = grid.cell_configs(cell)
        assert 1 <= len(configs) <= SMALL.max_configs_per_cell
        for i in range(len(configs)):
            for j in range(i + 1, len(configs)):
                assert np.max(np.abs(configs[i] - configs[j])) >= SMALL.distinct_rad


def test_edges_join_neighbouring_cells_by_small_free_motions(kin, grid):
    index = np.array(np.unravel_index(grid.config_cell, grid.shape)).T
    for (a, b), cost in zip(grid.edges, grid.edge_cost, strict=True):
        assert np.max(np.abs(index[a] - index[b])) == 1
        delta = grid.config_q[b] - grid.config_q[a]
        assert np.max(np.abs(delta)) < SMALL.max_joint_step
        assert cost == pytest.approx(np.linalg.norm(delta))
    a, b = grid.edges[0]
    assert kin.motion_free(grid.config_q[a], grid.config_q[b], step_rad=0.02)


def test_default_grasp_orientation_is_fingers_forward_back_of_hand_up():
    rotation = ArmGridConfig().grasp_rotation()
    np.testing.assert_allclose(rotation[:, 2], [1, 0, 0], atol=1e-12)  # approach forward
    np.testing.assert_allclose(rotation[:, 0], [0, 0, 1], atol=1e-12)  # tag side up
    assert np.linalg.det(rotation) == pytest.approx(1.0)


def test_building_twice_gives_the_same_grid(kin, grid):
    again = build_grid(kin, SMALL)
    np.testing.assert_array_equal(again.config_q, grid.config_q)
    np.testing.assert_array_equal(again.edges, grid.edges)


def test_progress_reports_cells_then_edges(kin):
    seen: list[tuple[str, int, int]] = []
    config = ArmGridConfig(lower=(0.45, -0.25, 0.9), upper=(0.5, -0.2, 0.9), resolution=0.05)
    build_grid(kin, config, progress=lambda stage, done, total: seen.append((stage, done, total)))
    assert [s for s in seen if s[0] == "cells"][-1] == ("cells", 4, 4)
    assert seen[-1][0] == "edges" and seen[-1][1] == seen[-1][2]


def test_save_and_load_round_trip(kin, grid, saved):
    loaded = ArmGrid.load(saved, grid.robot_key, kinematics=kin)
    assert loaded.config == grid.config
    np.testing.assert_array_equal(loaded.centers, grid.centers)
    np.testing.assert_array_equal(loaded.config_q, grid.config_q)
    np.testing.assert_array_equal(loaded.config_cell, grid.config_cell)
    np.testing.assert_array_equal(loaded.edges, grid.edges)
    np.testing.assert_array_equal(loaded.edge_cost, grid.edge_cost)
    assert loaded.build_time_s == grid.build_time_s
    assert loaded.stats()["components"] == grid.stats()["components"]


def test_save_leaves_no_temporary_file_and_replaces_the_old_one(grid, tmp_path):
    path = tmp_path / "arm_grid.npz"
    path.write_bytes(b"old")
    grid.save(path)
    assert os.listdir(tmp_path) == ["arm_grid.npz"]
    assert ArmGrid.load(path, grid.robot_key).config == grid.config


def test_missing_file_is_arm_grid_missing(grid, tmp_path):
    with pytest.raises(ArmGridMissing, match="does not exist"):
        ArmGrid.load(tmp_path / "nope.npz", grid.robot_key)


@pytest.mark.parametrize("damage", ["garbage", "truncated"])
def test_corrupt_file_is_refused_and_left_untouched(grid, saved, damage):
    data = saved.read_bytes()
    saved.write_bytes(b"not a grid at all" if damage == "garbage" else data[: len(data) // 2])
    before, stamp = saved.read_bytes(), saved.stat().st_mtime_ns
    with pytest.raises(ArmGridCorrupt, match=str(saved)):
        ArmGrid.load(saved, grid.robot_key)
    assert saved.read_bytes() == before and saved.stat().st_mtime_ns == stamp


def test_inconsistent_arrays_are_corrupt(grid, saved):
    with np.load(saved) as archive:
        arrays = {key: archive[key] for key in archive.files}
    arrays["edges"] = arrays["edges"] + 10_000  # endpoints beyond the configurations
    np.savez(saved, **arrays)
    with pytest.raises(ArmGridCorrupt, match="edge endpoint out of range"):
        ArmGrid.load(saved, grid.robot_key)


def test_other_robot_key_is_refused_and_the_file_left_untouched(grid, saved):
    before, stamp = saved.read_bytes(), saved.stat().st_mtime_ns
    with pytest.raises(ArmGridMismatch, match="robot_key") as error:
        ArmGrid.load(saved, "another-robot")
    assert str(saved) in str(error.value)
    assert isinstance(error.value, ArmGridError)
    assert saved.read_bytes() == before and saved.stat().st_mtime_ns == stamp


def test_robot_key_changes_with_the_grid_config_and_the_urdf(kin, tmp_path):
    key = arm_grid_key(kin, SMALL)
    assert key != arm_grid_key(kin, ArmGridConfig(resolution=0.1))
    edited = tmp_path / "ursus.urdf"
    edited.write_text(URDF.read_text().replace('upper="2.09"', 'upper="2.0"', 1))
    assert key != arm_grid_key(ArmKinematics(edited, package_dirs=[URDF.parent]), SMALL)


def test_path_between_two_cells_is_collision_free_and_ends_on_the_target(kin, grid):
    a, b = covered_pair(grid)
    q_start = grid.cell_configs(a)[0]
    target = grid.cell_pose(b)
    path = grid.plan(q_start, target)
    np.testing.assert_array_equal(path.configs[0], q_start)
    assert path.cells[0] == -1 and path.cells[-1] == -1
    assert (
        b in path.cells[1:-1] or np.linalg.norm(grid.centers[path.cells[-2]] - target[:3, 3]) < 0.1
    )
    assert_path_free(kin, path)
    pos_err, rot_err = pose_error(kin.fk(path.configs[-1]), target)
    assert pos_err <= 1e-4 and rot_err <= 1e-3
    assert path.final.success and path.length_rad > 0.0


def test_path_reaches_an_exact_target_between_cells_and_off_the_grid_orientation(kin, grid):
    rotation = SMALL.grasp_rotation() @ rot_axis(np.array([0.3, 1.0, 0.2]), 0.25)
    target = make_transform(rotation, np.array([0.437, -0.262, 0.913]))
    path = grid.plan(kin.home, target)  # from the arm hanging down
    assert_path_free(kin, path)
    pos_err, rot_err = pose_error(kin.fk(path.configs[-1]), target)
    assert pos_err <= 1e-4 and rot_err <= 1e-3


def test_path_goes_around_an_obstacle_on_the_grid_path(kin, grid):
    a, b = covered_pair(grid)
    q_start, target = grid.cell_configs(a)[0], grid.cell_pose(b)
    free = grid.plan(q_start, target)
    middle = free.configs[len(free.configs) // 2]
    obstacle = [(kin.fk(middle)[:3, 3], (0.03, 0.03, 0.03))]  # a box where the hand passes
    assert not all(
        kin.motion_free(p, q, 0.05, obstacle, check_ends=True)
        for p, q in zip(free.configs[:-1], free.configs[1:], strict=True)
    )
    around = grid.plan(q_start, target, extra_obstacles=obstacle)
    assert list(around.cells) != list(free.cells)
    assert_path_free(kin, around, obstacle)
    pos_err, rot_err = pose_error(kin.fk(around.configs[-1]), target)
    assert pos_err <= 1e-4 and rot_err <= 1e-3


def test_path_after_loading_plans_like_the_built_grid(kin, grid, saved):
    loaded = ArmGrid.load(saved, grid.robot_key, kinematics=kin)
    a, b = covered_pair(grid)
    expected = grid.plan(grid.cell_configs(a)[0], grid.cell_pose(b))
    np.testing.assert_allclose(
        loaded.plan(grid.cell_configs(a)[0], grid.cell_pose(b)).configs, expected.configs
    )


def test_planning_from_a_colliding_start_is_refused(grid):
    with pytest.raises(StartInCollision):
        grid.plan(np.array([0.0, 0.0, 0.0, 0.0, 0.0, 2.09, 0.0]), grid.cell_pose(0))


def test_unreachable_target_is_target_unreachable(grid):
    far = make_transform(SMALL.grasp_rotation(), np.array([1.5, -0.3, 0.9]))
    with pytest.raises(TargetUnreachable, match="no collision-free IK"):
        grid.plan(grid.config_q[0], far)


def test_plan_without_kinematics_says_what_is_missing(grid, saved):
    loaded = ArmGrid.load(saved, grid.robot_key)
    with pytest.raises(ValueError, match="kinematics"):
        loaded.plan(grid.config_q[0], grid.cell_pose(0))


def test_remembered_correction_is_found_near_its_cell_only(kin):
    grid = build_grid(kin, ArmGridConfig(lower=(0.45, -0.25, 0.9), upper=(0.5, -0.2, 0.9)))
    correction = make_transform(rot_axis(np.array([0.0, 0.0, 1.0]), 0.05), np.array([0.01, 0, 0]))
    target = grid.cell_pose(1)
    cell = grid.nearest_cell(target[:3, 3])
    assert cell == 1
    assert grid.correction_for(target) is None
    grid.remember_correction(cell, correction)
    np.testing.assert_allclose(grid.correction_for(target), correction)
    near = target.copy()
    near[:3, 3] += [0.0, 0.0, 0.02]
    np.testing.assert_allclose(grid.correction_for(near), correction)
    far = target.copy()
    far[:3, 3] += [0.0, 0.0, 0.3]
    assert grid.correction_for(far) is None


def test_remembered_corrections_are_blended_and_saved_with_the_grid(kin, tmp_path):
    grid = build_grid(kin, ArmGridConfig(lower=(0.45, -0.25, 0.9), upper=(0.5, -0.2, 0.9)))
    grid.remember_correction(0, make_transform(translation=np.array([0.02, 0.0, 0.0])))
    grid.remember_correction(0, make_transform(translation=np.array([0.0, 0.0, 0.0])))
    blended = grid.correction_for(grid.cell_pose(0))
    assert blended is not None
    np.testing.assert_allclose(blended[:3, 3], [0.01, 0.0, 0.0], atol=1e-12)
    path = tmp_path / "grid.npz"
    grid.save(path)
    loaded = ArmGrid.load(path, grid.robot_key)
    assert loaded.corrections[0][1] == 2
    np.testing.assert_allclose(loaded.correction_for(grid.cell_pose(0)), blended)


def test_path_enters_the_part_of_the_graph_that_leads_to_the_target(kin, grid):
    a, b = covered_pair(grid)
    q_start = grid.cell_configs(a)[0] + 0.01
    # an isolated configuration (no edges) right at the start: nearest, but a dead end
    island = ArmGrid(
        grid.config,
        grid.robot_key,
        grid.centers,
        np.vstack([grid.config_q, q_start]),
        np.append(grid.config_cell, a),
        grid.edges,
        grid.edge_cost,
        kinematics=kin,
    )
    assert island.stats()["components"] == grid.stats()["components"] + 1
    path = island.plan(q_start, grid.cell_pose(b))
    assert len(grid.config_q) not in path.cells  # never routed through the island node
    assert not np.allclose(path.configs[1], q_start)
    assert_path_free(kin, path)

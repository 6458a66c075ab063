"""The arm experiment: injected errors, targets and markers, statistics, plots, a short run."""

from __future__ import annotations

import asyncio
import builtins
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin
import pytest

from robocog.app import RunOptions, run_loaded
from actors.arm_tasks import with_trials
from robocog.arm.experiment import (
    ArmCalibration,
    TrialRecord,
    event_to_pose,
    experiment_checks,
    grasp_T_hand_tag,
    hand_tag_size,
    learning_statistics,
    level_statistics,
    perturbed_urdf_text,
    plot_levels,
    pose_to_event,
    sample_targets,
    target_from_markers,
    target_T_markers,
)
from robocog.geometry import make_transform, rot_axis, rpy_to_matrix
from robocog.arm.kinematics import (
    ARM_JOINTS,
    ENCODER_STEP_RAD,
    ORIGIN_STEP_M,
    ArmKinematics,
    pose_error,
)
from robocog.report import deterministic_view
from robocog.scenario import (
    ScenarioError,
    bundled_scenarios_dir,
    load_scenario,
    parse_scenario,
)

URDF = bundled_scenarios_dir() / "robots" / "ursus.urdf"
SCENARIO_PATH = bundled_scenarios_dir() / "arm_test.toml"  # not a file: assets resolve beside it
ROOM = [[0.0, 0.0, 5.0, 0.0], [5.0, 0.0, 5.0, 4.0], [5.0, 4.0, 0.0, 4.0], [0.0, 4.0, 0.0, 0.0]]


@pytest.fixture(scope="module")
def kin() -> ArmKinematics:
    return ArmKinematics(URDF)


def experiment_scenario(**task: Any) -> Any:
    """A tiny experiment: a small grid around a small box, two levels, two trials each."""
    return parse_scenario(
        {
            "name": "arm_experiment_test",
            "seed": 11,
            "duration_s": 200.0,
            "map": {"segments": ROOM},
            "robot": {"start": [2.0, 2.0, 0.0], "laser": {"rate_hz": 2.0}},
            "arm": {
                "grid": {"lower": [0.50, -0.28, 0.84], "upper": [0.60, -0.14, 0.96]},
                "servo": {"tol_m": 0.004, "tol_rad": 0.08},
            },
            "tasks": [
                {
                    "kind": "arm_experiment",
                    "levels": [1, 3],
                    "trials": 2,
                    "box_lower": [0.53, -0.24, 0.87],
                    "box_upper": [0.57, -0.18, 0.93],
                    "orientation": [0.0, -1.2208, -2.6416],
                    "tilt_rad": 0.1,
                    "learning_targets": 1,
                    "min_success_rate": 1.0,
                    "max_median_iterations": 5,
                    "max_learning_ratio": 0.5,
                    **task,
                }
            ],
        },
        "arm_experiment_test",
    )


@pytest.fixture(scope="module")
def experiment_runs(tmp_path_factory: pytest.TempPathFactory) -> tuple[Any, Any, Path]:
    folder = tmp_path_factory.mktemp("arm-experiment")
    options = RunOptions(data_dir=folder / "data", report_path=folder / "r.json")
    first = asyncio.run(run_loaded(experiment_scenario(), SCENARIO_PATH, options))
    second = asyncio.run(run_loaded(experiment_scenario(), SCENARIO_PATH, options))
    return first, second, folder


# ---- what is injected ---------------------------------------------------------------------


def test_a_level_draws_its_errors_from_the_seed_the_same_every_time():
    a, b = ArmCalibration.draw(4, seed=3), ArmCalibration.draw(4, seed=3)
    np.testing.assert_array_equal(a.offsets, b.offsets)
    np.testing.assert_array_equal(a.displacements, b.displacements)
    other = ArmCalibration.draw(4, seed=4)
    assert not np.allclose(a.offsets * a.displacements[:, 0], other.offsets * other.displacements[:, 0])


def test_level_l_is_l_times_one_and_a_half_degrees_and_five_millimetres():
    calibration = ArmCalibration.draw(3, seed=0)
    np.testing.assert_allclose(np.abs(calibration.offsets), 3 * ENCODER_STEP_RAD)
    np.testing.assert_allclose(np.linalg.norm(calibration.displacements, axis=1), 3 * ORIGIN_STEP_M)
    assert ArmCalibration.draw(0, seed=0).nominal


def test_the_perturbed_urdf_moves_the_arm_like_the_kinematics_says(kin, tmp_path):
    calibration = ArmCalibration.draw(5, seed=2)
    path = tmp_path / "perturbed.urdf"
    path.write_text(perturbed_urdf_text(URDF, calibration))
    model = pin.buildModelFromUrdf(str(path))
    data = model.createData()
    q = np.array([0.3, 0.7, -0.2, 1.3, 0.4, -0.5, 0.2])
    full = pin.neutral(model)
    for name, value, offset in zip(ARM_JOINTS, q, calibration.offsets, strict=True):
        full[model.joints[model.getJointId(name)].idx_q] = value + offset
    pin.framesForwardKinematics(model, data, full)
    moved = data.oMf[model.getFrameId("grasp_frame")].homogeneous
    expected = kin.perturbed_fk(q, calibration.offsets, calibration.displacements)
    np.testing.assert_allclose(moved, expected, atol=1e-9)
    assert pose_error(moved, kin.fk(q))[0] > 0.02  # and it is really not the nominal arm
    assert 'filename="meshes/' not in path.read_text()  # mesh paths made absolute


# ---- targets and markers ------------------------------------------------------------------


def test_targets_are_seeded_inside_the_box_and_tilted_at_most_as_asked():
    lower, upper, rpy = (0.5, -0.3, 0.8), (0.6, -0.1, 1.0), (0.0, -1.2, -2.6)
    targets = sample_targets(40, lower, upper, rpy, 0.2, seed=5)
    again = sample_targets(40, lower, upper, rpy, 0.2, seed=5)
    nominal = rpy_to_matrix(*rpy)
    for target, same in zip(targets, again, strict=True):
        np.testing.assert_array_equal(target, same)
        assert np.all(target[:3, 3] >= lower) and np.all(target[:3, 3] <= upper)
        assert pose_error(target, make_transform(nominal, target[:3, 3]))[1] <= 0.2 + 1e-9


def test_a_pose_survives_the_event_round_trip():
    pose = make_transform(rot_axis(np.array([0.3, -1.0, 0.2]), 1.1), np.array([0.5, -0.2, 0.9]))
    np.testing.assert_allclose(event_to_pose(pose_to_event(pose)), pose, atol=1e-12)
    with pytest.raises(ValueError, match="numbers"):
        event_to_pose({"x": 1.0})


def test_the_target_is_recovered_from_both_markers_or_from_one():
    layout = target_T_markers(URDF)
    target = make_transform(rot_axis(np.array([0.1, 0.4, 1.0]), 0.7), np.array([0.55, -0.2, 0.9]))
    seen = {tag: target @ pose for tag, pose in layout.items()}
    np.testing.assert_allclose(target_from_markers(seen, layout), target, atol=1e-12)
    one = {584: seen[584]}
    np.testing.assert_allclose(target_from_markers(one, layout), target, atol=1e-12)
    assert target_from_markers({}, layout) is None


def test_both_markers_make_a_rotated_marker_error_a_small_target_error():
    layout = target_T_markers(URDF)
    target = make_transform(translation=np.array([0.55, -0.2, 0.9]))
    seen = {tag: target @ pose for tag, pose in layout.items()}
    spin = make_transform(rot_axis(np.array([0.0, 0.0, 1.0]), 0.01))  # 10 mrad in-plane error
    spoilt = {584: seen[584] @ spin, 585: seen[585]}
    alone = target_from_markers({584: spoilt[584]}, layout)
    both = target_from_markers(spoilt, layout)
    assert pose_error(alone, target)[0] > 2e-3  # a long lever from one small tag
    assert pose_error(both, target)[0] < 1e-4


def test_the_hand_tag_and_its_offset_come_from_the_urdf():
    assert hand_tag_size(URDF) == pytest.approx(0.08 * 0.8)
    grasp_T_tag = grasp_T_hand_tag(URDF)
    assert grasp_T_tag[:3, 2] @ np.array([1.0, 0.0, 0.0]) == pytest.approx(1.0)  # faces the back


# ---- statistics, checks and plots --------------------------------------------------------


def record(level: int, trial: int, true_m: float, iterations: int, phase: str = "main") -> TrialRecord:
    return TrialRecord(phase, level, trial, f"ev{trial}", True, "", iterations, 2.0,
                       seen_m=true_m, seen_rad=0.01, true_m=true_m, true_rad=0.01,
                       open_true_m=0.1 * level, open_true_rad=0.05 * level)


def test_level_statistics_judge_success_on_the_truth():
    rows = [record(2, 0, 0.001, 3), record(2, 1, 0.004, 4), record(2, 2, 0.006, 5), record(3, 0, 0.001, 2)]
    stats = level_statistics(rows, 2, tol_m=0.005, tol_rad=0.1)
    assert (stats["trials"], stats["successes"], stats["servo_successes"]) == (3, 2, 3)
    assert stats["iterations"]["median"] == 4.0
    assert stats["true_translation_m"]["max"] == pytest.approx(0.006)
    assert stats["open_loop"]["true_translation_m"]["mean"] == pytest.approx(0.2)


def test_learning_compares_the_iterations_of_the_two_passes():
    rows = [record(6, i, 0.001, 4, "learn_first") for i in range(3)]
    rows += [record(6, i, 0.001, 1, "learn_second") for i in range(3)]
    stats = learning_statistics(rows)
    assert stats["ratio"] == pytest.approx(0.25)
    assert learning_statistics([record(1, 0, 0.001, 2)]) is None


def test_checks_name_each_bound_and_say_whether_it_holds():
    levels = [level_statistics([record(1, 0, 0.001, 2)], 1, 0.005, 0.1),
              level_statistics([record(2, 0, 0.009, 7)], 2, 0.005, 0.1)]
    checks = experiment_checks(levels, {"ratio": 0.4}, [0.98, 0.98], 5, 0.5)
    verdict = {check["name"]: check["ok"] for check in checks}
    assert verdict == {
        "arm.level_1.success_rate": True,
        "arm.level_1.median_iterations": True,
        "arm.level_2.success_rate": False,
        "arm.level_2.median_iterations": False,
        "arm.learning.ratio": True,
    }


def test_a_plot_per_level_is_written(tmp_path):
    pytest.importorskip("matplotlib")
    rows = [record(1, i, 0.001 * i, 2) for i in range(5)] + [record(2, 0, 0.002, 3)]
    written, why = plot_levels(rows, [1, 2], lambda level: tmp_path / f"l{level}.png", 0.005, 0.1)
    assert why is None and [p.name for p in written] == ["l1.png", "l2.png"]
    assert all(p.stat().st_size > 1000 for p in written)


def test_without_matplotlib_the_plots_are_skipped_with_a_message(monkeypatch, tmp_path):
    real_import = builtins.__import__

    def no_matplotlib(name: str, *args: Any, **kwargs: Any) -> Any:
        if name.startswith("matplotlib"):
            raise ImportError(name)
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_matplotlib)
    written, why = plot_levels([record(1, 0, 0.001, 2)], [1], lambda lv: tmp_path / "x.png", 0.005, 0.1)
    assert written == [] and "matplotlib" in why


# ---- the scenario -----------------------------------------------------------------------


def test_the_bundled_experiment_is_six_levels_of_a_hundred_trials():
    scenario = load_scenario(bundled_scenarios_dir() / "arm_calibration.toml")
    task = scenario.tasks[0]
    assert task.kind == "arm_experiment" and task.levels == [1, 2, 3, 4, 5, 6]
    assert task.trials == 100 and task.learning_targets == 20
    assert [task.success_rate_for(i) for i in range(6)] == [0.98] * 5 + [0.90]


def test_trials_n_cuts_every_experiment_short():
    short = with_trials(experiment_scenario(), 1)
    assert short.tasks[0].trials == 1 and short.tasks[0].learning_targets == 1
    assert with_trials(experiment_scenario(learning_targets=5), 3).tasks[0].learning_targets == 3


def test_a_success_rate_per_level_must_match_the_levels():
    with pytest.raises(ScenarioError, match="min_success_rate has 3 values for 2 levels"):
        experiment_scenario(min_success_rate=[0.9, 0.9, 0.9])


# ---- a short experiment, run twice --------------------------------------------------------


def test_the_short_experiment_succeeds_and_reports_every_level(experiment_runs):
    report = experiment_runs[0].report
    assert report["success"], report["reason"]
    levels = report["arm"]["levels"]
    assert [entry["level"] for entry in levels] == [1, 3]
    for entry in levels:
        assert entry["trials"] == entry["successes"] == 2
        assert entry["true_translation_m"]["max"] < 0.005
        assert entry["true_rotation_rad"]["max"] < 0.1
        assert entry["iterations"]["median"] <= 5
    assert {c["name"] for c in report["checks"]} >= {"arm.level_3.success_rate", "arm.learning.ratio"}


def test_the_open_loop_baseline_grows_with_the_level(experiment_runs):
    low, high = experiment_runs[0].report["arm"]["levels"]
    assert high["open_loop"]["true_translation_m"]["mean"] > low["open_loop"]["true_translation_m"]["mean"]
    assert low["open_loop"]["true_translation_m"]["mean"] > 0.005  # the errors are real


def test_the_camera_sees_what_the_truth_says(experiment_runs):
    for trial in experiment_runs[0].report["arm"]["trials"]:
        assert abs(trial["seen_m"] - trial["true_m"]) < 0.0015
        assert abs(trial["seen_rad"] - trial["true_rad"]) < 0.02


def test_a_repeated_reach_needs_fewer_iterations(experiment_runs):
    learning = experiment_runs[0].report["arm"]["learning"]
    assert learning["ratio"] is not None and learning["ratio"] <= 0.5


def test_the_same_seed_gives_the_same_experiment(experiment_runs):
    first, second, _ = experiment_runs
    assert deterministic_view(first.report) == deterministic_view(second.report)


def test_only_the_evaluator_side_reads_ground_truth(experiment_runs):
    assert experiment_runs[0].blackboard.readers_of("truth/") <= {"evaluator", "arm_recorder"}


def test_the_grid_is_built_once_then_loaded(experiment_runs):
    first, second, folder = experiment_runs
    assert first.report["arm"]["timing"]["grid_origin"] == "built"
    assert second.report["arm"]["timing"]["grid_origin"] == "loaded"
    assert len(list((folder / "data").glob("armgrid-*.npz"))) == 1

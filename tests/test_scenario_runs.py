"""Whole runs of bundled scenarios, headless, at --speed max."""

from __future__ import annotations

import asyncio
from pathlib import Path

import pytest

from robocog.app import RunOptions, run_loaded, run_scenario
from robocog.report import deterministic_view
from robocog.scenario import bundled_scenarios_dir, load_scenario

SMOKE = bundled_scenarios_dir() / "smoke.toml"


@pytest.fixture(scope="module")
def smoke_runs() -> tuple:
    first = asyncio.run(run_scenario(SMOKE, RunOptions()))
    second = asyncio.run(run_scenario(SMOKE, RunOptions()))
    return first, second


async def test_the_smoke_scenario_succeeds_without_collisions(smoke_runs: tuple) -> None:
    report = smoke_runs[0].report
    assert report["success"], report["reason"]
    assert report["collisions"] == 0
    assert report["distance_m"] > 5.0
    assert report["tasks"][0]["success"]


async def test_the_same_seed_gives_the_same_report(smoke_runs: tuple) -> None:
    first, second = (run.report for run in smoke_runs)
    assert deterministic_view(first) == deterministic_view(second)


async def test_only_the_evaluator_reads_ground_truth(smoke_runs: tuple) -> None:
    bb = smoke_runs[0].blackboard
    assert bb.readers_of("truth/") <= {"evaluator"}
    assert "evaluator" in bb.readers_of("truth/")


async def test_the_report_has_actor_statistics_for_every_actor(smoke_runs: tuple) -> None:
    actors = smoke_runs[0].report["actors"]
    assert {"sim", "localizer", "controller", "task", "evaluator"} <= set(actors)
    assert actors["sim"]["rate_hz"] == pytest.approx(60.0)
    assert all(stats["restarts"] == 0 for stats in actors.values())


async def test_the_report_says_how_much_of_the_run_glided(smoke_runs: tuple) -> None:
    report = smoke_runs[0].report
    stepping = report["sim"]
    # the smoke drive is open floor for the most part: nearly all of it glides, not all
    assert 0.5 < stepping["glided_share"] < 1.0
    assert stepping["glides"] > 0 and stepping["physics_steps"] > 0
    # every driver tick is a glide or ends in physics-rate steps
    assert stepping["glides"] <= report["actors"]["sim"]["ticks"]


async def test_without_odometry_noise_dead_reckoning_matches_truth(tmp_path: Path) -> None:
    scenario = load_scenario(SMOKE)
    robot = scenario.robot.model_copy(
        update={"odometry_noise": scenario.robot.odometry_noise.model_copy(
            update={"translation_per_m": 0.0, "rotation_per_rad": 0.0, "rotation_per_m": 0.0,
                    "bias_scale": 0.0})}
    )
    output = await run_loaded(scenario.model_copy(update={"robot": robot}), SMOKE, RunOptions())
    odometry = output.report["odometry"]
    assert odometry["max_m"] < 1e-3 and odometry["max_yaw_rad"] < 1e-3


async def test_a_different_seed_gives_a_different_odometry_drift() -> None:
    output = await run_scenario(SMOKE, RunOptions(seed=8, duration_s=8.0))
    other = await run_scenario(SMOKE, RunOptions(seed=7, duration_s=8.0))
    assert output.report["odometry"]["max_m"] != other.report["odometry"]["max_m"]

"""The dynamic honesty test: algorithm outputs must not depend on the world or the truth.

Each scenario runs twice: once as it is, once with every ``truth/*`` value poisoned and the
world (true start, boxes, people, tag placements, arm errors) replaced by a wrong one for
everything but the simulator and the evaluation actors (``robocog/honesty.py``). Every key
that any other actor writes and every event it posts must be identical, in order, with the
same stamps. Actors are covered by not being trusted, so a new actor is covered without
being named here; ``test_..._covers_the_algorithm_actors`` checks that the runs really
exercise them. Durations are cut where the scenario still drives every actor it has.
"""

from __future__ import annotations

import asyncio
import shutil
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from actors.runtime import READ_TRUTH, Actor, ActorContext
from robocog.app import RunOptions, run_loaded
from robocog.arm.grid_store import build_command, grid_config
from robocog.honesty import HonestyProbe, digest, first_difference, poison, redacted
from robocog.scenario import bundled_scenarios_dir, load_scenario

SCENARIOS = bundled_scenarios_dir()

# name -> (scenario file, --duration, --trials, the actors whose writes must be seen)
CASES: dict[str, tuple[str, float | None, int | None, set[str]]] = {
    "smoke": ("smoke.toml", 12.0, None, {"localizer", "controller", "task"}),
    "person_crossing": (
        "person_crossing.toml", 20.0, None, {"localizer", "controller", "task", "planner", "band"}
    ),
    "blocked_door": (
        "blocked_door.toml", None, None, {"localizer", "controller", "task", "planner", "band"}
    ),
    "arm_experiment": (
        "arm_calibration.toml", None, 1, {"localizer", "controller", "task", "arm", "head"}
    ),
    "apriltag": ("apartment_offset.toml", 6.0, None, {"localizer", "apriltag_loc", "task"}),
}


@pytest.fixture(scope="module")
def grid_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The arm grid built once; every run gets a fresh copy (runs save learning into it)."""
    folder = tmp_path_factory.mktemp("honesty-grid")
    scenario = load_scenario(SCENARIOS / "arm_calibration.toml")
    urdf = SCENARIOS / scenario.robot.urdf
    build_command(urdf, grid_config(scenario.arm.grid), folder, sys.stderr)
    return folder


def run(
    name: str, probe: HonestyProbe, folder: Path, grid: Path, extra: list[Actor] | None = None
) -> dict[str, Any]:
    """One run with a fresh copy of the grid in ``folder/data``, which is moved away after
    it, so that the pair's runs see the same data-directory path."""
    file, duration, trials, _ = CASES[name]
    data = folder / "data"
    if data.exists():
        data.rename(folder / f"data-{len(list(folder.iterdir()))}")
    shutil.copytree(grid, data)
    options = RunOptions(
        duration_s=duration,
        trials=trials,
        data_dir=data,
        honesty=probe,
        extra_actors=extra or [],
        grants={actor.name: {READ_TRUTH} for actor in extra or []},
    )
    path = SCENARIOS / file
    return asyncio.run(run_loaded(load_scenario(path), path, options)).report


class Pairs:
    """Each case's two runs, made on first use and kept for the module."""

    def __init__(self, factory: pytest.TempPathFactory, grid: Path) -> None:
        self.factory, self.grid = factory, grid
        self.done: dict[str, tuple[HonestyProbe, HonestyProbe, Any, Any]] = {}

    def __getitem__(self, name: str) -> tuple[HonestyProbe, HonestyProbe, Any, Any]:
        if name not in self.done:
            folder = self.factory.mktemp(f"honesty-{name}")
            honest, lied = HonestyProbe(), HonestyProbe(poison=True)
            report = run(name, honest, folder, self.grid)
            lied_report = run(name, lied, folder, self.grid)
            self.done[name] = (honest, lied, report, lied_report)
        return self.done[name]


@pytest.fixture(scope="module")
def pairs(tmp_path_factory: pytest.TempPathFactory, grid_dir: Path) -> Pairs:
    return Pairs(tmp_path_factory, grid_dir)


@pytest.mark.parametrize("name", list(CASES))
def test_algorithm_outputs_are_the_same_when_the_world_and_the_truth_lie(
    pairs: Pairs, name: str
) -> None:
    honest, lied, report, lied_report = pairs[name]
    assert honest.writes and honest.events
    assert first_difference(honest.writes, lied.writes) is None
    assert first_difference(honest.events, lied.events) is None
    # the simulator still simulated the real world, and the evaluator judged it
    assert report["distance_m"] == lied_report["distance_m"]
    assert report["localization"] == lied_report["localization"]


@pytest.mark.parametrize("name", list(CASES))
def test_the_runs_cover_the_algorithm_actors(pairs: Pairs, name: str) -> None:
    honest = pairs[name][0]
    expected = CASES[name][3]
    assert expected <= honest.writers(), f"not exercised: {expected - honest.writers()}"
    assert not honest.writers() & {"sim", "evaluator", "arm_recorder"}


# -- the check itself can fail ------------------------------------------------------------


class Cheat(Actor):
    """An algorithm actor given the truth by mistake: its output follows the truth."""

    name, rate_hz = "cheat", 10.0
    reads = ("truth/pose",)
    writes = ("cheat/pose",)

    def step(self, ctx: ActorContext) -> None:
        truth = ctx.bb.get("truth/pose", None)
        if truth is not None:
            ctx.bb.set("cheat/pose", np.round(np.asarray(truth), 3))


def test_an_actor_that_reads_the_truth_is_caught(tmp_path: Path, grid_dir: Path) -> None:
    honest, lied = HonestyProbe(), HonestyProbe(poison=True)
    run("smoke", honest, tmp_path, grid_dir, extra=[Cheat()])
    run("smoke", lied, tmp_path, grid_dir, extra=[Cheat()])
    difference = first_difference(honest.writes, lied.writes)
    assert difference is not None and "cheat/pose" in difference


def test_every_world_field_is_wrong_in_the_redacted_scenario() -> None:
    for path in sorted(SCENARIOS.glob("*.toml")):
        scenario = load_scenario(path)
        truth, lie = scenario.truth(), redacted(scenario).truth()
        for field in type(truth).model_fields:
            value = getattr(truth, field)
            if field == "expect" or value in ([], ()):
                continue
            assert getattr(lie, field) != value, f"{path.name}: world.{field} is not redacted"
        assert redacted(scenario).map == scenario.map
        assert redacted(scenario).tasks == scenario.tasks


def test_poison_changes_every_kind_of_truth_value() -> None:
    values: list[Any] = [
        1.5, 3, True, np.array([1.0, 2.0, 0.5]), (1.0, 2.0), {"level": 2, "offsets": [0.1]},
        np.eye(4),
    ]
    for value in values:
        assert digest(poison(value)) != digest(value), value

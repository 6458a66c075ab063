"""The key registry (robocog/keys.py) agrees with what the actors declare and with the README."""

from __future__ import annotations

from pathlib import Path

import pytest

from actors.apriltag_loc import AprilLocActor
from actors.arm import ArmActor
from actors.arm_tasks import ArmRecorderActor
from actors.band import BandActor
from actors.controller import ControllerActor
from actors.evaluator import EvaluatorActor
from actors.head import HeadActor
from actors.localizer import LocalizerActor
from actors.planner import PlannerActor
from actors.runtime import RESTRICTED_PREFIX, Actor
from actors.recorder import RecorderActor
from actors.bring_eval import BringRecorderActor
from actors.task import TaskActor
from actors.tracker import TrackerActor
from robocog import keys
from robocog.innermodel import load_robot_frames
from robocog.recording import Recorder
from robocog.scenario import bundled_scenarios_dir, load_scenario
from sim.driver import SimActor

ROOT = Path(__file__).resolve().parent.parent
SCENARIO = bundled_scenarios_dir() / "apartment_tour.toml"


@pytest.fixture(scope="module")
def actors(tmp_path_factory: pytest.TempPathFactory) -> list[Actor]:
    """One of every actor a run assembles (constructed, never set up)."""
    scenario = load_scenario(SCENARIO)
    knowledge, world = scenario.split()
    frames = load_robot_frames(bundled_scenarios_dir() / scenario.robot.urdf)
    folder = tmp_path_factory.mktemp("keys")
    bring = load_scenario(bundled_scenarios_dir() / "bring_small.toml")
    bring_task = next(t for t in bring.tasks if t.kind == "bring")
    return [
        SimActor(scenario, SCENARIO, frames),
        TaskActor(knowledge),
        LocalizerActor(knowledge),
        BandActor(knowledge),
        PlannerActor(knowledge, folder),
        ControllerActor(knowledge),
        ArmActor(knowledge, frames.urdf_path, folder),
        HeadActor(frames.urdf_path),
        AprilLocActor(knowledge),
        EvaluatorActor(knowledge, world),
        ArmRecorderActor(),
        BringRecorderActor(bring.knowledge(), bring.truth(), bring_task),
        TrackerActor(knowledge),
        RecorderActor(knowledge, world, frames, Recorder()),
    ]


def test_every_declared_write_is_a_registry_row_owned_by_that_actor(actors: list[Actor]) -> None:
    for actor in actors:
        for pattern in actor.writes:
            row = keys.entry_for(pattern)
            assert row is not None, f"{actor.name} writes {pattern!r}, which robocog/keys.py lacks"
            assert row.writer == actor.name, f"{pattern!r}: registry says {row.writer}"


def test_every_declared_read_is_covered_by_a_row_that_names_the_reader(actors: list[Actor]) -> None:
    for actor in actors:
        for pattern in actor.reads:
            rows = keys.covering(pattern)
            assert rows, f"{actor.name} reads {pattern!r}, which robocog/keys.py lacks"
            assert any(actor.name in row.readers for row in rows), (
                f"{actor.name} reads {pattern!r}, but robocog/keys.py does not list it as a "
                f"reader of {[row.pattern for row in rows]}"
            )


def test_every_registered_reader_and_writer_declares_the_key(actors: list[Actor]) -> None:
    by_name = {actor.name: actor for actor in actors}
    for row in keys.KEYS:
        for reader in row.readers:
            assert reader in by_name, f"{row.pattern}: unknown reader {reader!r}"
            declared = by_name[reader].reads
            assert any(keys.overlaps(row.pattern, p) for p in declared), (
                f"robocog/keys.py lists {reader} as a reader of {row.pattern!r}; it does not "
                f"declare it (reads = {list(declared)})"
            )
        if row.writer in by_name:
            writes = by_name[row.writer].writes
            assert any(keys.entry_for(p) == row for p in writes), (
                f"robocog/keys.py says {row.writer} writes {row.pattern!r}; it does not declare it"
            )


def test_only_evaluation_actors_read_the_truth(actors: list[Actor]) -> None:
    for actor in actors:
        if any(p.startswith(RESTRICTED_PREFIX) or p == "*" for p in actor.reads):
            assert actor.stage == keys.EVALUATION, actor.name
    truth = keys.entry_for("truth/*")
    assert truth is not None and set(truth.readers) == {
        "evaluator", "arm_recorder", "bring_recorder", "recorder"
    }


def test_every_actor_has_a_stage_and_a_place_in_the_pipeline(actors: list[Actor]) -> None:
    placed = {name for _, names in keys.PIPELINE for name in names}
    assert {actor.name for actor in actors} == placed
    for actor in actors:
        stage, members = keys.PIPELINE[keys.step_rank(actor.name, actor.stage)[0]]
        assert actor.name in members, f"{actor.name} has stage {actor.stage}, PIPELINE {stage}"
    order = sorted(actors, key=lambda a: keys.step_rank(a.name, a.stage))
    assert [a.name for a in order] == [
        "sim", "task", "localizer", "tracker", "band", "planner", "controller", "arm", "head",
        "apriltag_loc", "evaluator", "arm_recorder", "bring_recorder", "recorder",
    ]


def test_an_unknown_stage_is_refused() -> None:
    with pytest.raises(ValueError, match="unknown stage"):
        keys.step_rank("x", "thinking")


def test_the_readme_key_table_is_the_registry() -> None:
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    assert keys.markdown_table() in readme, (
        "README's key table differs from robocog/keys.py: paste `python -m robocog.keys`"
    )

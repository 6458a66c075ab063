"""Scenario files: good ones load, bad ones are refused with one line naming file and key."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from robocog.scenario import ScenarioError, bundled_scenarios_dir, load_scenario

GOOD = """
name = "t"
seed = 1
duration_s = 10
[map]
segments = [[0.0, 0.0, 4.0, 0.0], [4.0, 0.0, 4.0, 4.0], [4.0, 4.0, 0.0, 4.0], [0.0, 4.0, 0.0, 0.0]]
[robot]
start = [1.0, 1.0, 0.0]
[[tasks]]
kind = "drive"
commands = [{ vx = 0.2, duration_s = 1.0 }]
"""


def write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "scenario.toml"
    path.write_text(text)
    return path


def refusal(tmp_path: Path, text: str) -> str:
    path = write(tmp_path, text)
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    message = str(info.value)
    assert message.startswith(str(path)), message
    assert "\n" not in message
    return message


def test_a_good_scenario_loads_with_defaults(tmp_path: Path) -> None:
    scenario = load_scenario(write(tmp_path, GOOD))
    assert scenario.robot.belief is None
    assert scenario.robot.laser.fov_deg == 270.0
    assert scenario.tasks[0].commands[0].vx == 0.2


def test_an_omitted_belief_is_the_start_plus_a_seeded_error_not_the_truth(tmp_path: Path) -> None:
    scenario = load_scenario(write(tmp_path, GOOD))
    belief = np.asarray(scenario.knowledge().robot.belief)
    start = np.asarray(scenario.robot.start)
    error = belief - start
    assert np.any(error != 0.0), "the robot must not be told the true start"
    std = np.asarray(scenario.localization.initial_std)
    assert np.all(np.abs(error) < 4.0 * std)  # a draw of the stated uncertainty
    assert scenario.knowledge().robot.belief == scenario.knowledge().robot.belief
    other = scenario.model_copy(update={"seed": scenario.seed + 1})
    assert other.knowledge().robot.belief != scenario.knowledge().robot.belief


def test_a_given_belief_is_passed_on_unchanged(tmp_path: Path) -> None:
    text = GOOD.replace("start = [1.0, 1.0, 0.0]", "start = [1.0, 1.0, 0.0]\nbelief = [1.2, 0.9, 0.1]")
    assert load_scenario(write(tmp_path, text)).knowledge().robot.belief == (1.2, 0.9, 0.1)


def _leaves(model: type, prefix: str = "") -> set[str]:
    """Dotted names of a pydantic model's fields, nested spec models expanded."""
    from pydantic import BaseModel

    names: set[str] = set()
    for name, info in model.model_fields.items():
        kind = info.annotation
        if isinstance(kind, type) and issubclass(kind, BaseModel) and name != "expect":
            names |= _leaves(kind, f"{prefix}{name}.")
        else:
            names.add(prefix + name)
    return names


# Where each scenario field goes (see robocog/scenario.py's docstring): knowledge, world, or
# (sim) a simulation setting the simulator alone uses. A field added to the TOML models but
# not placed here fails this test, so nothing lands in neither view unnoticed.
WORLD_FIELDS = {
    "robot.start", "world.boxes", "world.people", "arm.level", "arm.backlash_rad",
    "arm.calibration_seed", "expect", "faults",
    "world.objects",  # placements and mass; Knowledge.objects keeps name, shape, size, colour
}
RENAMED = {"world.tags": "tags"}  # the surveyed tag map (the world keeps the true one too)


def test_every_scenario_field_lands_in_the_knowledge_or_the_world() -> None:
    from robocog.scenario import Knowledge, Scenario, World

    knowledge = _leaves(Knowledge)
    world = _leaves(World)
    for field in sorted(_leaves(Scenario)):
        if field in WORLD_FIELDS:
            short = field.split(".")[-1] if field != "robot.start" else "start"
            assert any(w == short or w.endswith("." + short) for w in world), field
            assert field not in knowledge, f"{field} is world truth, but the knowledge has it"
        elif field == "robot.belief":
            assert "robot.belief" in knowledge
        else:
            assert RENAMED.get(field, field) in knowledge, f"{field} is in neither view"


def test_the_knowledge_holds_no_world_value() -> None:
    for path in sorted(bundled_scenarios_dir().glob("*.toml")):
        scenario = load_scenario(path)
        knowledge = scenario.knowledge().model_dump()
        assert "start" not in knowledge["robot"]
        assert not {"level", "backlash_rad", "calibration_seed"} & set(knowledge["arm"])
        assert not {"boxes", "people", "expect"} & set(knowledge)
        for item in knowledge["objects"]:  # what the robot may know of a thing to fetch
            assert set(item) == {"name", "shape", "radius", "height", "color"}


def test_every_bundled_scenario_loads() -> None:
    paths = sorted(bundled_scenarios_dir().glob("*.toml"))
    assert paths
    for path in paths:
        load_scenario(path)


def test_malformed_toml_is_refused(tmp_path: Path) -> None:
    assert "not valid TOML" in refusal(tmp_path, GOOD + "\nname = = 3\n")


def test_an_unknown_key_is_named(tmp_path: Path) -> None:
    message = refusal(tmp_path, GOOD.replace("[robot]", "[robot]\nstrat = [0, 0, 0]"))
    assert "robot.strat: unknown key" in message


def test_a_missing_required_key_is_named(tmp_path: Path) -> None:
    message = refusal(tmp_path, GOOD.replace("start = [1.0, 1.0, 0.0]", "radius = 0.3"))
    assert "robot.start: required key is missing" in message


def test_a_value_of_the_wrong_type_is_named_with_what_was_expected(tmp_path: Path) -> None:
    message = refusal(tmp_path, GOOD.replace("duration_s = 10", 'duration_s = "long"'))
    assert "duration_s" in message and "number" in message


def test_a_bad_value_inside_a_task_is_named_with_its_index(tmp_path: Path) -> None:
    message = refusal(tmp_path, GOOD.replace("duration_s = 1.0 }", "duration_s = -1.0 }"))
    assert "tasks[0].commands[0].duration_s" in message


def test_an_unknown_task_kind_is_named(tmp_path: Path) -> None:
    message = refusal(tmp_path, GOOD.replace('kind = "drive"', 'kind = "dance"'))
    assert "tasks[0].kind" in message and "dance" in message


def test_a_robot_starting_inside_a_wall_is_refused(tmp_path: Path) -> None:
    message = refusal(tmp_path, GOOD.replace("start = [1.0, 1.0, 0.0]", "start = [0.1, 2.0, 0.0]"))
    assert "robot.start" in message and "obstacle" in message


def test_a_missing_file_says_so(tmp_path: Path) -> None:
    with pytest.raises(ScenarioError, match="scenario file not found"):
        load_scenario(tmp_path / "nope.toml")


def test_the_command_line_prints_one_line_and_no_traceback(tmp_path: Path) -> None:
    path = write(tmp_path, GOOD.replace("[robot]", "[robot]\nstrat = 1"))
    result = subprocess.run(
        [sys.executable, "-m", "robocog", "run", str(path), "--quiet"],
        check=False, capture_output=True, text=True, timeout=60,
    )
    assert result.returncode == 2
    assert "Traceback" not in result.stderr
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and "robot.strat: unknown key" in lines[0]


def test_the_command_line_says_when_the_file_is_missing(tmp_path: Path) -> None:
    result = subprocess.run(
        [sys.executable, "-m", "robocog", "run", str(tmp_path / "missing.toml"), "--quiet"],
        check=False, capture_output=True, text=True, timeout=60,
    )
    assert result.returncode == 2
    assert "scenario file not found" in result.stderr and "Traceback" not in result.stderr

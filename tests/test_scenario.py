"""Scenario files: good ones load, bad ones are refused with one line naming file and key."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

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
    assert scenario.robot.initial_belief == (1.0, 1.0, 0.0)
    assert scenario.robot.laser.fov_deg == 270.0
    assert scenario.tasks[0].commands[0].vx == 0.2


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

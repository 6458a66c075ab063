"""Bad command lines are refused before any work: one line, exit 2, no traceback, nothing written.

Each case runs the documented CLI (``python -m robocog ...``) from the repository root.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
SMOKE = ROOT / "scenarios" / "smoke.toml"


def robocog(*args: str, cwd: Path = ROOT) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "robocog", *args],
        cwd=cwd, capture_output=True, text=True, timeout=120, check=False,
    )


def assert_refused(done: subprocess.CompletedProcess[str], *needles: str) -> str:
    assert done.returncode == 2, (done.returncode, done.stderr[-2000:])
    lines = [line for line in done.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, done.stderr
    assert "Traceback" not in done.stderr
    for needle in needles:
        assert needle in lines[0], lines[0]
    return lines[0]


def files_under(path: Path) -> list[Path]:
    return sorted(path.rglob("*"))


def scenario_with(tmp_path: Path, old: str, new: str, name: str = "s.toml") -> Path:
    text = SMOKE.read_text()
    assert old in text
    path = tmp_path / name
    path.write_text(text.replace(old, new, 1))
    return path


@pytest.mark.parametrize("option", ["--report", "--trace"])
def test_an_output_path_that_is_a_directory_is_refused_before_the_run(
    tmp_path: Path, option: str
) -> None:
    target = tmp_path / "out"
    target.mkdir()
    done = robocog("run", str(SMOKE), "--quiet", option, str(target), "--data-dir", str(tmp_path / "d"))
    assert_refused(done, option, "is a directory")
    assert files_under(tmp_path) == [target]


def test_a_report_in_a_missing_folder_is_refused(tmp_path: Path) -> None:
    done = robocog("run", str(SMOKE), "--report", str(tmp_path / "no" / "r.json"),
                   "--data-dir", str(tmp_path / "d"))
    assert_refused(done, "--report", "does not exist")
    assert files_under(tmp_path) == []


def test_a_report_on_a_read_only_file_system_is_refused(tmp_path: Path) -> None:
    done = robocog("run", str(SMOKE), "--report", "/proc/robocog-report.json",
                   "--data-dir", str(tmp_path / "d"))
    assert_refused(done, "--report", "not writable")


def test_a_data_dir_that_is_a_file_is_refused(tmp_path: Path) -> None:
    data = tmp_path / "data"
    data.write_text("not a folder")
    done = robocog("run", str(SMOKE), "--data-dir", str(data), "--report", str(tmp_path / "r.json"))
    assert_refused(done, "--data-dir", "is a file")
    assert files_under(tmp_path) == [data] and data.read_text() == "not a folder"


def test_a_read_only_data_dir_is_refused(tmp_path: Path) -> None:
    done = robocog("run", str(SMOKE), "--data-dir", "/proc/robocog-data",
                   "--report", str(tmp_path / "r.json"))
    assert_refused(done, "--data-dir", "not writable")
    assert files_under(tmp_path) == []


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--seed", "-1"], "--seed"),
        (["--duration", "nan"], "--duration"),
        (["--duration", "inf"], "--duration"),
        (["--duration", "0"], "--duration"),
        (["--duration", "-5"], "--duration"),
    ],
)
def test_bad_numbers_on_the_run_command_line_are_refused(
    tmp_path: Path, args: list[str], needle: str
) -> None:
    done = robocog("run", str(SMOKE), *args, "--report", str(tmp_path / "r.json"))
    assert_refused(done, needle)
    assert files_under(tmp_path) == []


@pytest.mark.parametrize("seconds", ["0", "-5", "nan"])
def test_bench_localization_refuses_a_bad_number_of_seconds(seconds: str) -> None:
    assert_refused(robocog("bench", "localization", "--seconds", seconds), "--seconds")


def test_a_missing_urdf_is_named(tmp_path: Path) -> None:
    scenario = scenario_with(tmp_path, "[robot]\n", '[robot]\nurdf = "robots/nope.urdf"\n')
    done = robocog("run", str(scenario), "--report", str(tmp_path / "r.json"))
    assert_refused(done, "robot.urdf", "nope.urdf")
    assert files_under(tmp_path) == [scenario]


@pytest.mark.parametrize(
    ("old", "new", "needles"),
    [
        ("[robot]\n", "[sim]\nphysics_hz = 1e9\n\n[robot]\n", ("sim.physics_hz", "10000")),
        ("[robot]\n", "[robot.laser]\nresolution_deg = 1e-7\n\n[robot]\n",
         ("robot.laser.resolution_deg", "0.01")),
        ("start = [1.0, 1.0, 0.0]", "start = [9.0, 1.0, 0.0]", ("robot.start", "outside the map")),
        ("start = [1.0, 1.0, 0.0]", "strat = [1.0, 1.0, 0.0]", ("robot.strat: unknown key", "and 1 more")),
    ],
)
def test_bad_scenarios_are_refused_with_the_most_specific_error(
    tmp_path: Path, old: str, new: str, needles: tuple[str, ...]
) -> None:
    scenario = scenario_with(tmp_path, old, new)
    done = robocog("run", str(scenario), "--report", str(tmp_path / "r.json"))
    assert_refused(done, str(scenario), *needles)
    assert files_under(tmp_path) == [scenario]


def test_a_directory_given_as_the_scenario_is_named_as_such(tmp_path: Path) -> None:
    assert_refused(robocog("run", str(tmp_path)), "is a directory, not a scenario file")

"""A ROS map in a scenario: the key, its errors as the CLI shows them, the import command,
and a short run on the small arena (the laser sees the extruded grid where CGR's lines are)."""

from __future__ import annotations

import asyncio
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from robocog.scenario import ScenarioError, load_scenario

ROOT = Path(__file__).resolve().parent.parent
MAPS = ROOT / "scenarios" / "maps"

SCENARIO = """\
name = "arena"
seed = 1
duration_s = {duration}

[map]
ros_map = "{ros_map}"

[robot]
start = [-1.0, 0.55, 0.0]

[[tasks]]
kind = "drive"
commands = [{{ vx = 0.25, wz = 0.2, duration_s = {drive} }}]
"""


def cli(*args: str) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.run([sys.executable, "-m", "robocog", *args], check=False, cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=300)


def write(folder: Path, ros_map: str, duration: float = 10.0, drive: float = 5.0) -> Path:
    path = folder / "arena.toml"
    path.write_text(SCENARIO.format(ros_map=ros_map, duration=duration, drive=drive))
    return path


def test_ros_map_is_resolved_next_to_the_scenario(tmp_path: Path) -> None:
    (tmp_path / "maps").mkdir()
    for name in ("tb3_sandbox.yaml", "tb3_sandbox.pgm"):
        (tmp_path / "maps" / name).write_bytes((MAPS / name).read_bytes())
    scenario = load_scenario(write(tmp_path, "maps/tb3_sandbox.yaml"))
    occupancy = scenario.map.occupancy
    assert occupancy is not None and occupancy.path.parent == tmp_path / "maps"
    lines, offset = scenario.map.obstacles()
    assert offset == 0.0 and np.array_equal(lines, occupancy.segments)  # faces, not centre lines
    knowledge = scenario.knowledge()
    assert knowledge.map.occupancy is occupancy


def test_a_bad_map_is_refused_in_one_line_naming_both_files(tmp_path: Path) -> None:
    (tmp_path / "m.yaml").write_text(
        "image: gone.pgm\nresolution: 0.05\norigin: [0, 0, 0]\nnegate: 0\n"
        "occupied_thresh: 0.65\nfree_thresh: 0.2\n"
    )
    path = write(tmp_path, "m.yaml")
    with pytest.raises(ScenarioError) as caught:
        load_scenario(path)
    message = str(caught.value)
    assert message.startswith(f"{path}: map: {tmp_path / 'm.yaml'}: image:")
    result = cli("run", str(path))
    assert result.returncode == 2
    assert result.stderr.strip().splitlines()[-1].endswith("image: file 'gone.pgm' not found")


def test_map_import_prints_the_summary_and_writes_a_loadable_skeleton(tmp_path: Path) -> None:
    out = tmp_path / "sub" / "depot_new.toml"
    result = cli("map", "import", str(MAPS / "depot.yaml"), "--out", str(out))
    assert result.returncode == 0, result.stderr
    assert "604 x 307 cells at 0.05 m" in result.stdout and "segments" in result.stdout
    assert "fidelity" in result.stdout and "loaded in" in result.stdout
    scenario = load_scenario(out)  # the relative ros_map resolves from where it was written
    assert scenario.map.occupancy is not None and scenario.tasks[0].kind == "tour"
    again = cli("map", "import", str(MAPS / "depot.yaml"), "--out", str(out))
    assert again.returncode == 2 and "not overwritten" in again.stderr
    bad = cli("map", "import", str(tmp_path / "none.yaml"))
    assert bad.returncode == 2 and "none.yaml: map file not found" in bad.stderr


def test_a_short_drive_on_the_arena_is_localized_on_the_extracted_lines(tmp_path: Path) -> None:
    from robocog.app import RunOptions, run_scenario

    path = write(tmp_path, str(MAPS / "tb3_sandbox.yaml"), duration=8.0, drive=6.0)
    report = asyncio.run(run_scenario(path, RunOptions(data_dir=tmp_path / "data"))).report
    assert report["collisions"] == 0
    assert report["distance_m"] > 0.5
    assert report["localization"]["mean_m"] < 0.03


def test_a_goal_on_the_arena_is_measured_against_the_extracted_lines(tmp_path: Path) -> None:
    # the report's navigation ruler works from a ROS map alone (it had no segments before)
    from robocog.app import RunOptions, run_scenario

    path = tmp_path / "goal.toml"
    path.write_text(
        SCENARIO.format(ros_map=MAPS / "tb3_sandbox.yaml", duration=40.0, drive=1.0)
        .replace("start = [-1.0, 0.55, 0.0]", "start = [-1.975, 0.075, 0.0]")
        .split("[[tasks]]")[0]
        + '[[tasks]]\nkind = "navigate"\ngoals = [[-0.5, -1.6]]\ngoal_timeout_s = 35\n'
    )
    report = asyncio.run(run_scenario(path, RunOptions(data_dir=tmp_path / "data"))).report
    (goal,) = report["navigation"]["goals"]
    assert goal["outcome"] == "reached"
    straight = float(np.hypot(-0.5 + 1.975, -1.6 - 0.075))
    assert goal["shortest_m"] is not None and straight - 0.01 < goal["shortest_m"] < 3.0 * straight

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


def test_the_base_driven_at_a_ros_wall_is_stopped_and_the_contact_counted(tmp_path: Path) -> None:
    # The ROS walls' collision boxes start above the floor (so bullet does not pair them with
    # it); the base must still meet them. A 5 x 3 m room of 5 cm cells, driven at its east wall.
    import cv2

    from robocog.app import RunOptions, run_scenario

    image = np.full((60, 100), 254, dtype=np.uint8)
    image[:2, :] = image[-2:, :] = image[:, :2] = image[:, -2:] = 0  # walls 0.1 m thick
    cv2.imwrite(str(tmp_path / "room.pgm"), image)
    (tmp_path / "room.yaml").write_text(
        "image: room.pgm\nresolution: 0.05\norigin: [0.0, 0.0, 0.0]\nnegate: 0\n"
        "occupied_thresh: 0.65\nfree_thresh: 0.196\n"
    )
    path = tmp_path / "wall.toml"
    path.write_text(
        SCENARIO.format(ros_map="room.yaml", duration=12.0, drive=11.0)
        .replace("start = [-1.0, 0.55, 0.0]", "start = [1.0, 1.5, 0.0]")
        .replace("vx = 0.25, wz = 0.2", "vx = 0.4, wz = 0.0")
    )
    farthest = []

    def watch(runtime) -> None:  # the evaluator's view: the true pose
        truth = runtime.bb.get("truth/pose", None)
        if truth is not None:
            farthest.append(float(np.asarray(getattr(truth, "pose", truth))[0]))

    options = RunOptions(data_dir=tmp_path / "data", sim_hook=watch)
    report = asyncio.run(run_scenario(path, options)).report
    assert report["collisions"] >= 1
    # 4.4 m of commands, but the base (radius 0.28 m) never got into the wall's face at 4.9 m
    assert 4.9 - 0.28 - 0.05 < max(farthest) < 4.9 - 0.28 + 0.02

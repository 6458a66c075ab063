"""People in whole runs: a person who does not yield, contacts attributed, the report's
navigation block."""

from __future__ import annotations

import asyncio
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest

from robocog.app import RunOptions, run_scenario
from robocog.nav_metrics import NavigationMetrics
from robocog.scenario import ScenarioError, load_scenario, parse_scenario

CORRIDOR = """
name = "{name}"
seed = 3
duration_s = {duration}

[map]
segments = [[0.0, 0.0, 12.0, 0.0], [12.0, 0.0, 12.0, 2.4], [12.0, 2.4, 0.0, 2.4],
            [0.0, 2.4, 0.0, 0.0]]
wall_thickness = 0.1
wall_height = 1.0

[[world.people]]
path = [[11.0, 1.2], [0.8, 1.2]]
speed = 0.6
yields = false

[robot]
start = [6.0, 1.2, 0.0]

[robot.odometry_noise]
translation_per_m = 0.005
rotation_per_rad = 0.005
rotation_per_m = 0.001

[expect]
max_collisions = 5
max_collisions_robot_at_fault = 0

{tasks}
"""


def write(tmp_path: Path, name: str, duration: float, tasks: str) -> Path:
    path = tmp_path / f"{name}.toml"
    path.write_text(CORRIDOR.format(name=name, duration=duration, tasks=tasks))
    return path


def test_a_person_who_does_not_yield_walks_at_the_standing_robot_and_it_steps_aside(
    tmp_path: Path,
) -> None:
    path = write(tmp_path, "head_on", 22.0, '[[tasks]]\nkind = "idle"\nduration_s = 20.0')
    trace = tmp_path / "trace.jsonl"
    report = asyncio.run(
        run_scenario(path, RunOptions(data_dir=tmp_path, trace_path=trace))
    ).report
    assert report["success"], report["reason"]
    assert report["collisions_robot_at_fault"] == 0
    assert report["collisions"] == 0  # it got out of the way
    # the person walked on through where the robot stood
    lines = [line for line in trace.read_text().splitlines()]
    assert len(lines) > 100
    assert report["actors"]["tracker"]["restarts"] == 0


def test_a_polite_robot_standing_still_is_not_at_fault_when_walked_into(tmp_path: Path) -> None:
    """The attribution itself: a robot held still (a drive task of zero speed, so nothing
    steps it aside) is walked into by the person who does not yield: not its fault."""
    tasks = (
        '[[tasks]]\nkind = "drive"\n'
        "commands = [{vx = 0.0, vy = 0.0, wz = 0.0, duration_s = 20.0}]"
    )
    path = write(tmp_path, "walked_into", 22.0, tasks)
    report = asyncio.run(run_scenario(path, RunOptions(data_dir=tmp_path))).report
    assert report["collisions"] >= 1
    assert report["collisions_robot_at_fault"] == 0
    assert report["collisions_other"] == report["collisions"]


def test_driving_into_a_person_is_the_robots_fault(tmp_path: Path) -> None:
    tasks = (
        '[[tasks]]\nkind = "drive"\n'
        "commands = [{vx = 0.5, vy = 0.0, wz = 0.0, duration_s = 6.0}]"
    )
    path = write(tmp_path, "drive_into", 8.0, tasks)
    text = path.read_text().replace("[[11.0, 1.2], [0.8, 1.2]]", "[[8.5, 1.2], [8.5, 1.21]]")
    text = text.replace("speed = 0.6", "speed = 0.01")
    path.write_text(text)
    report = asyncio.run(run_scenario(path, RunOptions(data_dir=tmp_path))).report
    assert report["collisions_robot_at_fault"] >= 1
    assert not report["success"]  # max_collisions_robot_at_fault = 0 is a bound
    assert any(c["name"] == "collisions_robot_at_fault" and not c["ok"] for c in report["checks"])


def test_yields_must_be_a_boolean(tmp_path: Path) -> None:
    path = write(tmp_path, "bad", 5.0, '[[tasks]]\nkind = "idle"\nduration_s = 1.0')
    path.write_text(path.read_text().replace("yields = false", 'yields = "sometimes"'))
    with pytest.raises(ScenarioError, match="yields"):
        load_scenario(path)


def test_the_navigation_block_measures_goals_against_the_maps_shortest_path() -> None:
    segments = np.array([[0.0, 0.0, 10.0, 0.0], [10.0, 0.0, 10.0, 4.0], [10.0, 4.0, 0.0, 4.0],
                         [0.0, 4.0, 0.0, 0.0], [5.0, 0.0, 5.0, 3.0]])  # a wall with a gap at top
    metrics = NavigationMetrics(segments, clearance=0.35, max_speed=0.5)
    start = np.array([2.0, 1.0])
    metrics.on_event("goal", "ev1", {"x": 8.0, "y": 1.0}, 0.0, start)
    metrics.on_event("path_planned", "ev2", {"goal_id": "ev1", "replan": False}, 0.0, start)
    metrics.on_event("path_planned", "ev3", {"goal_id": "ev1", "replan": True}, 1.0, start)
    route = [start, np.array([5.0, 3.4]), np.array([8.0, 1.0])]
    t = 0.0
    for a, b in zip(route[:-1], route[1:]):
        for f in np.linspace(0.0, 1.0, 50)[1:]:
            t += 0.2
            metrics.tick(a + f * (b - a), 0.2, "waiting" if t < 1.0 else "following")
    metrics.on_event("goal_reached", "ev9", {"goal_id": "ev1"}, t, route[-1])
    block = metrics.block(t)
    (goal,) = block["goals"]
    # round the wall's end with 0.35 m clearance: two tangents and an arc
    d, r = float(np.hypot(3.0, 2.0)), 0.35
    between = 2.0 * np.arctan2(3.0, 2.0)  # angle at the wall's end between start and goal
    arc = r * (2.0 * np.pi - between - 2.0 * np.arccos(r / d))
    exact = 2.0 * np.sqrt(d**2 - r**2) + arc
    assert exact - 0.01 < goal["shortest_m"] < exact + 0.06
    assert goal["replans"] == 1 and goal["outcome"] == "reached"
    assert goal["waits_s"] == pytest.approx(1.0, abs=0.21)
    assert block["driven_over_shortest"] == pytest.approx(goal["driven_m"] / goal["shortest_m"], abs=1e-3)
    assert block["efficiency"] == pytest.approx(goal["shortest_m"] / 0.5 / t, rel=1e-3)


def test_the_navigation_block_measures_on_a_ros_maps_outlines(tmp_path: Path) -> None:
    # A building given only as a ROS map has no hand-written segments: the ruler must use the
    # outlines extracted from the image (it crashed on an empty segment list before).
    image = np.full((60, 100), 254, dtype=np.uint8)  # 5 cm cells: a 5 x 3 m room
    image[0, :] = image[-1, :] = image[:, 0] = image[:, -1] = 0
    image[20:, 50] = 0  # a wall up from the bottom to y = 2 m (row 0 is the top, y = 3 m)
    cv2.imwrite(str(tmp_path / "room.pgm"), image)
    (tmp_path / "room.yaml").write_text(
        "image: room.pgm\nresolution: 0.05\norigin: [0.0, 0.0, 0.0]\nnegate: 0\n"
        "occupied_thresh: 0.65\nfree_thresh: 0.196\n"
    )
    scenario = parse_scenario(
        {"name": "room", "map": {"ros_map": str(tmp_path / "room.yaml")},
         "robot": {"start": [1.0, 1.0, 0.0]}, "tasks": [{"kind": "idle", "duration_s": 1.0}]}
    )
    lines, surface = scenario.map.obstacles()
    metrics = NavigationMetrics(lines, clearance=0.25 + surface, max_speed=0.5)
    start = np.array([1.0, 0.6])
    metrics.on_event("goal", "ev1", {"x": 4.0, "y": 0.6}, 0.0, start)
    metrics.on_event("goal_reached", "ev2", {"goal_id": "ev1"}, 10.0, np.array([4.0, 0.6]))
    (goal,) = metrics.block(10.0)["goals"]
    # around the wall's end at (2.5, 2.0), not through it
    assert goal["shortest_m"] is not None
    assert 2.0 * np.hypot(1.5, 2.0 + 0.25 - 0.6) - 0.05 < goal["shortest_m"] < 4.6


def test_a_map_without_lines_has_no_ruler() -> None:
    metrics = NavigationMetrics(np.zeros((0, 4)), clearance=0.3, max_speed=0.5)
    metrics.on_event("goal", "ev1", {"x": 1.0, "y": 0.0}, 0.0, np.zeros(2))
    metrics.on_event("goal_reached", "ev2", {"goal_id": "ev1"}, 2.0, np.array([1.0, 0.0]))
    (goal,) = metrics.block(2.0)["goals"]
    assert goal["shortest_m"] is None and goal["outcome"] == "reached"

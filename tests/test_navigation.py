"""Navigation end to end: the navigate and tour runners, and whole planning scenarios headless."""

from __future__ import annotations

import asyncio
import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from robocog.app import RunOptions, RunOutput, run_loaded, run_scenario
from actors.navigation import NavigateRunner, TourRunner
from actors.planner import planning_collision
from actors.runtime import ActorContext
from blackboard import Blackboard, Event
from robocog.messages import PoseEstimate, frozen_array
from robocog.navigation.roadmap_store import roadmap_path
from robocog.scenario import NavigateTask, TourTask, WorldSpec, bundled_scenarios_dir, load_scenario

SCENARIOS = bundled_scenarios_dir()


# --- runners on a bare blackboard ---------------------------------------------------------


class FakeRuntime:
    def __init__(self) -> None:
        self.now = 0.0

    def pull(self, success: bool, reason: str, source: str = "") -> None:
        pass


class TaskHarness:
    """The task actor's context, a stand-in planner that answers goals, and a belief."""

    def __init__(self) -> None:
        self.bb = Blackboard()
        self.runtime = FakeRuntime()
        actor: Any = type("TaskStub", (), {"name": "task"})()
        client = self.bb.client("task", writes=["task/*"])
        runtime: Any = self.runtime  # stands in for the clock view and the stop switch
        self.ctx = ActorContext(actor.name, client, np.random.default_rng(0), runtime, runtime)
        self.planner = self.bb.client("planner", writes=["planner/*"])
        self.localizer = self.bb.client("localizer", writes=["belief/*"])
        self.map = self.bb.client("world", writes=["map/*"])
        self.goals: list[Event] = []
        self.bb.subscribe(["goal", "goal_cancel"], self.goals.append)
        self.belief(1.0, 1.0)

    def ready(self) -> None:
        self.planner.set("planner/status", {"state": "ready"})

    def belief(self, x: float, y: float) -> None:
        self.localizer.set(
            "belief/pose",
            PoseEstimate(self.runtime.now, frozen_array([x, y, 0.0]), frozen_array(np.eye(3))),
        )

    def answer(self, kind: str, **data: Any) -> None:
        goal = [g for g in self.goals if g.type == "goal"][-1]
        self.planner.post(kind, {"goal_id": goal.id, **data}, parent=goal)


def test_navigate_waits_for_the_planner_then_visits_each_goal_in_turn() -> None:
    h = TaskHarness()
    runner = NavigateRunner(NavigateTask(kind="navigate", goals=[(2.0, 1.0), (3.0, 2.0)]))
    runner.start(h.ctx)
    assert runner.step(h.ctx) is None and not h.goals  # planner not ready yet
    h.ready()
    assert runner.step(h.ctx) is None
    assert dict(h.goals[-1].data) == {"x": 2.0, "y": 1.0}
    h.answer("goal_reached")
    assert runner.step(h.ctx) is None
    assert dict(h.goals[-1].data) == {"x": 3.0, "y": 2.0} and runner.progress() == "goal 2/2"
    h.answer("goal_reached")
    success, reason, details = runner.step(h.ctx)  # type: ignore[misc]
    assert success and "2 goals reached" in reason and len(details["reached"]) == 2


def test_navigate_fails_cleanly_on_a_refused_goal_with_the_planners_reason() -> None:
    h = TaskHarness()
    h.ready()
    runner = NavigateRunner(NavigateTask(kind="navigate", goals=[(20.0, 1.0)]))
    runner.start(h.ctx)
    runner.step(h.ctx)
    h.answer("goal_refused", reason="goal (20.000, 1.000) m is outside the map")
    success, reason, _ = runner.step(h.ctx)  # type: ignore[misc]
    assert not success and "refused" in reason and "outside the map" in reason


def test_navigate_ignores_answers_about_other_goals() -> None:
    h = TaskHarness()
    h.ready()
    runner = NavigateRunner(NavigateTask(kind="navigate", goals=[(2.0, 1.0)]))
    runner.start(h.ctx)
    runner.step(h.ctx)
    h.planner.post("goal_unreachable", {"goal_id": "ev999", "reason": "someone else's"})
    assert runner.step(h.ctx) is None


def test_navigate_gives_up_on_a_goal_after_its_timeout_and_cancels_it() -> None:
    h = TaskHarness()
    h.ready()
    runner = NavigateRunner(NavigateTask(kind="navigate", goals=[(2.0, 1.0)], goal_timeout_s=5.0))
    runner.start(h.ctx)
    runner.step(h.ctx)
    h.runtime.now = 6.0
    success, reason, _ = runner.step(h.ctx)  # type: ignore[misc]
    assert not success and "within 5 s" in reason
    assert h.goals[-1].type == "goal_cancel"


def tour_harness() -> TaskHarness:
    h = TaskHarness()
    h.ready()
    h.map.add_node(
        "map",
        "Object",
        None,
        None,
        {"segments": np.array([[0, 0, 10, 0], [10, 0, 10, 4], [10, 4, 0, 4], [0, 4, 0, 0]])},
    )
    nodes = np.array([[1.0, 1.0], [2.0, 2.0], [5.0, 2.0], [8.0, 2.0], [9.0, 0.2]])
    h.planner.add_node(
        "freespace_base",
        "FreeSpace",
        None,
        None,
        {"nodes": nodes, "edges": np.array([[0, 1], [1, 2], [2, 3]]), "clearance": 0.4},
    )
    return h


def test_a_tour_picks_far_clear_goals_of_the_main_component_until_the_distance_is_travelled() -> (
    None
):
    h = tour_harness()
    runner = TourRunner(TourTask(kind="tour", distance_m=5.0, min_goal_distance_m=3.0))
    runner.start(h.ctx)
    picked = set()
    for _ in range(6):
        runner.step(h.ctx)
        goal = h.goals[-1]
        picked.add((goal.data["x"], goal.data["y"]))
        h.answer("goal_reached")
    assert picked <= {(5.0, 2.0), (8.0, 2.0)}  # far enough, not the isolated node by the wall
    h.belief(4.0, 1.0)
    runner.step(h.ctx)
    h.belief(7.0, 1.0)
    success, _, details = runner.step(h.ctx)  # type: ignore[misc]
    assert success and details["distance_m"] == pytest.approx(6.0)
    assert h.goals[-1].type == "goal_cancel"


def test_a_tour_replaces_unreachable_goals_and_fails_after_too_many_in_a_row() -> None:
    h = tour_harness()
    runner = TourRunner(TourTask(kind="tour", distance_m=50.0, max_failures=3))
    runner.start(h.ctx)
    runner.step(h.ctx)
    result = None
    for _ in range(3):
        h.answer("goal_unreachable", reason="no path")
        result = runner.step(h.ctx)
    assert result is not None and not result[0] and "3 tour goals in a row failed" in result[1]


def test_a_tour_keeps_its_goals_away_from_a_box_the_tracker_saw_but_not_from_a_resting_person(
) -> None:
    h = tour_harness()
    tracker = h.bb.client("tracker", writes=["people/*"])
    runner = TourRunner(TourTask(kind="tour", distance_m=50.0, min_goal_distance_m=3.0))
    runner.start(h.ctx)
    box = {"id": 1, "x": 8.2, "y": 2.1, "moved": False, "static_s": 5.0, "width": 0.5}
    resting = {"id": 2, "x": 5.0, "y": 2.3, "moved": True, "static_s": 5.0, "width": 0.5}
    tracker.set("people/tracks", [box, resting])
    picked = set()
    for _ in range(8):
        runner.step(h.ctx)
        goal = h.goals[-1]
        picked.add((goal.data["x"], goal.data["y"]))
        h.answer("goal_reached")
    assert picked == {(5.0, 2.0)}  # (8, 2) stands by the box; the person walks on
    tracker.set("people/tracks", [])  # out of sight: the box is still remembered
    for _ in range(4):
        runner.step(h.ctx)
        assert (h.goals[-1].data["x"], h.goals[-1].data["y"]) == (5.0, 2.0)
        h.answer("goal_reached")


# --- whole scenarios ----------------------------------------------------------------------


def run(name: str, data_dir: Path, **options: Any) -> RunOutput:
    return asyncio.run(
        run_scenario(SCENARIOS / f"{name}.toml", RunOptions(data_dir=data_dir, **options))
    )


@pytest.fixture(scope="module")
def island_runs(
    tmp_path_factory: pytest.TempPathFactory,
) -> tuple[dict[str, Any], dict[str, Any], Path]:
    data_dir = tmp_path_factory.mktemp("roadmaps")
    first = run("prm_island", data_dir).report
    second = run("prm_island", data_dir).report
    return first, second, data_dir


def test_prm_island_first_run_bridges_the_island_with_rrt_and_ends_with_one_component(
    island_runs: tuple[dict[str, Any], dict[str, Any], Path],
) -> None:
    first, _, _ = island_runs
    assert first["success"], first["reason"]
    assert first["collisions"] == 0
    planner = first["planner"]
    assert planner["roadmap_origin"] == "built"
    assert planner["rrt_calls"] >= 1 and planner["graph_components"] == 1
    assert planner["nodes_added_by_rrt"] > 0


def test_prm_island_second_run_loads_the_stored_roadmap_and_needs_no_rrt(
    island_runs: tuple[dict[str, Any], dict[str, Any], Path],
) -> None:
    first, second, _ = island_runs
    assert second["success"], second["reason"]
    assert second["planner"]["roadmap_origin"] == "loaded"
    assert second["planner"]["rrt_calls"] == 0
    assert second["planner"]["graph_nodes"] >= first["planner"]["graph_nodes"]
    assert second["collisions"] == 0


def test_a_corrupt_roadmap_stops_the_run_with_a_clear_message_and_stays_in_place(
    island_runs: tuple[dict[str, Any], dict[str, Any], Path],
    tmp_path: Path,
) -> None:
    _, _, stored = island_runs
    scenario = load_scenario(SCENARIOS / "prm_island.toml")
    source = roadmap_path(stored, planning_collision(scenario).map_key)
    broken = roadmap_path(tmp_path, planning_collision(scenario).map_key)
    broken.write_bytes(source.read_bytes()[: len(source.read_bytes()) // 2])
    before = broken.read_bytes()
    report_file = tmp_path / "report.json"
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "robocog",
            "run",
            str(SCENARIOS / "prm_island.toml"),
            "--data-dir",
            str(tmp_path),
            "--quiet",
            "--report",
            str(report_file),
        ],
        check=False,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert result.returncode == 1
    err = result.stderr
    assert "refusing the stored roadmap" in err and str(broken) in err and "Traceback" not in err
    assert broken.read_bytes() == before
    report = json.loads(report_file.read_text())
    assert not report["success"] and "delete it" in report["reason"]
    assert report["planner"]["refused"]


@pytest.fixture(scope="module")
def person_crossing(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    return run("person_crossing", tmp_path_factory.mktemp("roadmaps")).report


def test_person_crossing_reaches_the_goal_without_touching_anyone(
    person_crossing: dict[str, Any],
) -> None:
    assert person_crossing["success"], person_crossing["reason"]
    assert person_crossing["collisions"] == 0


def test_person_crossing_deforms_or_breaks_the_band(person_crossing: dict[str, Any]) -> None:
    planner = person_crossing["planner"]
    assert planner["band_deformations"] + planner["band_blocked"] >= 1
    assert person_crossing["events"].get("band_deformed", 0) == planner["band_deformations"]


def test_the_band_keeps_its_rate_and_step_budget(person_crossing: dict[str, Any]) -> None:
    band = person_crossing["actors"]["band"]
    assert band["rate_hz"] >= 10.0 and band["restarts"] == 0


@pytest.fixture(scope="module")
def blocked_door(
    tmp_path_factory: pytest.TempPathFactory,
) -> tuple[dict[str, Any], list[Any], list[Any]]:
    folder = tmp_path_factory.mktemp("blocked_door")
    trace = folder / "trace.jsonl"
    output = run("blocked_door", folder / "roadmaps", trace_path=trace)
    lines = [json.loads(line) for line in trace.read_text().splitlines()]
    blocked = [e.data for e in output.blackboard.recent_events(500) if e.type == "path_blocked"]
    return output.report, lines, blocked


def test_blocked_door_posts_path_blocked_and_replans(
    blocked_door: tuple[dict[str, Any], list[Any], list[Any]],
) -> None:
    report, _, blocked = blocked_door
    planner = report["planner"]
    assert report["events"].get("path_blocked", 0) >= 1
    # the box never walks: the tracker keeps it static and the band reports an obstacle
    assert blocked and all(data["kind"] == "obstacle" for data in blocked)
    assert planner["replans"] >= 1
    assert planner["replan_latency_s_max"] is not None and planner["replan_latency_s_max"] <= 0.1


def test_blocked_door_reaches_the_goal_through_the_other_door(
    blocked_door: tuple[dict[str, Any], list[Any], list[Any]],
) -> None:
    report, trace, _ = blocked_door
    assert report["success"], report["reason"]
    assert report["collisions"] == 0
    truth = np.array([line["truth"][:2] for line in trace])
    crossing = truth[np.argmin(np.abs(truth[:, 0] - 5.0))]
    assert crossing[1] > 4.8  # through the north door; the south one is shut


def test_a_drive_only_scenario_runs_without_planner_or_band() -> None:
    scenario = load_scenario(SCENARIOS / "smoke.toml")
    output = asyncio.run(
        run_loaded(
            scenario.model_copy(update={"duration_s": 1.0}), SCENARIOS / "smoke.toml", RunOptions()
        )
    )
    assert "planner" not in output.report["actors"] and "planner" not in output.report


def test_a_short_tour_visits_random_goals_until_its_distance(tmp_path: Path) -> None:
    path = SCENARIOS / "blocked_door.toml"
    scenario = load_scenario(path)
    # 20 m: the first goal drawn may lie behind the shut door, a 12 m detour away
    tour = TourTask(kind="tour", distance_m=20.0, min_goal_distance_m=3.0)
    scenario = scenario.model_copy(update={"tasks": [tour], "duration_s": 120.0})
    report = asyncio.run(run_loaded(scenario, path, RunOptions(data_dir=tmp_path))).report
    assert report["success"], report["reason"]
    assert report["collisions"] == 0 and report["distance_m"] >= 19.0
    (outcome,) = report["tasks"]
    assert outcome["kind"] == "tour" and outcome["details"]["goals_reached"] >= 1
    assert report["events"]["goal_cancel"] == 1  # the last goal, when the distance was done


def test_the_apartment_tour_follows_its_route_then_tours_90_m_by_itself() -> None:
    scenario = load_scenario(SCENARIOS / "apartment_tour.toml")
    route, tour = scenario.tasks
    assert route.kind == "route"
    assert isinstance(tour, TourTask) and tour.distance_m >= 90.0
    assert scenario.expect.min_distance_m >= 180.0


def test_dock_command_turns_and_slides_onto_the_pose_then_says_there() -> None:
    from robocog.navigation.controller import dock_command

    command, there = dock_command(np.array([0.0, 0.0, 0.0]), np.array([0.1, 0.05, 0.5]))
    assert not there and command.vx > 0.0 and command.vy > 0.0 and command.wz > 0.0
    # in the robot frame: facing +y, a goal ahead in the world's +y is straight ahead
    command, _ = dock_command(np.array([0.0, 0.0, np.pi / 2]), np.array([0.0, 0.2, np.pi / 2]))
    assert command.vx > 0.1 and abs(command.vy) < 1e-9 and abs(command.wz) < 1e-9
    stop, there = dock_command(np.array([1.0, 1.0, 0.2]), np.array([1.01, 1.0, 0.21]))
    assert there and (stop.vx, stop.vy, stop.wz) == (0.0, 0.0, 0.0)


def test_a_goal_with_a_heading_ends_within_a_few_centimetres_and_degrees(tmp_path: Path) -> None:
    path = SCENARIOS / "blocked_door.toml"
    scenario = load_scenario(path)
    task = NavigateTask(kind="navigate", goals=[(3.0, 4.0, 2.5), (2.0, 3.0, -1.2)])
    scenario = scenario.model_copy(update={"tasks": [task], "duration_s": 60.0, "world": WorldSpec()})
    output = asyncio.run(run_loaded(scenario, path, RunOptions(data_dir=tmp_path)))
    report = output.report
    assert report["success"], report["reason"]
    truth = np.asarray(output.blackboard.get("truth/pose"))
    assert np.hypot(truth[0] - 2.0, truth[1] - 3.0) < 0.04
    assert abs(np.angle(np.exp(1j * (truth[2] + 1.2)))) < np.radians(3.0)

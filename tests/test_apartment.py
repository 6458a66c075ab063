"""Route following through the apartment: route progress, the controller actor, the route
task and scenario files, and one short whole run (the wrong-initial-belief start).

The 115 m tour itself is judged by its report (``python -m robocog run
scenarios/apartment_tour.toml --report r.json``), not here: it takes minutes.
"""

from __future__ import annotations

import asyncio
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from robocog.app import RunOptions, run_scenario
from actors.controller import ControllerActor, RouteRequest
from robocog.mapping.segment_grid import SegmentGrid
from actors.runtime import Actor, ActorContext, Runtime, SimClock
from blackboard import Blackboard
from robocog.geometry import point_segment_distance, segment_segment_distance
from robocog.innermodel import build_innermodel, load_robot_frames
from robocog.messages import PoseEstimate, Scan, Twist, frozen_array
from robocog.navigation.route import RouteProgress
from robocog.scenario import (
    RouteTask,
    Scenario,
    ScenarioError,
    bundled_scenarios_dir,
    load_scenario,
    parse_scenario,
)

TOUR = bundled_scenarios_dir() / "apartment_tour.toml"
OFFSET = bundled_scenarios_dir() / "apartment_offset.toml"
ROOM = [[0.0, 0.0, 8.0, 0.0], [8.0, 0.0, 8.0, 4.0], [8.0, 4.0, 0.0, 4.0], [0.0, 4.0, 0.0, 0.0]]


# -- route progress -------------------------------------------------------------------------


def test_a_route_driven_out_and_back_is_followed_out_first() -> None:
    progress = RouteProgress(np.array([[0.0, 0.0], [2.0, 0.0], [0.0, 0.0]]))
    progress.update(np.array([0.5, 0.0]))
    assert progress.s == pytest.approx(0.5)
    assert progress.remaining()[-1].tolist() == [2.0, 0.0]  # the window stops at the reversal
    assert not progress.reaches_end()


def test_progress_never_moves_back_and_a_loop_does_not_end_at_its_start() -> None:
    square = np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 2.0], [0.0, 2.0], [0.0, 0.0]])
    progress = RouteProgress(square)
    assert not progress.reaches_end()  # standing on the goal at the start is not arriving
    for x in np.linspace(0.0, 2.0, 21):
        progress.update(np.array([x, 0.0]))
    progress.update(np.array([0.0, 0.0]))  # a jump back to the start changes nothing
    assert progress.s == pytest.approx(2.0)


def test_passing_a_reversal_hands_out_the_next_leg() -> None:
    progress = RouteProgress(np.array([[0.0, 0.0], [2.0, 0.0], [0.0, 0.1], [0.0, 3.0]]))
    progress.update(np.array([1.0, 0.0]))
    progress.update(np.array([1.95, 0.0]))
    progress.pass_window_end()
    assert progress.remaining()[1].tolist() == [0.0, 0.1]


# -- the controller actor, on a blackboard without pybullet ---------------------------------


def corridor_scenario() -> Scenario:
    return parse_scenario(
        {
            "name": "corridor",
            "map": {"segments": ROOM},
            "robot": {"start": [1.0, 2.0, 0.0]},
            "tasks": [{"kind": "route", "waypoints": [[1.0, 2.0], [7.0, 2.0]]}],
        }
    )


class Scene(Actor):
    """Writes a fixed belief (confident localizer) and a scan with an optional obstacle."""

    name, priority, rate_hz = "scene", 0, 10.0
    writes = ("belief/*", "laser/scan", "task/route", "band/*")

    def __init__(self, pose: tuple[float, float, float], obstacle_m: float | None = None,
                 band: np.ndarray | None = None, band_at: float = 0.0) -> None:
        self.pose = np.asarray(pose, dtype=float)
        self.obstacle_m, self.band, self.band_at = obstacle_m, band, band_at

    def setup(self, ctx: ActorContext) -> None:
        route = RouteRequest(1, frozen_array([[1.0, 2.0], [7.0, 2.0]]), 0.5)
        ctx.bb.set("task/route", route)

    def step(self, ctx: ActorContext) -> None:
        angles = np.radians(np.arange(-135.0, 135.01, 0.5))
        ranges = np.full_like(angles, np.inf)
        if self.obstacle_m is not None:  # a person-sized thing straight ahead of the laser
            ranges[np.abs(angles) < 0.1] = self.obstacle_m
        values: dict[str, Any] = {
            "belief/pose": PoseEstimate(
                ctx.now, frozen_array(self.pose), frozen_array(np.eye(3) * 1e-6)
            ),
            "belief/status": {"state": "tracking", "confident": True},
            "laser/scan": Scan(ctx.now, frozen_array(ranges), frozen_array(angles)),
        }
        if self.band is not None and ctx.now >= self.band_at:
            values["band/nodes"] = frozen_array(self.band)
            self.band = None
        ctx.bb.update(values)


class Tap(Actor):
    name, priority, rate_hz = "tap", 95, 10.0
    reads = ("cmd/base", "controller/*")

    def __init__(self) -> None:
        self.rows: list[tuple[float, Twist, str, dict[str, Any]]] = []

    def step(self, ctx: ActorContext) -> None:
        self.rows.append(
            (ctx.now, ctx.bb.get("cmd/base", Twist()), ctx.bb.get("controller/state", ""),
             ctx.bb.get("controller/status", {}))
        )


async def run_controller(scene: Scene, seconds: float) -> Tap:
    scenario = corridor_scenario()
    bb = Blackboard()
    build_innermodel(bb, scenario.knowledge(), load_robot_frames(bundled_scenarios_dir() / "robots/ursus.urdf"))
    tap = Tap()
    runtime = Runtime(bb, [scene, ControllerActor(scenario.knowledge()), tap], SimClock(240.0))
    await runtime.run(seconds)
    return tap


async def test_the_controller_follows_the_route_at_speed_when_the_way_is_clear() -> None:
    tap = await run_controller(Scene((2.0, 2.0, 0.0)), 2.0)
    assert tap.rows[-1][2] == "following" and tap.rows[-1][1].vx == pytest.approx(0.5)


async def test_the_controller_stops_for_something_close_ahead_in_the_laser() -> None:
    tap = await run_controller(Scene((2.0, 2.0, 0.0), obstacle_m=0.45), 1.5)
    assert tap.rows[-1][1].vx == 0.0 and tap.rows[-1][2] in ("blocked", "backing_off")


async def test_a_robot_blocked_for_long_backs_off_then_waits() -> None:
    tap = await run_controller(Scene((2.0, 2.0, 0.0), obstacle_m=0.45), 6.0)
    modes = [row[2] for row in tap.rows]
    assert "backing_off" in modes
    assert min(row[1].vx for row in tap.rows) < 0.0


async def test_the_controller_prefers_a_fresh_band_over_the_route() -> None:
    band = np.array([[2.0, 2.0], [3.0, 3.0], [4.0, 3.0]])  # bends left
    tap = await run_controller(Scene((2.0, 2.0, 0.0), band=band, band_at=1.0), 1.6)
    before = [row for row in tap.rows if row[0] < 1.0]
    after = [row for row in tap.rows if row[0] >= 1.2]
    assert before[-1][3]["source"] == "route" and abs(before[-1][1].wz) < 0.05
    assert after[-1][3]["source"] == "band" and after[-1][1].wz > 0.2


async def test_a_stale_band_gives_the_route_back() -> None:
    band = np.array([[2.0, 2.0], [3.0, 3.0], [4.0, 3.0]])
    tap = await run_controller(Scene((2.0, 2.0, 0.0), band=band, band_at=0.5), 3.0)
    assert tap.rows[-1][3]["source"] == "route"


# -- scenario files -------------------------------------------------------------------------


ROUTE_SCENARIO = """
name = "r"
[map]
segments = [[0.0, 0.0, 4.0, 0.0], [4.0, 0.0, 4.0, 4.0], [4.0, 4.0, 0.0, 4.0], [0.0, 4.0, 0.0, 0.0]]
[robot]
start = [1.0, 1.0, 0.0]
[[tasks]]
kind = "route"
waypoints = [[1.0, 1.0], [3.0, 1.0]]
"""


def refusal(tmp_path: Path, text: str) -> str:
    path = tmp_path / "scenario.toml"
    path.write_text(text)
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    return str(info.value)


def test_a_route_task_loads(tmp_path: Path) -> None:
    path = tmp_path / "scenario.toml"
    path.write_text(ROUTE_SCENARIO)
    task = load_scenario(path).tasks[0]
    assert isinstance(task, RouteTask) and task.length_m() == pytest.approx(2.0)


def test_a_route_of_one_waypoint_is_refused(tmp_path: Path) -> None:
    message = refusal(tmp_path, ROUTE_SCENARIO.replace(", [3.0, 1.0]]", "]"))
    assert "tasks[0].waypoints" in message


def test_a_repeated_waypoint_is_refused(tmp_path: Path) -> None:
    message = refusal(tmp_path, ROUTE_SCENARIO.replace("[3.0, 1.0]]", "[1.0, 1.0]]"))
    assert "tasks[0].waypoints" in message and "repeats" in message


def test_a_route_faster_than_the_robot_is_refused(tmp_path: Path) -> None:
    message = refusal(tmp_path, ROUTE_SCENARIO + "speed = 2.0\n")
    assert "tasks[0].speed" in message and "max_speed" in message


def test_an_unknown_route_key_is_named(tmp_path: Path) -> None:
    message = refusal(tmp_path, ROUTE_SCENARIO + "sped = 0.3\n")
    assert "tasks[0].sped: unknown key" in message


def test_the_apartment_tour_is_the_issue_s_apartment() -> None:
    scenario = load_scenario(TOUR)
    segments = scenario.map.array()
    corners = segments.reshape(-1, 2)
    area = np.ptp(corners[:, 0]) * np.ptp(corners[:, 1])
    assert 60.0 <= area <= 80.0
    assert len(scenario.world.boxes) >= 3 and len(scenario.world.people) >= 2
    assert len(scenario.world.tags) >= 8
    route = scenario.tasks[0]
    assert isinstance(route, RouteTask) and route.length_m() >= 90.0
    legs = np.hstack([np.asarray(route.waypoints)[:-1], np.asarray(route.waypoints)[1:]])
    for person in scenario.world.people:  # everybody walks across the robot's way
        walk = np.array([[*person.path[0], *person.path[-1]]])
        assert segment_segment_distance(walk, legs).min() == 0.0
    # the route keeps the robot clear of the walls and furniture it passes
    samples = np.vstack([np.linspace(leg[:2], leg[2:], 20) for leg in legs])
    clearance = point_segment_distance(samples, segments).min() - 0.5 * scenario.map.wall_thickness
    assert clearance > scenario.robot.radius + 0.08
    expect = scenario.expect
    assert (expect.localization_mean_m, expect.localization_max_m) == (0.04, 0.15)
    assert expect.localization_mean_yaw_rad == 0.02 and expect.min_distance_m >= 90.0


def test_the_apartment_doors_are_about_0_9_m() -> None:
    segments = load_scenario(TOUR).map.array()[:10]  # the walls, before the furniture
    interior = segments[4:]
    gaps = []
    for i, a in enumerate(interior):
        for b in interior[i + 1 :]:
            same_line = np.allclose(a[[0, 2]], b[[0, 2]]) or np.allclose(a[[1, 3]], b[[1, 3]])
            gap = np.hypot(*(b[:2] - a[2:]))
            if same_line and 0.0 < gap < 2.0:
                gaps.append(gap)
    assert len(gaps) == 4 and np.allclose(gaps, 0.9)


def test_the_offset_scenario_is_the_tour_apartment_with_a_wrong_belief() -> None:
    tour, offset = load_scenario(TOUR), load_scenario(OFFSET)
    assert offset.map == tour.map and offset.world == tour.world
    start, belief = np.asarray(offset.robot.start), np.asarray(offset.knowledge().robot.belief)
    assert np.hypot(*(belief[:2] - start[:2])) == pytest.approx(0.5)
    assert belief[2] - start[2] == pytest.approx(0.3)
    assert offset.expect.max_convergence_s == 10.0


# -- one whole run: the wrong initial belief ------------------------------------------------


class Watch(Actor):
    """Records the command and the localizer's confidence (reads no ground truth)."""

    name, priority, rate_hz = "watch", 95, 10.0
    reads = ("belief/status", "cmd/base")

    def __init__(self) -> None:
        self.rows: list[tuple[float, bool, Twist]] = []

    def step(self, ctx: ActorContext) -> None:
        status = ctx.bb.get("belief/status", None) or {}
        self.rows.append((ctx.now, bool(status.get("confident")), ctx.bb.get("cmd/base", Twist())))


@pytest.fixture(scope="module")
def offset_run() -> tuple[Any, Watch]:
    watch = Watch()
    output = asyncio.run(run_scenario(OFFSET, RunOptions(extra_actors=[watch])))
    return output, watch


def test_from_a_wrong_belief_the_robot_converges_within_ten_seconds_and_drives(offset_run) -> None:
    report = offset_run[0].report
    assert report["success"], report["reason"]
    assert report["collisions"] == 0
    assert report["localization"]["converged_s"] <= 10.0
    assert report["tasks"][0]["success"] and report["distance_m"] > 7.0


def test_the_robot_does_not_move_before_the_localizer_is_confident(offset_run) -> None:
    rows = offset_run[1].rows
    first_confident = next(index for index, row in enumerate(rows) if row[1])
    assert all(row[2] == Twist() for row in rows[:first_confident])


def test_the_apartment_run_reads_truth_only_in_the_evaluator(offset_run) -> None:
    bb = offset_run[0].blackboard
    assert bb.readers_of("truth/") <= {"evaluator"}


def test_the_report_has_the_localizer_and_apriltag_blocks(offset_run) -> None:
    report = offset_run[0].report
    assert report["localizer"]["particles"] <= 30 and report["localizer"]["updates"] > 100
    apriltag = report["apriltag"]
    assert apriltag["images"] > 10 and apriltag["unaligned"] == 0
    assert apriltag["samples"] == apriltag["estimates"] > 0
    assert apriltag["apriltag_vs_truth"]["mean_m"] < 0.03
    assert apriltag["belief_vs_apriltag"]["mean_m"] < 0.03


async def test_a_blocked_robot_does_not_back_off_into_a_wall_the_laser_cannot_see() -> None:
    # The laser is blind behind the base; the map's wall 0.1 m behind the disc is known, so
    # backing off straight back must not start (it needs 0.12 m of room to the map's walls
    # behind): the base steps out sideways instead, never toward the wall.
    tap = await run_controller(Scene((0.42, 2.0, 0.0), obstacle_m=0.45), 6.0)
    modes = [row[2] for row in tap.rows]
    assert "blocked" in modes
    assert min(row[1].vx for row in tap.rows) >= -1e-9
    stepping = [row[1] for row in tap.rows if row[2] == "backing_off"]
    assert stepping and all(abs(twist.vy) > 0.1 for twist in stepping)


class TurnedScene(Scene):
    """Faces -x for the first second, seeing a box ``box_m`` ahead of the laser; then faces
    +x (the box now behind, where the laser is blind), blocked by something ahead."""

    def __init__(self, box_m: float) -> None:
        super().__init__((2.0, 2.0, np.pi), obstacle_m=box_m)
        self.box_m = box_m

    def step(self, ctx: ActorContext) -> None:
        if ctx.now >= 1.0:
            self.pose, self.obstacle_m = np.array([2.0, 2.0, 0.0]), 0.45
        super().step(ctx)


async def test_a_blocked_robot_does_not_back_into_a_box_it_saw_before_turning() -> None:
    # Seen at 0.15 m from the laser while facing -x, the box's face is 0.37 m behind the
    # base's centre once the base faces +x: straight back would touch it (base radius 0.28).
    tap = await run_controller(TurnedScene(0.15), 6.0)
    box = np.array([2.0 - 0.22 - 0.15, 2.0])
    stepping = [row[1] for row in tap.rows if row[0] >= 1.0 and row[2] == "backing_off"]
    assert stepping
    for twist in stepping:  # the closest approach to the box along the commanded step
        way = np.array([twist.vx, twist.vy]) / np.hypot(twist.vx, twist.vy)
        to_box = box - np.array([2.0, 2.0])
        along = min(max(float(to_box @ way), 0.0), 0.3)
        assert np.hypot(*(to_box - along * way)) >= 0.3


async def test_a_blocked_robot_with_room_to_the_wall_behind_backs_off() -> None:
    # 0.25 m of free travel to the wall behind: enough to start backing off (0.12 m)
    tap = await run_controller(Scene((0.60, 2.0, 0.0), obstacle_m=0.45), 6.0)
    assert "backing_off" in [row[2] for row in tap.rows]


def test_a_step_aside_slows_and_stops_for_a_wall_in_the_laser() -> None:
    # giving way once kept stepping at 0.6 m/s until the crossing policy's room ran out, and
    # the base touched a wall: the laser's stop applies to the step as to the path
    controller = ControllerActor(corridor_scenario().knowledge())
    pose = np.array([2.0, 2.0, 0.0])
    wall_left = lambda y: np.column_stack([np.linspace(-1.0, 1.0, 101), np.full(101, y)])  # noqa: E731
    controller._points_base = wall_left(1.5)
    free = controller._escape_twist(pose, np.array([0.0, 0.6]))
    assert free.vy == pytest.approx(0.6)
    controller._points_base = wall_left(0.6)
    slow = controller._escape_twist(pose, np.array([0.0, 0.6]))
    assert 0.0 < slow.vy < 0.3
    controller._points_base = wall_left(0.4)
    assert controller._escape_twist(pose, np.array([0.0, 0.6])).vy == 0.0
    # away from the wall the step is not held back by it
    assert controller._escape_twist(pose, np.array([0.0, -0.6])).vy == pytest.approx(-0.6)


def test_a_box_face_beside_the_base_slows_the_drive_along_it_but_does_not_stop_it() -> None:
    # wedged beside an unmodeled box (its face 3 cm outside the disc), the wider berth for
    # unmodeled returns stopped every drive along the face: the base stood there for minutes
    knowledge = corridor_scenario().knowledge()
    controller = ControllerActor(knowledge)
    controller._faces = knowledge.map.faces()  # what setup takes from the blackboard
    controller._face_index = SegmentGrid(controller._faces, cell_m=1.0)
    pose = np.array([2.0, 2.0, 0.0])
    face = np.column_stack([np.linspace(-0.3, 0.8, 56), np.full(56, controller.radius + 0.03)])
    clearance, scale, _, _ = controller._safety(face, pose, 0.0)
    assert 0.3 <= scale < 1.0 and clearance > 1.0
    # the same box across the way ahead still stops the base before the wider berth
    across = np.column_stack([np.full(21, 0.5), np.linspace(-0.2, 0.2, 21)])
    clearance, scale, _, _ = controller._safety(across, pose, 0.0)
    assert scale == 0.0 and clearance < 0.25

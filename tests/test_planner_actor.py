"""The planner actor on a bare blackboard: roadmap store, goals, replanning, learning."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from actors.planner import DETOUR_SPEED_M_S, FREESPACE_NODE, PlannerActor, planning_collision
from actors.runtime import ActorContext
from blackboard import Blackboard, Event, NodeType
from robocog.navigation.freespace import gap_points, load_graph, save_graph
from robocog.messages import PoseEstimate, frozen_array
from robocog.navigation.roadmap_store import RoadmapStore, default_data_dir, roadmap_path
from robocog.scenario import Scenario, parse_scenario

# Two rooms joined by a door (x = 4, y 1.0 .. 2.2) and a closet sealed on all sides.
SEGMENTS = [
    [0.0, 0.0, 8.0, 0.0],
    [8.0, 0.0, 8.0, 4.0],
    [8.0, 4.0, 0.0, 4.0],
    [0.0, 4.0, 0.0, 0.0],
    [4.0, 0.0, 4.0, 1.0],
    [4.0, 2.2, 4.0, 4.0],
    [6.0, 2.6, 7.6, 2.6],
    [7.6, 2.6, 7.6, 3.9],
    [7.6, 3.9, 6.0, 3.9],
    [6.0, 3.9, 6.0, 2.6],
]


def two_rooms(**planner: Any) -> Scenario:
    return parse_scenario(
        {
            "name": "two_rooms",
            "map": {"segments": SEGMENTS},
            "robot": {"start": [1.0, 1.0, 0.0]},
            "planner": {"prm_nodes": 300, "rrt_max_iterations": 800, **planner},
            "tasks": [{"kind": "navigate", "goals": [[7.0, 1.5]]}],
        }
    )


class FakeRuntime:
    """What ActorContext needs of a runtime: sim time and stop requests."""

    def __init__(self) -> None:
        self.now = 0.0
        self.stops: list[tuple[bool, str]] = []

    def pull(self, success: bool, reason: str, source: str = "") -> None:
        self.stops.append((success, reason))


class Harness:
    """A blackboard, a fake clock, the planner actor and a stand-in localizer."""

    def __init__(self, data_dir: Path, scenario: Scenario | None = None) -> None:
        self.bb = Blackboard()
        self.runtime = FakeRuntime()
        self.scenario = scenario or two_rooms()
        self.actor = PlannerActor(self.scenario.knowledge(), data_dir)
        client = self.bb.client("planner", writes=self.actor.writes)
        runtime: Any = self.runtime  # stands in for the clock view and the stop switch
        self.ctx = ActorContext(self.actor.name, client, np.random.default_rng(1), runtime, runtime)
        self.localizer = self.bb.client("localizer", writes=["belief/*"])
        self.web = self.bb.client("web")
        self.events: list[Event] = []
        self.bb.subscribe(None, self.events.append)

    def at(self, t: float) -> Harness:
        self.runtime.now = t
        self.bb.set_time(t)
        return self

    def belief(self, x: float, y: float) -> None:
        self.localizer.set(
            "belief/pose",
            PoseEstimate(
                self.runtime.now, frozen_array([x, y, 0.0]), frozen_array(np.eye(3) * 1e-4)
            ),
        )

    def step(self) -> None:
        self.actor.step(self.ctx)

    def of(self, kind: str) -> list[Event]:
        return [event for event in self.events if event.type == kind]


@pytest.fixture
def harness(tmp_path: Path) -> Harness:
    h = Harness(tmp_path)
    h.actor.setup(h.ctx)
    h.belief(1.0, 1.0)
    return h


def test_the_default_data_dir_follows_xdg_data_home(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("XDG_DATA_HOME", "/somewhere/data")
    assert default_data_dir() == Path("/somewhere/data/robocog")
    monkeypatch.delenv("XDG_DATA_HOME")
    assert default_data_dir() == Path.home() / ".local" / "share" / "robocog"


def test_the_first_setup_builds_saves_and_publishes_the_roadmap(
    harness: Harness, tmp_path: Path
) -> None:
    key = planning_collision(harness.scenario).map_key
    assert roadmap_path(tmp_path, key).is_file()
    node = harness.bb.node(FREESPACE_NODE)
    assert node.type == NodeType.FREESPACE and node.parent == "world"
    nodes, edges = node.attributes["nodes"], node.attributes["edges"]
    # the 300 samples and the map's door nodes
    doors = len(gap_points(planning_collision(harness.scenario)))
    assert nodes.shape == (300 + doors, 2) and edges.shape[1] == 2 and edges.dtype.kind == "i"
    assert edges.max() < len(nodes)
    assert harness.bb.get("planner/status")["state"] == "ready"
    assert harness.actor.roadmap_origin == "built"


def test_a_second_start_loads_the_stored_roadmap(harness: Harness, tmp_path: Path) -> None:
    again = Harness(tmp_path)
    again.actor.setup(again.ctx)
    assert again.actor.roadmap_origin == "loaded"
    assert again.actor.planner is not None and harness.actor.planner is not None
    assert (
        again.actor.planner.graph.number_of_nodes() == harness.actor.planner.graph.number_of_nodes()
    )


def test_two_maps_keep_two_roadmap_files(harness: Harness, tmp_path: Path) -> None:
    other = two_rooms(margin_m=0.1)  # another clearance is another free space
    Harness(tmp_path, other).actor.setup(Harness(tmp_path, other).ctx)
    assert len(list(tmp_path.glob("roadmap-*.graphml"))) == 2


def test_a_corrupt_roadmap_is_refused_left_in_place_and_stops_the_run(tmp_path: Path) -> None:
    h = Harness(tmp_path)
    path = roadmap_path(tmp_path, planning_collision(h.scenario).map_key)
    path.write_text("<graphml><graph>", encoding="utf-8")
    h.actor.setup(h.ctx)
    assert h.runtime.stops and h.runtime.stops[0][0] is False
    message = h.runtime.stops[0][1]
    assert str(path) in message and "delete it" in message and "--data-dir" in message
    assert path.read_text(encoding="utf-8") == "<graphml><graph>"
    assert h.bb.get("planner/status")["state"] == "refused"
    assert not h.bb.has(f"node/{FREESPACE_NODE}")
    h.actor.step(h.ctx)
    h.actor.teardown(h.ctx)
    assert path.read_text(encoding="utf-8") == "<graphml><graph>"


def test_a_roadmap_of_another_map_is_refused_and_left_in_place(tmp_path: Path) -> None:
    other = two_rooms(margin_m=0.1)
    other_store = RoadmapStore(planning_collision(other), tmp_path)
    other_store.load_or_build(50, np.random.default_rng(0))
    h = Harness(tmp_path)
    mine = roadmap_path(tmp_path, planning_collision(h.scenario).map_key)
    other_store.path.rename(mine)  # e.g. copied over by hand
    before = mine.read_bytes()
    h.actor.setup(h.ctx)
    assert h.runtime.stops and "map_key" in h.runtime.stops[0][1]
    assert mine.read_bytes() == before


def test_a_deleted_roadmap_is_rebuilt_with_a_message(tmp_path: Path) -> None:
    store = RoadmapStore(planning_collision(two_rooms()), tmp_path)
    first = store.load_or_build(100, np.random.default_rng(0))
    store.path.unlink()
    second = store.load_or_build(100, np.random.default_rng(0))
    assert first.origin == second.origin == "built"
    assert "no stored roadmap" in second.message and store.path.is_file()


def test_a_goal_outside_the_map_is_refused_with_a_reason(harness: Harness) -> None:
    goal = harness.web.post("goal", {"x": 12.0, "y": 1.0})
    harness.step()
    (refused,) = harness.of("goal_refused")
    assert refused.data["goal_id"] == goal.id and refused.parent_id == goal.id
    assert "outside the map" in refused.data["reason"]
    assert not harness.bb.has("path/points") or len(harness.bb.get("path/points")) == 0


def test_a_goal_inside_an_obstacle_is_refused_with_a_reason(harness: Harness) -> None:
    harness.web.post("goal", {"x": 4.0, "y": 3.0})  # on the wall between the rooms
    harness.web.post("goal", {"x": "here"})
    harness.step()
    reasons = [event.data["reason"] for event in harness.of("goal_refused")]
    assert "from a map obstacle" in reasons[0]
    assert "needs numbers" in reasons[1]


def test_a_goal_is_planned_from_the_belief_and_written_as_the_path(harness: Harness) -> None:
    goal = harness.web.post("goal", {"x": 7.0, "y": 1.5})
    harness.step()
    path = harness.bb.get("path/points")
    assert (
        path.shape[1] == 2
        and np.allclose(path[0], [1.0, 1.0])
        and np.allclose(path[-1], [7.0, 1.5])
    )
    collision = planning_collision(harness.scenario)
    assert collision.edges_free(path[:-1], path[1:], collision.robot_radius).all()
    (planned,) = harness.of("path_planned")
    assert planned.data["goal_id"] == goal.id and planned.data["path_id"] == harness.bb.get(
        "path/id"
    )
    assert np.allclose(harness.bb.get("path/goal"), [7.0, 1.5])


def test_path_blocked_penalises_the_edges_and_replans_in_the_same_instant(harness: Harness) -> None:
    harness.web.post("goal", {"x": 5.5, "y": 3.3})
    harness.step()
    first = harness.bb.get("path/points")
    harness.at(2.0).belief(2.0, 1.6)
    band = harness.bb.client("band", writes=["band/*"])
    door = np.column_stack([np.full(9, 3.8), np.linspace(1.1, 2.1, 9)])
    blocked = band.post(
        "path_blocked", {"points": door.tolist(), "path_id": harness.bb.get("path/id")}
    )
    harness.step()
    replanned = harness.of("path_planned")[-1]
    assert replanned.data["replan"] and replanned.parent_id == blocked.id
    assert replanned.stamp - blocked.stamp <= 0.1
    assert np.allclose(harness.bb.get("path/points")[0], [2.0, 1.6])
    assert harness.actor.counters.replans == 1
    assert harness.actor.stats()["replan_latency_s_max"] == 0.0
    assert len(first) >= 2


def test_a_path_blocked_about_an_old_path_is_ignored(harness: Harness) -> None:
    harness.web.post("goal", {"x": 7.0, "y": 1.5})
    harness.step()
    harness.bb.client("band", writes=["band/*"]).post(
        "path_blocked", {"points": [[3.0, 1.5]], "path_id": 999}
    )
    harness.step()
    assert harness.actor.counters.replans == 0


def test_an_unmapped_obstacle_staying_on_the_goal_makes_it_unreachable(harness: Harness) -> None:
    harness.web.post("goal", {"x": 7.0, "y": 1.5})
    harness.step()
    band = harness.bb.client("band", writes=["band/*"])
    for t in (1.0, 5.0, 9.5):
        harness.at(t)
        band.post("path_blocked", {"points": [[7.1, 1.5]], "path_id": harness.bb.get("path/id")})
        harness.step()
        if t < 9.5:
            assert not harness.of("goal_unreachable")  # a person may be passing
    (unreachable,) = harness.of("goal_unreachable")
    assert "sat on the goal for 8.5 s" in unreachable.data["reason"]


def test_a_goal_in_a_sealed_room_is_unreachable(harness: Harness) -> None:
    harness.web.post("goal", {"x": 6.8, "y": 3.25})
    harness.step()
    (unreachable,) = harness.of("goal_unreachable")
    assert "no path" in unreachable.data["reason"]
    assert harness.actor.planner is not None and harness.actor.planner.stats.rrt_calls >= 1


def test_the_goal_is_reached_on_the_belief_and_the_drive_is_learned(harness: Harness) -> None:
    planner = harness.actor.planner
    assert planner is not None
    edges_before = planner.graph.number_of_edges()
    goal = harness.web.post("goal", {"x": 3.0, "y": 3.2})
    harness.step()
    driven = np.vstack(
        [np.linspace([1.0, 1.0], [1.0, 3.2], 25), np.linspace([1.0, 3.2], [3.0, 3.2], 25)]
    )
    for t, point in enumerate(driven):
        harness.at(0.1 * t).belief(*point)
        harness.step()
    (reached,) = harness.of("goal_reached")
    assert reached.data["goal_id"] == goal.id
    assert len(harness.bb.get("path/points")) == 0 and harness.bb.get("path/goal") is None
    assert planner.graph.number_of_edges() > edges_before
    stored = load_graph(harness.actor.store.path, harness.actor.store.key)
    assert stored.number_of_edges() == planner.graph.number_of_edges()
    attrs = harness.bb.node(FREESPACE_NODE).attributes
    assert len(attrs["edges"]) == stored.number_of_edges()


def test_a_new_goal_replaces_the_current_one(harness: Harness) -> None:
    first = harness.web.post("goal", {"x": 7.0, "y": 1.5})
    harness.step()
    harness.web.post("goal", {"x": 2.0, "y": 3.0})
    harness.step()
    (aborted,) = harness.of("goal_aborted")
    assert aborted.data["goal_id"] == first.id
    assert np.allclose(harness.bb.get("path/points")[-1], [2.0, 3.0])


def test_teardown_saves_what_was_driven(harness: Harness) -> None:
    for t, x in enumerate(np.linspace(1.0, 3.0, 30)):
        harness.at(0.1 * t).belief(x, 3.0)
        harness.step()
    nodes_before = load_graph(harness.actor.store.path, harness.actor.store.key).number_of_nodes()
    harness.actor.teardown(harness.ctx)
    stored = load_graph(harness.actor.store.path, harness.actor.store.key)
    assert stored.number_of_nodes() >= nodes_before
    assert harness.actor.planner is not None
    assert stored.number_of_nodes() == harness.actor.planner.graph.number_of_nodes()


def test_save_graph_keeps_the_file_readable_by_others(tmp_path: Path) -> None:
    store = RoadmapStore(planning_collision(two_rooms()), tmp_path)
    loaded = store.load_or_build(20, np.random.default_rng(0))
    save_graph(loaded.graph, store.path, store.key)
    assert store.path.stat().st_mode & 0o044 == 0o044


def test_a_long_detour_around_a_person_is_declined_for_a_while(tmp_path: Path) -> None:
    """A person in the near door: the way round through the far door is 8 m longer, more
    than person_block_s (6 s) of driving, so the robot keeps its path and waits; while it
    has not moved on, it waits as long as the detour would take to drive (its extra length
    at DETOUR_SPEED_M_S), looking again every person_block_s; then, or for a box at once,
    it takes the detour."""
    segments = [[0.0, 0.0, 8.0, 0.0], [8.0, 0.0, 8.0, 8.0], [8.0, 8.0, 0.0, 8.0],
                [0.0, 8.0, 0.0, 0.0], [4.0, 0.0, 4.0, 1.0], [4.0, 2.2, 4.0, 6.6],
                [4.0, 7.8, 4.0, 8.0]]
    scenario = parse_scenario({
        "name": "two_doors", "map": {"segments": segments},
        "robot": {"start": [2.0, 1.6, 0.0]},
        "planner": {"prm_nodes": 400, "rrt_max_iterations": 800},
        "tasks": [{"kind": "navigate", "goals": [[6.0, 1.6]]}],
    })
    h = Harness(tmp_path, scenario)
    h.actor.setup(h.ctx)
    h.belief(2.0, 1.6)
    h.web.post("goal", {"x": 6.0, "y": 1.6})
    h.step()
    band = h.bb.client("band", writes=["band/*"])
    door = np.column_stack([np.full(9, 4.0), np.linspace(1.1, 2.1, 9)]).tolist()

    def blocked(t: float, kind: str) -> None:
        h.at(t).belief(2.5, 1.6)
        band.post("path_blocked", {"points": door, "path_id": h.bb.get("path/id"), "kind": kind})
        h.step()

    blocked(1.0, "person")
    assert len(h.of("path_planned")) == 1 and h.actor.counters.person_waits == 1
    assert h.bb.get("path/points")[-1].tolist() == [6.0, 1.6]
    h.at(7.5).step()  # person_block_s later the robot has not moved on: waits on
    assert len(h.of("path_planned")) == 1
    straight = h.of("path_planned")[0].data["length_m"]
    t = 7.5
    while len(h.of("path_planned")) == 1 and t < 60.0:
        t += 0.5
        h.at(t).step()
    planned = h.of("path_planned")
    assert len(planned) == 2 and planned[-1].data["replan"] and planned[-1].data["length_m"] > 10.0
    budget = (planned[-1].data["length_m"] - straight) / DETOUR_SPEED_M_S  # roughly the extra
    assert budget - 1.0 <= t - 1.0 <= budget + 6.5  # waited about as long as the detour takes
    blocked(t + 1.5, "person")  # no second wait for the same goal
    assert h.actor.counters.person_waits == 1
    # a new goal; the person lets the robot pass within person_block_s: no detour
    h.at(70.0).belief(2.0, 1.6)
    h.web.post("goal", {"x": 6.0, "y": 1.6})
    h.step()
    count = len(h.of("path_planned"))
    blocked(71.0, "person")
    assert h.actor.counters.person_waits == 2 and len(h.of("path_planned")) == count
    h.at(77.5).belief(4.5, 1.6)
    h.step()
    assert h.of("path_planned")[-1].data["length_m"] < 6.0
    h.web.post("goal", {"x": 6.0, "y": 1.6})
    h.at(80.0).step()
    blocked(81.0, "obstacle")  # a box stays: no waiting
    assert h.of("path_planned")[-1].data["replan"]

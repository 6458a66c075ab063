"""Base free space: collision checks, PRM, GraphML persistence, learning, RRT-Connect, planner."""

from __future__ import annotations

import math
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import networkx as nx
import numpy as np
import pytest

from robocog.navigation.freespace import (
    MapCollision,
    RoadmapCorrupt,
    RoadmapError,
    RoadmapMismatch,
    RoadmapMissing,
    build_prm,
    count_components,
    gap_points,
    load_graph,
    map_key,
    save_graph,
)
from robocog.navigation.shortcut import shortcut_path
from robocog.navigation.learning import learn_path
from robocog.geometry import box_segments, segment_segment_distance
from robocog.navigation.planner import (
    GoalOccupied,
    GoalOutsideMap,
    GraphPlanner,
    NoPathFound,
    PlanningError,
    StartOccupied,
)
from robocog.navigation.rrt import RRTBudget, rrt_connect

RADIUS = 0.3
MARGIN = 0.05


def room(width: float, height: float) -> list[list[float]]:
    return [
        [0.0, 0.0, width, 0.0],
        [width, 0.0, width, height],
        [width, height, 0.0, height],
        [0.0, height, 0.0, 0.0],
    ]


def two_rooms(door: float = 0.74) -> MapCollision:
    """Rooms [0, 4] x [0, 3] and [4, 8] x [0, 3] joined by a door centred at y = 1.5."""
    low, high = 1.5 - door / 2, 1.5 + door / 2
    segments = room(8.0, 3.0) + [[4.0, 0.0, 4.0, low], [4.0, high, 4.0, 3.0]]
    return MapCollision(np.array(segments), RADIUS, MARGIN)


def wall_room() -> MapCollision:
    """Room 8 x 4 with an inner wall from (4, 0) to (4, 2.5): go over its end."""
    return MapCollision(np.array(room(8.0, 4.0) + [[4.0, 0.0, 4.0, 2.5]]), RADIUS, MARGIN)


def pillar_room() -> MapCollision:
    """Room 8 x 5 with a 2 x 3 pillar in the middle: 1 m corridors below and above it."""
    pillar = box_segments(np.array([4.0, 2.5]), np.array([2.0, 3.0]), 0.0).tolist()
    segments = room(8.0, 5.0) + pillar
    return MapCollision(np.array(segments), RADIUS, MARGIN)


def path_is_free(collision: MapCollision, path: np.ndarray) -> bool:
    return bool(collision.edges_free(path[:-1], path[1:]).all())


def polyline_length(path: np.ndarray) -> float:
    return float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum())


def roadmap_file(tmp_path: Path, collision: MapCollision) -> tuple[Path, nx.Graph]:
    graph = build_prm(collision, 80, np.random.default_rng(0), k_neighbors=6)
    target = tmp_path / "roadmap.graphml"
    save_graph(graph, target, collision.map_key)
    return target, graph


# --- collision ----------------------------------------------------------------------------------


def test_point_two_decimetres_from_a_wall_is_not_free_for_a_03_m_robot() -> None:
    collision = MapCollision(np.array(room(4.0, 4.0)), robot_radius=0.3, margin=0.0)
    assert not collision.points_free(np.array([[0.2, 2.0]]))[0]
    assert collision.points_free(np.array([[0.31, 2.0]]))[0]


def test_point_outside_the_map_bounds_is_not_free() -> None:
    collision = MapCollision(np.array(room(4.0, 4.0)), RADIUS, MARGIN)
    assert collision.inside(np.array([[2.0, 2.0], [5.0, 2.0]])).tolist() == [True, False]
    assert not collision.points_free(np.array([[5.0, 2.0]]))[0]


def test_edge_crossing_a_wall_is_not_free() -> None:
    collision = MapCollision(np.array(room(6.0, 4.0) + [[3.0, 0.0, 3.0, 4.0]]), RADIUS, MARGIN)
    assert not collision.edges_free(np.array([[1.0, 2.0]]), np.array([[5.0, 2.0]]))[0]


def test_edge_parallel_to_a_wall_at_half_a_metre_is_free() -> None:
    collision = MapCollision(np.array(room(6.0, 4.0)), RADIUS, MARGIN)
    assert collision.edges_free(np.array([[1.0, 0.5]]), np.array([[5.0, 0.5]]))[0]
    assert not collision.edges_free(np.array([[1.0, 0.3]]), np.array([[5.0, 0.3]]))[0]


def test_edge_on_the_line_of_a_wall_beyond_its_end_is_free() -> None:
    segments = np.array(room(8.0, 4.0) + [[1.0, 2.0, 3.0, 2.0]])
    collision = MapCollision(segments, RADIUS, MARGIN)
    assert collision.edges_free(np.array([[4.0, 2.0]]), np.array([[6.0, 2.0]]))[0]


def test_edges_free_agrees_with_segment_distance_on_random_edges() -> None:
    collision = two_rooms()
    rng = np.random.default_rng(5)
    a = rng.uniform([0.0, 0.0], [8.0, 3.0], size=(400, 2))
    b = np.clip(a + rng.normal(0.0, 1.5, size=(400, 2)), [0.0, 0.0], [8.0, 3.0])
    reference = segment_segment_distance(np.hstack([a, b]), collision.segments).min(axis=1)
    assert np.array_equal(collision.edges_free(a, b), reference >= collision.clearance)


# --- PRM ----------------------------------------------------------------------------------------


def test_prm_nodes_and_edges_are_collision_free() -> None:
    collision = pillar_room()
    graph = build_prm(collision, 300, np.random.default_rng(1))
    ids = list(graph.nodes)
    xy = np.array([(graph.nodes[n]["x"], graph.nodes[n]["y"]) for n in ids])
    assert len(ids) == 300 and collision.points_free(xy).all()
    a = np.array([(graph.nodes[u]["x"], graph.nodes[u]["y"]) for u, _ in graph.edges])
    b = np.array([(graph.nodes[v]["x"], graph.nodes[v]["y"]) for _, v in graph.edges])
    assert collision.edges_free(a, b).all()
    lengths = np.array([d["length"] for _, _, d in graph.edges(data=True)])
    assert np.allclose(lengths, np.linalg.norm(a - b, axis=1))


def test_prm_is_the_same_for_the_same_seed() -> None:
    collision = pillar_room()
    first = build_prm(collision, 200, np.random.default_rng(3))
    second = build_prm(collision, 200, np.random.default_rng(3))
    assert nx.utils.graphs_equal(first, second)


def test_prm_with_a_radius_connects_all_pairs_within_it() -> None:
    collision = MapCollision(np.array(room(4.0, 4.0)), RADIUS, MARGIN)
    graph = build_prm(collision, 100, np.random.default_rng(2), radius=0.8)
    assert all(d["length"] <= 0.8 for _, _, d in graph.edges(data=True))
    assert count_components(graph) >= 1


# --- persistence --------------------------------------------------------------------------------


def test_graphml_round_trip_keeps_nodes_edges_attributes_and_map_key(tmp_path: Path) -> None:
    collision = two_rooms()
    target, graph = roadmap_file(tmp_path, collision)
    loaded = load_graph(target, collision.map_key)
    assert sorted(loaded.nodes) == sorted(graph.nodes)
    assert {tuple(sorted(e)) for e in loaded.edges} == {tuple(sorted(e)) for e in graph.edges}
    for node, data in graph.nodes(data=True):
        assert loaded.nodes[node]["x"] == data["x"] and loaded.nodes[node]["y"] == data["y"]
    for u, v, data in graph.edges(data=True):
        assert loaded.edges[u, v]["length"] == data["length"]
    assert loaded.graph["map_key"] == collision.map_key
    assert "map_key" not in graph.graph  # the caller's graph is not modified


def test_the_roadmap_file_is_the_one_networkx_writes_byte_for_byte(tmp_path: Path) -> None:
    """save_graph formats GraphML itself (a tenth of networkx's time): the same bytes, so
    every reader of the old files reads the new ones, and every value reads back exactly."""
    import io

    from robocog.navigation.freespace import saved_copy
    from robocog.navigation.graphml import graphml_text

    collision = two_rooms()
    graph = build_prm(collision, 150, np.random.default_rng(4))
    graph.graph.update({"name": 'a <b> & "c"', "built_s": 0.1 + 0.2, "seed": 4, "fresh": True})
    u, v = next(iter(graph.edges))
    graph.edges[u, v].update(traversed=3, blocked=1)
    graph.nodes[u]["x"] = 1e-20
    out = saved_copy(graph, collision.map_key)
    reference = io.BytesIO()
    nx.write_graphml(out, reference)
    assert graphml_text(out).encode() == reference.getvalue()
    target = tmp_path / "roadmap.graphml"
    save_graph(graph, target, collision.map_key)
    assert target.read_bytes() == reference.getvalue()
    loaded = load_graph(target, collision.map_key)
    assert loaded.nodes[u]["x"] == 1e-20 and loaded.graph["built_s"] == 0.1 + 0.2
    assert loaded.edges[u, v]["traversed"] == 3 and loaded.graph["name"] == 'a <b> & "c"'
    bad = nx.Graph()
    bad.add_node(0, where=[1.0, 2.0])
    with pytest.raises(TypeError, match="list"):
        graphml_text(bad)


def test_failed_rename_leaves_the_old_file_loadable_and_no_temp_file(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    collision = two_rooms()
    target, graph = roadmap_file(tmp_path, collision)
    before = target.read_bytes()
    bigger = build_prm(collision, 120, np.random.default_rng(9))

    def refuse(*_: object) -> None:
        raise OSError("disk pulled")

    monkeypatch.setattr(os, "replace", refuse)
    with pytest.raises(OSError, match="disk pulled"):
        save_graph(bigger, target, collision.map_key)
    monkeypatch.undo()
    assert target.read_bytes() == before
    assert load_graph(target, collision.map_key).number_of_nodes() == graph.number_of_nodes()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["roadmap.graphml"]


def test_writer_killed_mid_save_leaves_the_old_file_loadable(tmp_path: Path) -> None:
    collision = two_rooms()
    target, graph = roadmap_file(tmp_path, collision)
    before = target.read_bytes()
    # The writer dies (SIGKILL) after writing the temp file, just before it would rename it.
    script = textwrap.dedent(
        f"""
        import os, signal
        import numpy as np
        from robocog.navigation.freespace import MapCollision, build_prm, save_graph
        segments = np.array({collision.segments.tolist()!r})
        collision = MapCollision(segments, {RADIUS}, {MARGIN})
        graph = build_prm(collision, 150, np.random.default_rng(4))
        os.fsync = lambda fd: os.kill(os.getpid(), signal.SIGKILL)
        save_graph(graph, {str(target)!r}, collision.map_key)
        """
    )
    result = subprocess.run(
        [sys.executable, "-c", script], check=False, capture_output=True, timeout=60
    )
    assert result.returncode == -9, result.stderr.decode()
    assert target.read_bytes() == before
    assert load_graph(target, collision.map_key).number_of_nodes() == graph.number_of_nodes()


def test_truncated_file_raises_roadmap_corrupt_naming_it_and_is_left_untouched(
    tmp_path: Path,
) -> None:
    collision = two_rooms()
    target, _ = roadmap_file(tmp_path, collision)
    broken = target.read_bytes()[: len(target.read_bytes()) // 2]
    target.write_bytes(broken)
    with pytest.raises(RoadmapCorrupt, match="roadmap.graphml"):
        load_graph(target, collision.map_key)
    assert target.read_bytes() == broken


def test_graphml_that_is_not_a_roadmap_raises_roadmap_corrupt(tmp_path: Path) -> None:
    target = tmp_path / "other.graphml"
    nx.write_graphml(nx.path_graph(3), target)
    with pytest.raises(RoadmapCorrupt, match="other.graphml"):
        load_graph(target, "anything")


def test_roadmap_of_another_map_raises_roadmap_mismatch_and_is_left_untouched(
    tmp_path: Path,
) -> None:
    collision = two_rooms()
    target, _ = roadmap_file(tmp_path, collision)
    before = target.read_bytes()
    with pytest.raises(RoadmapMismatch, match="roadmap.graphml") as caught:
        load_graph(target, wall_room().map_key)
    assert isinstance(caught.value, RoadmapError)
    assert target.read_bytes() == before


def test_missing_roadmap_raises_roadmap_missing(tmp_path: Path) -> None:
    with pytest.raises(RoadmapMissing, match="nothing.graphml"):
        load_graph(tmp_path / "nothing.graphml", "key")


def test_map_key_ignores_segment_order_but_not_the_radius() -> None:
    segments = np.array(room(4.0, 3.0))
    shuffled = segments[[2, 0, 3, 1]][:, [2, 3, 0, 1]]
    assert map_key(segments, 0.3) == map_key(shuffled, 0.3)
    assert map_key(segments, 0.3) != map_key(segments, 0.35)
    assert map_key(segments, 0.3) != map_key(segments + 0.01, 0.3)


# --- learning -----------------------------------------------------------------------------------


def test_learning_a_traversed_path_adds_its_poses_and_free_edges() -> None:
    collision = wall_room()
    graph: nx.Graph = nx.Graph()
    graph.add_node(0, x=1.0, y=3.2)
    poses = np.column_stack([np.linspace(1.0, 7.0, 121), np.full(121, 3.2)])
    nodes, edges = learn_path(graph, collision, poses, spacing=0.5)
    assert nodes == 12 and edges >= 12
    assert count_components(graph) == 1
    a = np.array([(graph.nodes[u]["x"], graph.nodes[u]["y"]) for u, _ in graph.edges])
    b = np.array([(graph.nodes[v]["x"], graph.nodes[v]["y"]) for _, v in graph.edges])
    assert collision.edges_free(a, b).all()


def test_learning_the_same_route_twice_adds_nothing_the_second_time() -> None:
    collision = wall_room()
    graph: nx.Graph = nx.Graph()
    poses = np.column_stack([np.linspace(1.0, 7.0, 61), np.full(61, 3.2)])
    learn_path(graph, collision, poses)
    assert learn_path(graph, collision, poses + 0.05) == (0, 0)


def test_learning_does_not_add_edges_through_walls() -> None:
    collision = wall_room()
    graph: nx.Graph = nx.Graph()
    # Poses on both sides of the inner wall, as a localisation jump would report them.
    poses = np.array([[3.0, 1.0], [3.5, 1.0], [4.5, 1.0], [5.0, 1.0]])
    nodes, _ = learn_path(graph, collision, poses, spacing=0.5)
    assert nodes == 4
    assert count_components(graph) == 2


# --- RRT-Connect --------------------------------------------------------------------------------


def test_rrt_connect_finds_a_free_path_through_a_narrow_door() -> None:
    collision = two_rooms()
    path = rrt_connect(
        collision, np.array([1.0, 0.8]), np.array([7.0, 2.2]), np.random.default_rng(0)
    )
    assert path is not None
    assert np.allclose(path[0], [1.0, 0.8]) and np.allclose(path[-1], [7.0, 2.2])
    assert path_is_free(collision, path)


def test_rrt_connect_is_reproducible_for_a_seed() -> None:
    collision = two_rooms()
    start, goal = np.array([1.0, 0.8]), np.array([7.0, 2.2])
    first = rrt_connect(collision, start, goal, np.random.default_rng(11), smooth=False)
    second = rrt_connect(collision, start, goal, np.random.default_rng(11), smooth=False)
    assert first is not None and second is not None and np.array_equal(first, second)


def test_rrt_connect_gives_up_on_a_sealed_room() -> None:
    collision = two_rooms(door=0.0)
    path = rrt_connect(
        collision,
        np.array([1.0, 1.5]),
        np.array([7.0, 1.5]),
        np.random.default_rng(0),
        max_iterations=300,
    )
    assert path is None


def test_shortcut_keeps_the_path_free_and_never_longer() -> None:
    collision = wall_room()
    zigzag = np.array([[1.0, 1.0], [2.0, 3.3], [3.0, 2.9], [4.0, 3.3], [5.0, 2.9], [7.0, 1.0]])
    short = shortcut_path(collision, zigzag)
    assert path_is_free(collision, short)
    assert polyline_length(short) < polyline_length(zigzag)
    assert np.array_equal(short[0], zigzag[0]) and np.array_equal(short[-1], zigzag[-1])


# --- planner ------------------------------------------------------------------------------------


def test_planner_joins_two_islands_with_rrt_and_the_roadmap_keeps_the_bridge() -> None:
    collision = two_rooms()
    graph = build_prm(collision, 60, np.random.default_rng(0), k_neighbors=6, doors=False)
    assert count_components(graph) == 2  # the door is too narrow for the sparse PRM
    planner = GraphPlanner(graph, collision, np.random.default_rng(1))
    result = planner.plan(np.array([1.0, 0.6]), np.array([7.0, 0.8]))
    assert result.used_rrt and result.nodes_added > 0
    assert path_is_free(collision, result.path)
    assert planner.components() == 1 and planner.stats.rrt_calls == 1
    again = planner.plan(np.array([0.8, 2.5]), np.array([7.2, 2.4]))
    assert not again.used_rrt and planner.stats.rrt_calls == 1
    assert path_is_free(collision, again.path)


def test_planner_path_is_collision_free_and_close_to_the_shortest() -> None:
    collision = wall_room()
    graph = build_prm(collision, 400, np.random.default_rng(2))
    planner = GraphPlanner(graph, collision, np.random.default_rng(3))
    start, goal = np.array([2.0, 1.0]), np.array([6.0, 1.0])
    result = planner.plan(start, goal)
    assert path_is_free(collision, result.path) and not result.used_rrt
    # True shortest: tangents to the clearance circle around the wall's end, plus the arc.
    centre, c = np.array([4.0, 2.5]), collision.clearance
    reach = np.linalg.norm(start - centre)
    tangent = math.sqrt(reach**2 - c**2)
    between = 2.0 * math.atan2(2.0, 1.5)  # angle start-centre-goal, below the wall's end
    arc = 2.0 * math.pi - between - 2.0 * math.acos(c / reach)
    shortest = 2.0 * tangent + c * arc
    assert result.length <= 1.15 * shortest
    assert planner.stats.queries == 1


def test_planner_goes_straight_when_the_goal_is_in_sight() -> None:
    collision = pillar_room()
    planner = GraphPlanner(
        build_prm(collision, 100, np.random.default_rng(0)), collision, np.random.default_rng(0)
    )
    result = planner.plan(np.array([1.0, 0.5]), np.array([7.0, 0.5]))
    assert result.path.shape == (2, 2)


@pytest.mark.parametrize(
    ("start", "goal", "error", "text"),
    [
        ((0.1, 1.5), (6.0, 1.5), StartOccupied, "(0.100, 1.500)"),
        ((-2.0, 1.5), (6.0, 1.5), StartOccupied, "(-2.000, 1.500)"),
        ((1.0, 1.5), (4.0, 0.1), GoalOccupied, "(4.000, 0.100)"),
        ((1.0, 1.5), (9.5, 1.5), GoalOutsideMap, "(9.500, 1.500)"),
    ],
)
def test_planner_failures_are_typed_and_name_the_coordinates(
    start: tuple[float, float], goal: tuple[float, float], error: type[PlanningError], text: str
) -> None:
    collision = two_rooms()
    planner = GraphPlanner(
        build_prm(collision, 60, np.random.default_rng(0)), collision, np.random.default_rng(0)
    )
    with pytest.raises(error) as caught:
        planner.plan(np.array(start), np.array(goal))
    assert text in str(caught.value)
    assert planner.stats.failures == 1


def test_planner_raises_no_path_found_for_a_sealed_room() -> None:
    collision = two_rooms(door=0.0)
    graph = build_prm(collision, 60, np.random.default_rng(0))
    planner = GraphPlanner(
        graph, collision, np.random.default_rng(0), RRTBudget(max_iterations=200)
    )
    with pytest.raises(NoPathFound, match=r"\(7\.000, 1\.500\)"):
        planner.plan(np.array([1.0, 1.5]), np.array([7.0, 1.5]))
    assert planner.stats.rrt_failures == 1


def test_start_inside_the_margin_is_tolerated() -> None:
    collision = two_rooms()
    planner = GraphPlanner(
        build_prm(collision, 150, np.random.default_rng(0)), collision, np.random.default_rng(0)
    )
    result = planner.plan(np.array([0.32, 1.0]), np.array([2.0, 2.0]))
    assert np.allclose(result.path[0], [0.32, 1.0])


def test_blocked_edges_are_avoided_until_they_reopen() -> None:
    collision = pillar_room()
    graph = build_prm(collision, 500, np.random.default_rng(4))
    planner = GraphPlanner(graph, collision, np.random.default_rng(4))
    start, goal = np.array([1.0, 2.5]), np.array([7.0, 2.5])
    free = planner.plan(start, goal, now=0.0)
    below = free.path[:, 1].min() < 1.0  # which way round the pillar the short path goes
    person = np.array([[4.0, 0.5 if below else 4.5]])
    assert planner.block_edges_near(person, radius=0.6, until_time=10.0) > 0
    detour = planner.plan(start, goal, now=5.0)
    assert (detour.path[:, 1].min() < 1.0) != below
    assert not detour.through_blocked
    assert path_is_free(collision, detour.path)
    reopened = planner.plan(start, goal, now=11.0)
    assert (reopened.path[:, 1].min() < 1.0) == below
    assert planner.blocked_edges(now=11.0) == []


def test_a_blocked_only_way_is_still_planned_and_flagged() -> None:
    collision = two_rooms(door=1.2)
    graph = build_prm(collision, 400, np.random.default_rng(5))
    planner = GraphPlanner(graph, collision, np.random.default_rng(5))
    assert planner.components() == 1
    planner.block_edges_near(np.array([[4.0, 1.5]]), radius=0.7, until_time=10.0)
    result = planner.plan(np.array([1.0, 1.5]), np.array([7.0, 1.5]), now=1.0)
    assert result.through_blocked and not result.used_rrt


def test_planner_learns_driven_paths_into_its_graph() -> None:
    collision = two_rooms()
    graph = build_prm(collision, 60, np.random.default_rng(0), k_neighbors=6)
    planner = GraphPlanner(graph, collision, np.random.default_rng(0))
    poses = np.column_stack([np.linspace(1.0, 7.0, 200), np.full(200, 1.5)])
    nodes, edges = planner.learn(poses)
    assert nodes > 0 and edges > 0
    assert planner.components() == 1
    assert not planner.plan(np.array([1.0, 0.6]), np.array([7.0, 0.8])).used_rrt


def two_doors() -> MapCollision:
    """Rooms [0, 4] x [0, 6] and [4, 8] x [0, 6]; doors at y 0.9..2.1 (south), 3.9..5.1 (north)."""
    segments = room(8.0, 6.0) + [[4.0, 0.0, 4.0, 0.9], [4.0, 2.1, 4.0, 3.9], [4.0, 5.1, 4.0, 6.0]]
    return MapCollision(np.array(segments), RADIUS, MARGIN)


def without_edges_through(graph: nx.Graph, low: float, high: float) -> nx.Graph:
    """The roadmap with every edge crossing x = 4 between y = low and high removed."""
    cut = graph.copy()
    for u, v in list(cut.edges):
        (x1, y1), (x2, y2) = ((cut.nodes[n]["x"], cut.nodes[n]["y"]) for n in (u, v))
        if (x1 - 4.0) * (x2 - 4.0) < 0 and low <= y1 + (y2 - y1) * (4.0 - x1) / (x2 - x1) <= high:
            cut.remove_edge(u, v)
    return cut


def test_a_blocked_door_the_roadmap_cannot_avoid_is_bypassed_by_rrt_and_the_detour_learned() -> None:
    collision = two_doors()
    graph = without_edges_through(
        build_prm(collision, 500, np.random.default_rng(2), doors=False), 3.0, 6.0
    )
    planner = GraphPlanner(graph, collision, np.random.default_rng(2), refine_ratio=None)
    start, goal = np.array([2.0, 1.5]), np.array([6.0, 1.5])
    box = np.column_stack([np.full(7, 3.7), np.linspace(0.9, 2.1, 7)])
    planner.block_edges_near(box, radius=0.45, until_time=10.0)
    nodes_before = graph.number_of_nodes()
    result = planner.plan(start, goal, now=1.0)
    assert result.used_rrt and not result.through_blocked
    assert result.path[:, 1].max() > 3.9  # round through the north door
    assert path_is_free(collision, result.path)
    assert graph.number_of_nodes() > nodes_before and planner.stats.detours == 1


def test_a_failed_detour_is_not_repeated_for_the_same_blocks() -> None:
    collision = two_rooms(door=1.2)
    planner = GraphPlanner(build_prm(collision, 300, np.random.default_rng(5)), collision,
                           np.random.default_rng(5), rrt_budget=RRTBudget(max_iterations=300))
    planner.block_edges_near(np.array([[4.0, 1.5]]), radius=0.7, until_time=10.0)
    for _ in range(3):
        assert planner.plan(np.array([1.0, 1.5]), np.array([7.0, 1.5]), now=1.0).through_blocked
    assert planner.stats.detours == 1


def test_a_long_roadmap_detour_is_refined_by_rrt_and_the_short_way_learned() -> None:
    collision = two_doors()
    graph: nx.Graph = nx.Graph()  # a roadmap that only knows the way over the north door
    corners = [(1.0, 3.0), (1.0, 4.5), (4.0, 4.5), (7.0, 4.5), (7.0, 3.0)]
    graph.add_nodes_from((i, {"x": x, "y": y}) for i, (x, y) in enumerate(corners))
    for i in range(len(corners) - 1):
        graph.add_edge(i, i + 1, length=math.dist(corners[i], corners[i + 1]))
    # the iteration cap ends the search, not the wall-clock safety cap (a loaded machine)
    budget = RRTBudget(max_iterations=1500, max_time_s=60.0)
    planner = GraphPlanner(graph, collision, np.random.default_rng(3), refine_budget=budget)
    start, goal = np.array([3.0, 0.5]), np.array([5.0, 0.5])  # the wall between them
    detour = planner.plan(start, goal)  # the query answers at once with the roadmap's way
    assert not detour.used_rrt and detour.length > 6.5 and planner.pending_refinements == 1
    assert planner.improve()  # the deferred RRT search finds the south door and inserts it
    assert planner.stats.refinements == 1 and planner.pending_refinements == 0
    refined = planner.plan(start, goal)
    assert refined.length < 5.0 and path_is_free(collision, refined.path)  # north: > 9 m
    again = planner.plan(start - [0.2, 0.0], goal)
    assert not again.used_rrt and again.length < 5.5
    assert not planner.improve() and planner.stats.refinements == 1  # noted once per cells


def test_door_nodes_join_rooms_a_sparse_prm_leaves_apart() -> None:
    collision = two_rooms()
    doors = gap_points(collision)
    assert len(doors) > 0 and collision.points_free(doors).all()
    plain = build_prm(collision, 60, np.random.default_rng(0), k_neighbors=6, doors=False)
    graph = build_prm(collision, 60, np.random.default_rng(0), k_neighbors=6)
    assert count_components(plain) == 2 and count_components(graph) == 1
    assert graph.number_of_nodes() == 60 + len(doors)
    planner = GraphPlanner(graph, collision, np.random.default_rng(1))
    result = planner.plan(np.array([1.0, 0.6]), np.array([7.0, 0.8]))
    assert not result.used_rrt and path_is_free(collision, result.path)


def test_corners_and_walls_give_no_door_nodes() -> None:
    # a closed square room: every segment end is a corner shared by two segments
    collision = MapCollision(
        np.array([[0, 0, 4, 0], [4, 0, 4, 4], [4, 4, 0, 4], [0, 4, 0, 0]], dtype=float), 0.3, 0.05
    )
    assert gap_points(collision).shape == (0, 2)

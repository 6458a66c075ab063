"""The all-pairs distance table answers roadmap queries exactly as Dijkstra does."""

from __future__ import annotations

import numpy as np

from robocog.geometry import box_segments
from robocog.navigation.freespace import MapCollision, build_prm
from robocog.navigation.planner import GraphPlanner, PlanningError
from robocog.navigation.rrt import RRTBudget


def pillar_rooms() -> MapCollision:
    """Two rooms 5 x 4 joined by a door at y = 2, a pillar in the right one."""
    walls = [
        [0.0, 0.0, 10.0, 0.0], [10.0, 0.0, 10.0, 4.0], [10.0, 4.0, 0.0, 4.0],
        [0.0, 4.0, 0.0, 0.0], [5.0, 0.0, 5.0, 1.6], [5.0, 2.4, 5.0, 4.0],
    ]  # fmt: skip
    pillar = box_segments(np.array([7.5, 2.0]), np.array([1.0, 1.0]), 0.0).tolist()
    return MapCollision(np.array(walls + pillar), 0.3, 0.05)


def planners() -> tuple[GraphPlanner, GraphPlanner, np.ndarray]:
    collision = pillar_rooms()
    graph = build_prm(collision, 300, np.random.default_rng(3), k_neighbors=8)
    budget = RRTBudget(max_iterations=2000)
    options = {"refine_ratio": None, "detour_with_rrt": False}  # no RRT: the graph stays put
    plain = GraphPlanner(graph.copy(), collision, np.random.default_rng(1), budget, **options)
    tabled = GraphPlanner(graph.copy(), collision, np.random.default_rng(1), budget, **options)
    points = collision.sample_free(80, np.random.default_rng(4))
    fill_table(plain, points, idle=False)  # the same queries: the same RRT joins of islands
    fill_table(tabled, points)
    assert plain.graph.number_of_nodes() == tabled.graph.number_of_nodes()
    return plain, tabled, points


def fill_table(planner: GraphPlanner, points: np.ndarray, idle: bool = True) -> None:
    """Ask enough queries for the table to pay, then (``idle``) idle until it is filled."""
    assert not planner.prepare()  # a graph nobody asked yet gets no table
    for start, goal in zip(points[0:40:2], points[1:40:2], strict=True):
        try:
            planner.plan(start, goal)
        except PlanningError:
            pass
    while idle and planner.prepare():
        pass
    assert planner.table_ready == idle


def test_the_table_gives_the_same_paths_as_dijkstra() -> None:
    plain, tabled, points = planners()
    compared = 0
    for start, goal in zip(points[0::2], points[1::2], strict=True):
        try:
            expected = plain.plan(start, goal)
        except PlanningError:
            continue
        got = tabled.plan(start, goal)
        assert abs(got.length - expected.length) < 1e-6
        compared += 1
    assert compared >= 30
    assert tabled.table_ready and not tabled.prepare()  # no graph change since


def test_blocked_edges_are_planned_around_without_the_table() -> None:
    plain, tabled, _ = planners()
    start, goal = np.array([2.0, 2.0]), np.array([9.0, 1.0])
    before = tabled.plan(start, goal)
    door = np.array([[5.0, 2.0]])
    for planner in (plain, tabled):
        planner.block_edges_near(door, 0.45, until_time=100.0)
    blocked = tabled.plan(start, goal, now=1.0)
    assert abs(blocked.length - plain.plan(start, goal, now=1.0).length) < 1e-6
    assert blocked.through_blocked  # the door is the only way: penalised, still used
    assert blocked.length >= before.length - 1e-9


def test_a_changed_graph_is_planned_on_as_it_is_now_not_as_the_table_was() -> None:
    _, tabled, points = planners()
    tabled.learn(np.array([[1.0, 1.0], [1.5, 1.2], [2.0, 1.4], [2.5, 1.6]]), spacing=0.5)
    fresh = GraphPlanner(
        tabled.graph.copy(), tabled.collision, np.random.default_rng(1),
        RRTBudget(max_iterations=2000), refine_ratio=None,
    )  # fmt: skip
    assert not tabled.table_ready
    for filled in (False, True):  # before the idle refill (Dijkstra) and after (the new table)
        if filled:
            fill_table(tabled, points)
        for start, goal in zip(points[0:20:2], points[1:20:2], strict=True):
            try:
                expected = fresh.plan(start, goal)
            except PlanningError:
                continue
            assert abs(tabled.plan(start, goal).length - expected.length) < 1e-6

"""Sparse learning and consolidation of the roadmap on synthetic maps (no simulator)."""

from __future__ import annotations

import itertools

import networkx as nx
import numpy as np

from robocog.navigation.freespace import MapCollision, build_prm, count_components
from robocog.navigation.learning import consolidate, edge_cost, insert_path, learn_path, within

RADIUS, MARGIN = 0.3, 0.05


def rooms() -> MapCollision:
    """Two rooms [0, 5] x [0, 4] and [5, 10] x [0, 4] joined by a 1 m door at y 1.5..2.5."""
    segments = [
        [0.0, 0.0, 10.0, 0.0], [10.0, 0.0, 10.0, 4.0], [10.0, 4.0, 0.0, 4.0], [0.0, 4.0, 0.0, 0.0],
        [5.0, 0.0, 5.0, 1.5], [5.0, 2.5, 5.0, 4.0],
    ]  # fmt: skip
    return MapCollision(np.array(segments), RADIUS, MARGIN)


def edges_valid(graph: nx.Graph, collision: MapCollision) -> bool:
    nodes = graph.nodes
    a = np.array([(nodes[u]["x"], nodes[u]["y"]) for u, _ in graph.edges])
    b = np.array([(nodes[v]["x"], nodes[v]["y"]) for _, v in graph.edges])
    lengths = np.array([d["length"] for *_, d in graph.edges(data=True)])
    return bool(
        collision.edges_free(a, b).all() and np.allclose(np.linalg.norm(a - b, axis=1), lengths)
    )


def bloated(collision: MapCollision) -> tuple[nx.Graph, list[int]]:
    """A PRM plus every node duplicated within 5 cm and wired to everything within 1 m."""
    graph = build_prm(collision, 200, np.random.default_rng(0), k_neighbors=10, doors=False)
    original = sorted(graph.nodes)
    rng = np.random.default_rng(1)
    for node in original:
        x, y = graph.nodes[node]["x"], graph.nodes[node]["y"]
        for _ in range(2):
            jitter = rng.uniform(-0.035, 0.035, 2)
            point = np.array([x, y]) + jitter
            if collision.points_free(point)[0]:
                graph.add_node(graph.number_of_nodes() + 10_000, x=point[0], y=point[1])
    ids = list(graph.nodes)
    xy = np.array([(graph.nodes[n]["x"], graph.nodes[n]["y"]) for n in ids])
    pairs = [(i, j) for i, j in itertools.combinations(range(len(ids)), 2)
             if np.linalg.norm(xy[i] - xy[j]) <= 1.0]  # fmt: skip
    pairs_a = np.array([xy[i] for i, _ in pairs])
    pairs_b = np.array([xy[j] for _, j in pairs])
    free = collision.edges_free(pairs_a, pairs_b)
    for (i, j), ok in zip(pairs, free, strict=True):
        if ok and not graph.has_edge(ids[i], ids[j]):
            graph.add_edge(ids[i], ids[j], length=float(np.linalg.norm(xy[i] - xy[j])))
    return graph, original


def test_consolidation_removes_redundant_nodes_and_edges_and_keeps_connectivity_and_stretch() -> None:
    collision = rooms()
    graph, original = bloated(collision)
    before = graph.copy()
    nodes_before, edges_before = graph.number_of_nodes(), graph.number_of_edges()
    stretch, merge = 1.15, 0.1
    done = consolidate(graph, collision, merge_distance=merge, stretch=stretch)

    # Redundant structure is gone: the duplicates merged into the PRM nodes, most edges dropped.
    assert done.nodes_merged >= 0.9 * (nodes_before - len(original))
    assert graph.number_of_nodes() <= 1.05 * len(original)
    assert graph.number_of_edges() < 0.25 * edges_before
    assert set(graph.nodes) <= set(before.nodes)
    # The older nodes survive, unless an even older one lies within the merge distance.
    xy = {n: np.array([before.nodes[n]["x"], before.nodes[n]["y"]]) for n in original}
    lonely = [n for n in original
              if all(np.linalg.norm(xy[n] - xy[m]) > merge for m in original if m < n)]  # fmt: skip
    assert set(lonely) <= set(graph.nodes) and len(lonely) > 0.9 * len(original)
    # Still a valid roadmap, and nothing that was joined is torn apart.
    assert edges_valid(graph, collision)
    assert count_components(graph) == count_components(before)
    # Stretch: between the nodes kept, the graph distance is within the stretch factor of
    # the bloated graph's (plus the merge distance for the duplicates a path went through).
    rng = np.random.default_rng(2)
    kept = sorted(graph.nodes)
    old = dict(nx.all_pairs_dijkstra_path_length(before, weight="length"))
    new = dict(nx.all_pairs_dijkstra_path_length(graph, weight="length"))
    for u, v in rng.choice(kept, size=(300, 2)):
        if v in old[u]:
            assert new[u][v] <= stretch * (old[u][v] + 2 * merge) + 1e-9
    # A second consolidation finds nothing left to do.
    again = consolidate(graph, collision, merge_distance=merge, stretch=stretch)
    assert again.nodes_merged == 0 and again.edges_dropped == 0


def test_pruning_alone_keeps_every_distance_within_the_stretch() -> None:
    collision = rooms()
    graph = build_prm(collision, 150, np.random.default_rng(4), radius=1.5)
    before = graph.copy()
    done = consolidate(graph, collision, merge_distance=1e-6, stretch=1.2)
    assert done.edges_dropped > 0.3 * before.number_of_edges()
    old = dict(nx.all_pairs_dijkstra_path_length(before, weight="length"))
    new = dict(nx.all_pairs_dijkstra_path_length(graph, weight="length"))
    for u in old:
        for v, distance in old[u].items():
            assert new[u][v] <= 1.2 * distance + 1e-9


def test_inserting_paths_again_and_again_does_not_bloat_the_graph() -> None:
    collision = rooms()
    graph = build_prm(collision, 200, np.random.default_rng(0), k_neighbors=10)
    edges_built = graph.number_of_edges()
    path = np.array([[1.0, 1.0], [4.0, 2.0], [6.0, 2.0], [9.0, 3.0]])
    rng = np.random.default_rng(5)
    for _ in range(30):  # thirty RRT-like paths through the door, all slightly different
        noisy = path + rng.normal(0.0, 0.1, path.shape)
        insert_path(graph, collision, noisy, spacing=0.5, reuse_distance=0.0, thin=False)
    # Each new node links to few nodes (the stretch rule): edges per node stay PRM-like.
    assert graph.number_of_edges() / graph.number_of_nodes() < 1.2 * edges_built / 200
    assert edges_valid(graph, collision)
    consolidate(graph, collision, merge_distance=0.25)
    assert graph.number_of_nodes() < 200 + 60  # most of the 30 x ~20 inserted nodes merged


def test_learned_counts_raise_the_cost_of_often_blocked_edges_only_a_little() -> None:
    assert edge_cost(2.0) == 2.0
    assert 2.0 < edge_cost(2.0, traversed=1, blocked=5) < edge_cost(2.0, blocked=50) <= 2.4
    collision = rooms()
    graph: nx.Graph = nx.Graph()
    poses = np.column_stack([np.linspace(1.0, 4.0, 31), np.full(31, 2.0)])
    learn_path(graph, collision, poses)
    learn_path(graph, collision, poses + 0.02)  # the same way again: counted, not added
    assert all(d["traversed"] >= 1 for *_, d in graph.edges(data=True))
    assert within(graph, min(graph.nodes), max(graph.nodes), 3.0 * 1.01)


def test_tightening_shortens_a_path_round_a_corner_and_keeps_it_free() -> None:
    from robocog.navigation.tighten import tighten_path

    collision = rooms()
    # Through the door, by vertices well off the straight way.
    path = np.array([[2.0, 3.0], [3.5, 2.0], [4.6, 2.0], [5.4, 2.0], [6.5, 2.0], [8.0, 1.0]])
    assert collision.edges_free(path[:-1], path[1:]).all()
    tight = tighten_path(collision, path)
    length = lambda p: float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum())  # noqa: E731
    assert length(tight) < length(path) - 0.05
    assert np.array_equal(tight[[0, -1]], path[[0, -1]])
    assert collision.edges_free(tight[:-1], tight[1:]).all()
    # A blocked place next to the way is kept clear of.
    place, radius = np.array([[3.3, 2.55]]), np.array([0.2])
    kept = tighten_path(collision, path, obstacles=place, obstacle_radius=radius)
    hops = np.hstack([kept[:-1], kept[1:]])
    from robocog.geometry import point_segment_distance

    assert (point_segment_distance(place, hops) >= 0.2).all()
    assert length(kept) < length(path) and collision.edges_free(kept[:-1], kept[1:]).all()


def test_the_planner_consolidates_and_keeps_its_blocked_places_blocked() -> None:
    from robocog.navigation.planner import GraphPlanner

    collision = rooms()
    graph = build_prm(collision, 300, np.random.default_rng(6), k_neighbors=10)
    planner = GraphPlanner(graph, collision, np.random.default_rng(7), detour_with_rrt=False)
    door = np.array([[5.0, 2.0]])
    assert planner.block_edges_near(door, 0.45, until_time=100.0) > 0
    done = planner.consolidate(merge_distance=0.25)
    assert done.nodes_merged > 0 and planner.stats.consolidations == 1
    blocked = planner.blocked_edges(now=0.0)
    assert blocked and all(graph.has_edge(u, v) for u, v in blocked)
    result = planner.plan(np.array([2.0, 2.0]), np.array([8.0, 2.0]), now=0.0)
    assert result.through_blocked  # the door is the only way: used, and said so
    assert planner.blocked_edges(now=200.0) == []

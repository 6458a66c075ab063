"""Lifelong learning of the base roadmap G_B without bloat: sparse insertion and consolidation.

The paper (2.3) keeps learning the roadmap for as long as the robot lives: RRT bridges, RRT
detours and the driven poses are inserted as nodes and edges. Joined naively (every new node
to every node within a radius) the graph fills up with edges: an hour of touring took an
800-node PRM to 1,225 nodes and 39,000 edges. So learning here follows a sparse-roadmap rule
in the spirit of SPARS (Dobson & Bekris): a structure is kept only when it adds something.

- **Insertion** (:func:`insert_path`): each new node is offered links to its ``max_links``
  nearest nodes within ``connect_radius``; a candidate edge u-v (free in the map) is added only
  when the graph has no u-v path within ``stretch`` x its length (a greedy spanner rule: the
  first edge of a new node always counts, a redundant one never does). A sample within
  ``reuse_distance`` of an existing node reuses it.
- **Consolidation** (:func:`consolidate`), run now and then: nodes closer than
  ``merge_distance`` are merged into the older one when every neighbour of the newer node can
  be reached from it by a free straight edge (so no connection is lost), then the edges are
  rebuilt as a greedy ``stretch``-spanner (shortest first; an edge is dropped when the kept
  graph already joins its ends within ``stretch`` x its length), and nodes left without edges
  are removed. Graph distances between kept nodes stay within ``stretch`` of what they were
  (plus the merge distance per merged node), and connectivity is kept.
- **Learned costs**: edges carry ``traversed`` and ``blocked`` counts. The driven path counts
  traversals, the band's blocked reports count blockings; :func:`edge_cost` turns them into a
  planning cost of at most ``1 + BLOCKED_WEIGHT`` times the length, so a door often blocked is
  avoided when another way is nearly as short, and never made unusable.

Pure and synchronous; the graph (networkx, node attrs ``x, y`` metres world, edge attrs
``length`` metres, ``traversed``, ``blocked``) is changed in place.
"""

from __future__ import annotations

import heapq
import itertools
import math
from typing import NamedTuple

import networkx as nx
import numpy as np
from scipy.spatial import cKDTree

from robocog.geometry import Points2
from robocog.navigation.freespace import MapCollision, node_positions, resample_polyline

STRETCH = 1.15
"""Default stretch factor: a new edge must shorten the graph distance by more than this."""
MAX_LINKS = 8
"""Default number of nearest nodes a new node is offered links to."""
BLOCKED_WEIGHT = 0.2
"""An edge blocked at every pass costs (1 + BLOCKED_WEIGHT) x its length."""


class Learned(NamedTuple):
    """What :func:`insert_path` / :func:`learn_path` added to the graph."""

    nodes: int
    edges: int
    path_nodes: list[int]
    """Graph node of each kept path point, in path order (new or reused)."""


class Consolidation(NamedTuple):
    """What :func:`consolidate` removed."""

    nodes_merged: int
    edges_dropped: int
    nodes_dropped: int


def edge_cost(length: float, traversed: int = 0, blocked: int = 0) -> float:
    """Planning cost, metres, of an edge of ``length`` metres with its learned counts."""
    return length * (1.0 + BLOCKED_WEIGHT * blocked / (blocked + traversed + 2.0))


def insert_path(
    graph: nx.Graph,
    collision: MapCollision,
    points: Points2,
    spacing: float = 0.5,
    connect_radius: float | None = None,
    reuse_distance: float | None = None,
    thin: bool = True,
    max_links: int = MAX_LINKS,
    stretch: float = STRETCH,
) -> Learned:
    """Add a polyline (N, 2) metres, world, to the roadmap as a chain of nodes and edges.

    The polyline is resampled (:func:`resample_polyline`, every ``spacing`` metres; with
    ``thin=False`` its own vertices are all kept, so every hop lies on the polyline). A sample
    within ``reuse_distance`` (default spacing / 2) of an existing node reuses that node, so
    driving the same route again does not grow the graph. Samples that are not free are
    skipped. Candidate edges are the chain's consecutive hops, then each new node to its
    ``max_links`` nearest nodes within ``connect_radius`` (default 2 * spacing); a free one is
    added unless the graph already joins its ends within ``stretch`` x its length. Existing
    chain edges count one more traversal when ``count_traversal`` callers ask
    (:func:`learn_path`).
    """
    samples = resample_polyline(np.asarray(points, dtype=float).reshape(-1, 2), spacing, thin)
    samples = samples[collision.points_free(samples)] if len(samples) else samples
    if len(samples) == 0:
        return Learned(0, 0, [])
    reuse = 0.5 * spacing if reuse_distance is None else reuse_distance
    connect = 2.0 * spacing if connect_radius is None else connect_radius
    ids, xy = node_positions(graph)
    tree = cKDTree(xy) if len(ids) else None
    next_id = max((int(n) for n in graph.nodes), default=-1) + 1

    chain: list[int] = []
    new_nodes: list[int] = []
    for point in samples:
        node = None
        if tree is not None:
            dist, row = tree.query(point)
            if dist <= max(reuse, 1e-9):
                node = ids[int(row)]
        if node is None:
            node = next_id
            next_id += 1
            graph.add_node(node, x=float(point[0]), y=float(point[1]))
            new_nodes.append(node)
        if not chain or chain[-1] != node:
            chain.append(node)

    candidates: list[tuple[int, int]] = list(itertools.pairwise(chain))
    if new_nodes:
        all_ids, all_xy = node_positions(graph)
        row_of = {n: r for r, n in enumerate(all_ids)}
        k = min(max_links + 1, len(all_ids))
        dist, rows = cKDTree(all_xy).query(
            all_xy[[row_of[n] for n in new_nodes]], k=k, distance_upper_bound=connect
        )
        rows = np.asarray(rows).reshape(len(new_nodes), -1)
        dist = np.asarray(dist).reshape(len(new_nodes), -1)
        links = []
        for node, near, near_d in zip(new_nodes, rows, dist, strict=True):
            links.extend(
                (float(d), node, all_ids[int(r)])
                for r, d in zip(near, near_d, strict=True)
                if np.isfinite(d) and all_ids[int(r)] != node
            )
        links.sort()
        candidates.extend((u, v) for _, u, v in links)
    seen: set[tuple[int, int]] = set()
    todo: list[tuple[int, int]] = []
    for u, v in candidates:
        key = (min(u, v), max(u, v))
        if u != v and key not in seen and not graph.has_edge(u, v):
            seen.add(key)
            todo.append(key)
    edges_added = _add_sparse_edges(graph, collision, todo, stretch)
    isolated = [n for n in new_nodes if graph.degree(n) == 0]
    if isolated and graph.number_of_nodes() > len(isolated):
        graph.remove_nodes_from(isolated)  # a node nothing reaches helps no query
        dropped = set(isolated)
        chain = [n for n in chain if n not in dropped]
    return Learned(len(new_nodes) - len(isolated), edges_added, chain)


def learn_path(
    graph: nx.Graph, collision: MapCollision, poses: Points2, spacing: float = 0.5
) -> tuple[int, int]:
    """Learn the robot's traversed poses (N, 2) metres, world, into the roadmap.

    Returns (nodes added, edges added). See :func:`insert_path` for how poses become nodes;
    the edges along the driven chain count one more traversal each.
    """
    learned = insert_path(graph, collision, poses, spacing=spacing)
    count_traversals(graph, learned.path_nodes)
    return learned.nodes, learned.edges


def count_traversals(graph: nx.Graph, chain: list[int]) -> None:
    """Add one traversal to each existing edge between consecutive nodes of ``chain``."""
    for u, v in itertools.pairwise(chain):
        data = graph.get_edge_data(u, v)
        if data is not None:
            data["traversed"] = int(data.get("traversed", 0)) + 1


def count_blocked(graph: nx.Graph, edges: list[tuple[int, int]]) -> None:
    """Add one blocking to each of ``edges`` (pairs of node ids) still in the graph."""
    for u, v in edges:
        data = graph.get_edge_data(u, v)
        if data is not None:
            data["blocked"] = int(data.get("blocked", 0)) + 1


def _add_sparse_edges(
    graph: nx.Graph, collision: MapCollision, candidates: list[tuple[int, int]], stretch: float
) -> int:
    """Add the free candidates, in order, that the stretch rule does not find redundant."""
    if not candidates:
        return 0
    nodes = graph.nodes
    a = np.array([[nodes[u]["x"], nodes[u]["y"]] for u, _ in candidates])
    b = np.array([[nodes[v]["x"], nodes[v]["y"]] for _, v in candidates])
    free = collision.edges_free(a, b)
    lengths = np.linalg.norm(a - b, axis=1)
    added = 0
    for (u, v), ok, length in zip(candidates, free, lengths, strict=True):
        if ok and not within(graph, u, v, stretch * float(length)):
            graph.add_edge(u, v, length=float(length), traversed=0, blocked=0)
            added += 1
    return added


def within(graph: nx.Graph, source: int, target: int, cutoff: float) -> bool:
    """Whether the graph joins source and target by a path of at most ``cutoff`` metres.

    A* bounded by the cutoff (Euclidean heuristic), so it only explores a disc around the
    pair: cheap for the short edges it is asked about.
    """
    if source == target:
        return True
    adj = graph._adj
    if not adj[source] or not adj[target]:
        return False
    nodes = graph.nodes
    tx, ty = nodes[target]["x"], nodes[target]["y"]
    best = {source: 0.0}
    heap = [(0.0, 0.0, source)]
    while heap:
        _, d, u = heapq.heappop(heap)
        if u == target:
            return True
        if d > best.get(u, math.inf):
            continue
        for w, data in adj[u].items():
            nd = d + data["length"]
            if nd >= best.get(w, math.inf):
                continue
            node = nodes[w]
            bound = nd + math.hypot(node["x"] - tx, node["y"] - ty)
            if bound <= cutoff:
                best[w] = nd
                heapq.heappush(heap, (bound, nd, w))
    return False


def consolidate(
    graph: nx.Graph,
    collision: MapCollision,
    merge_distance: float = 0.25,
    stretch: float = STRETCH,
) -> Consolidation:
    """Merge near-duplicate nodes, drop redundant edges and edgeless nodes, in place.

    See the module docstring. Deterministic: nodes are visited in id order (older first, so
    the built PRM's nodes survive and learned duplicates merge into them), edges shortest
    first with ties by node ids.
    """
    merged = _merge_nodes(graph, collision, merge_distance)
    dropped = _prune_edges(graph, stretch)
    isolated = [n for n in graph.nodes if graph.degree(n) == 0]
    if isolated and graph.number_of_nodes() > len(isolated):
        graph.remove_nodes_from(isolated)
    else:
        isolated = []
    return Consolidation(merged, dropped, len(isolated))


def _merge_nodes(graph: nx.Graph, collision: MapCollision, merge_distance: float) -> int:
    ids, xy = node_positions(graph)
    if len(ids) < 2 or merge_distance <= 0.0:
        return 0
    order = np.argsort(np.asarray(ids))
    ids = [ids[i] for i in order]
    xy = xy[order]
    near = cKDTree(xy).query_ball_point(xy, merge_distance)
    removed: set[int] = set()
    merged = 0
    for row, keep in enumerate(ids):
        if keep in removed:
            continue
        for other_row in sorted(near[row]):
            other = ids[other_row]
            if other_row <= row or other in removed:
                continue
            if _try_merge(graph, collision, keep, other):
                removed.add(other)
                merged += 1
    return merged


def _try_merge(graph: nx.Graph, collision: MapCollision, keep: int, other: int) -> bool:
    """Move ``other``'s edges to ``keep`` and remove it, if every new edge is free."""
    nodes = graph.nodes
    here = np.array([nodes[keep]["x"], nodes[keep]["y"]])
    moved = [w for w in graph.adj[other] if w != keep]
    new = [w for w in moved if not graph.has_edge(keep, w)]
    if new:
        targets = np.array([[nodes[w]["x"], nodes[w]["y"]] for w in new])
        if not collision.edges_free(np.broadcast_to(here, targets.shape), targets).all():
            return False
    for w in moved:
        data = graph.edges[other, w]
        if graph.has_edge(keep, w):
            kept = graph.edges[keep, w]
            kept["traversed"] = int(kept.get("traversed", 0)) + int(data.get("traversed", 0))
            kept["blocked"] = int(kept.get("blocked", 0)) + int(data.get("blocked", 0))
        else:
            target = np.array([nodes[w]["x"], nodes[w]["y"]])
            graph.add_edge(
                keep,
                w,
                length=float(np.linalg.norm(target - here)),
                traversed=int(data.get("traversed", 0)),
                blocked=int(data.get("blocked", 0)),
            )
    graph.remove_node(other)
    return True


def _prune_edges(graph: nx.Graph, stretch: float) -> int:
    """Rebuild the edges as a greedy stretch-spanner of themselves; returns edges dropped."""
    edges = sorted(
        ((float(d["length"]), min(u, v), max(u, v), d) for u, v, d in graph.edges(data=True)),
        key=lambda e: (e[0], e[1], e[2]),
    )
    spanner: nx.Graph = nx.Graph()
    spanner.add_nodes_from(graph.nodes(data=True))
    dropped = 0
    for length, u, v, data in edges:
        if within(spanner, u, v, stretch * length):
            dropped += 1
        else:
            spanner.add_edge(u, v, **data)
    if dropped:
        graph.remove_edges_from([(u, v) for u, v in graph.edges if not spanner.has_edge(u, v)])
    return dropped

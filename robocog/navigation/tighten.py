"""Pull a free polyline tight around the corners it passes: the last percent of path length.

The roadmap path, pruned by line of sight (:func:`robocog.navigation.shortcut.shortcut_path`),
is optimal among its own vertices, but those vertices are roadmap nodes: they sit wherever the
PRM happened to sample, often a few centimetres off the corner the true shortest path wraps
around. A sparse (consolidated) roadmap has fewer nodes to choose from, so this gap grows.
:func:`tighten_path` moves each interior vertex toward the midpoint of its neighbours, as far
as the two hops stay free. Because |a - v| + |v - b| is convex in v and smallest on the
chord ab, every accepted move shortens the path, and the path stays free (each moved hop is
checked, with the start's own clearance for the first hop and away from blocked places).
Odd and even vertices move in turn so that a vertex's neighbours are fixed while it moves;
each half-pass is one vectorised collision call over all candidates.
"""

from __future__ import annotations

import numpy as np

from robocog.geometry import Array, Points2, complex_points, point_segment_distance
from robocog.navigation.freespace import MapCollision

STEPS = np.array([1.0, 0.5, 0.25])  # fractions of the way to the neighbours' midpoint


def tighten_path(
    collision: MapCollision,
    path: Points2,
    start_clearance: float | None = None,
    obstacles: Points2 | None = None,
    obstacle_radius: Array | None = None,
    passes: int = 1,
) -> Points2:
    """A path (N, 2) metres, world, no longer than ``path``, with the same ends, every hop free.

    start_clearance: metres for the hop from the start (None: the map's clearance).
    obstacles (K, 2) metres and obstacle_radius (K,) metres: moved hops keep this far from
    them (the blocked places). passes: full odd+even sweeps.
    """
    p = np.array(path, dtype=float).reshape(-1, 2)
    n = len(p)
    if n < 3:
        return p
    centres = None if obstacles is None or len(obstacles) == 0 else np.asarray(obstacles)
    z = complex_points(p).copy()  # x + iy: 1-D gathers and arithmetic, fewer numpy passes
    for _ in range(passes):
        moved = False
        for parity in (1, 2):
            rows = np.arange(parity, n - 1, 2)
            if len(rows) == 0:
                continue
            here, before, after = z[rows], z[rows - 1], z[rows + 1]
            # (S, R) candidates: each step fraction for each vertex
            cand = here + STEPS[:, None] * (0.5 * (before + after) - here)
            a = np.concatenate([np.broadcast_to(before, cand.shape), cand]).ravel()
            b = np.concatenate([cand, np.broadcast_to(after, cand.shape)]).ravel()
            need = None
            if start_clearance is not None and parity == 1:
                first = np.zeros((2, len(STEPS), len(rows)), dtype=bool)
                first[0][:, 0] = True  # the hop from the start to vertex 1 (rows[0] == 1)
                need = np.where(first.ravel(), start_clearance, collision.clearance)
            free = collision.edges_free_complex(a, b, need)
            if centres is not None:
                hops = np.column_stack([a.real, a.imag, b.real, b.imag])
                near = point_segment_distance(centres, hops) < np.asarray(obstacle_radius)[:, None]
                free &= ~near.any(axis=0)
            free = free.reshape(2, len(STEPS), len(rows)).all(axis=0)  # (S, R) both hops
            ok = free.any(axis=0)
            if not ok.any():
                continue
            best = np.argmax(free, axis=0)  # the largest step that is free
            z[rows[ok]] = cand[best[ok], np.flatnonzero(ok)]
            moved = True
        if not moved:
            break
    return z.view(np.float64).reshape(-1, 2).copy()

"""Analytic 2D ray casting against line segments and circles, vectorised over origins x rays.

The line-segment map (walls, furniture) and the laser both live in the plane, so a ray cast is
a closed-form ray/segment intersection rather than a march through a grid. Everything here is
shaped ``(P, K, M)`` internally -- P origins (particles), K rays, M segments -- and reduced
over M, so the cost is one pass of a dozen numpy operations over that block; callers keep M
small by passing only the segments that can be visible (see :mod:`robocog.localization.cgr`).

A miss is ``inf``: the caller decides whether that means "max range" or "no return". Hits
closer than ``min_range`` or farther than ``max_range`` are misses too. Segments are treated
as infinitely thin surfaces; a ray collinear with a segment does not hit it.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from robocog.geometry import Array, Points2, Segments

IntArray = NDArray[np.intp]


def _as_batch(origins: Array, angles: Array) -> tuple[Array, Array, bool]:
    """Origins (P, 2) and angles (P, K), and whether the caller passed a single origin."""
    origins = np.asarray(origins, dtype=float)
    angles = np.asarray(angles, dtype=float)
    single = origins.ndim == 1
    origins = np.atleast_2d(origins)
    if angles.ndim == 1:
        angles = np.broadcast_to(angles, (origins.shape[0], angles.shape[0]))
    if angles.shape[0] != origins.shape[0]:
        raise ValueError(
            f"angles has {angles.shape[0]} rows but there are {origins.shape[0]} origins"
        )
    return origins, angles, single


def raycast_with_index(
    origins: Points2 | Array,
    angles: Array,
    segments: Segments,
    max_range: float = np.inf,
    min_range: float = 0.0,
) -> tuple[Array, IntArray]:
    """Ranges to the nearest segment hit by each ray, and which segment it is.

    Args:
        origins: (P, 2) or (2,) ray origins, metres, world frame.
        angles: (K,) ray directions shared by every origin, or (P, K) per origin; radians,
            world frame.
        segments: (M, 4) x1, y1, x2, y2, metres, world frame.
        max_range, min_range: hits outside [min_range, max_range] metres count as misses.

    Returns:
        ranges (P, K) metres, ``inf`` where nothing is hit, and the index (P, K) into
        ``segments`` of the segment hit, -1 on a miss. With a (2,) origin both are (K,).
    """
    origins, angles, single = _as_batch(origins, angles)
    segments = np.asarray(segments, dtype=float).reshape(-1, 4)
    n_origins, n_rays = angles.shape
    if segments.shape[0] == 0:
        ranges = np.full((n_origins, n_rays), np.inf)
        index = np.full((n_origins, n_rays), -1, dtype=np.intp)
        return (ranges[0], index[0]) if single else (ranges, index)

    # Ray o + t d meets segment a + u e where t = (w x e) / (d x e), u = (w x d) / (d x e),
    # w = a - o. The numerators' origin-dependent parts are (P, M); only d varies per ray.
    # The (P, K, M) block only picks the nearest segment: float32, in-place into two scratch
    # buffers (half the memory traffic of float64); the chosen hit is re-solved in float64.
    ax, ay = segments[:, 0], segments[:, 1]
    ex, ey = segments[:, 2] - ax, segments[:, 3] - ay
    dx, dy = np.cos(angles), np.sin(angles)
    wx = ax[None, :] - origins[:, 0:1]
    wy = ay[None, :] - origins[:, 1:2]
    w_cross_e = wx * ey - wy * ex
    f32 = np.float32
    dx32, dy32 = dx.astype(f32)[:, :, None], dy.astype(f32)[:, :, None]
    denom = np.multiply(dx32, ey.astype(f32))
    scratch = np.multiply(dy32, ex.astype(f32))
    np.subtract(denom, scratch, out=denom)
    u = np.multiply(wx.astype(f32)[:, None, :], dy32)
    np.multiply(wy.astype(f32)[:, None, :], dx32, out=scratch)
    np.subtract(u, scratch, out=u)
    with np.errstate(divide="ignore", invalid="ignore"):
        np.divide(u, denom, out=u)
        t = np.divide(w_cross_e.astype(f32)[:, None, :], denom, out=scratch)
    np.subtract(u, 0.5, out=u)
    np.abs(u, out=u)
    miss = np.greater(u, 0.5)  # outside the segment, or NaN from a parallel ray
    miss |= ~(t >= min_range)
    miss |= t > max_range
    np.putmask(t, miss, np.inf)  # in place, faster than a boolean index's scatter
    index = np.argmin(t, axis=2)
    hit = np.isfinite(np.take_along_axis(t, index[:, :, None], axis=2)[:, :, 0])
    rows = np.arange(n_origins)[:, None]
    denom64 = dx * ey[index] - dy * ex[index]
    with np.errstate(divide="ignore", invalid="ignore"):
        ranges = np.where(hit, w_cross_e[rows, index] / denom64, np.inf)
    index = np.where(hit, index, -1)
    return (ranges[0], index[0]) if single else (ranges, index)


def raycast(
    origins: Points2 | Array,
    angles: Array,
    segments: Segments,
    max_range: float = np.inf,
    min_range: float = 0.0,
) -> Array:
    """Ranges (P, K), or (K,) for a (2,) origin, to the nearest segment; ``inf`` on a miss.

    Arguments as :func:`raycast_with_index`.
    """
    return raycast_with_index(origins, angles, segments, max_range, min_range)[0]


def raycast_circles(
    origins: Points2 | Array,
    angles: Array,
    centers: Points2,
    radii: Array | float,
    max_range: float = np.inf,
) -> Array:
    """Ranges (P, K), or (K,) for a (2,) origin, to the nearest of N circles; ``inf`` on a miss.

    Args:
        origins: (P, 2) or (2,) ray origins, metres, world frame.
        angles: (K,) or (P, K) ray directions, radians, world frame.
        centers: (N, 2) circle centres (people, poles), metres, world frame.
        radii: (N,) or scalar radii, metres.
        max_range: hits beyond it are misses.

    An origin inside a circle sees its far side.
    """
    origins, angles, single = _as_batch(origins, angles)
    centers = np.asarray(centers, dtype=float).reshape(-1, 2)
    radii = np.broadcast_to(np.asarray(radii, dtype=float), (centers.shape[0],))
    dx, dy = np.cos(angles)[:, :, None], np.sin(angles)[:, :, None]
    wx = (origins[:, 0:1] - centers[None, :, 0])[:, None, :]
    wy = (origins[:, 1:2] - centers[None, :, 1])[:, None, :]
    # |w + t d|^2 = r^2  ->  t^2 + 2 b t + c = 0 with b = w.d, c = |w|^2 - r^2.
    b = wx * dx + wy * dy
    c = wx * wx + wy * wy - radii[None, None, :] ** 2
    disc = b * b - c
    root = np.sqrt(np.maximum(disc, 0.0))
    near, far = -b - root, -b + root
    t = np.where(near > 0.0, near, far)
    t = np.where((disc >= 0.0) & (t > 0.0) & (t <= max_range), t, np.inf)
    ranges = t.min(axis=2) if centers.shape[0] else np.full(angles.shape, np.inf)
    return ranges[0] if single else ranges

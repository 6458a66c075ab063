"""The image window a measurement needs: where known points are expected, with a margin.

Rendering (and reading out) a camera image costs its pixel count: the simulator's renderer
fills 640 x 480 pixels in 100-160 ms, a 160 x 120 window in ~12 ms. The arm's servo needs
only the hand tag and the target's markers, whose positions it predicts from its own model
(the commanded configuration's forward kinematics, shifted by what the last measurement saw)
and the camera's pose: it asks for the window around them. A margin in metres at the
points' depth covers what the prediction can be off by; a measurement that does not find
the hand in the window asks for the whole image (the caller's fallback), so the window
costs speed only when it is wrong, never a measurement.
"""

from __future__ import annotations

import math

import numpy as np

from robocog.geometry import Array, Mat4

MIN_DEPTH_M = 0.05  # points closer to (or behind) the camera: the whole image
WHOLE_FRACTION = 0.5  # a window covering this much of the image is not worth cutting


def square_corners(world_T_square: Mat4, half_side: float) -> Array:
    """(4, 3) corners of a square of half side ``half_side`` (m) in its own xy plane,
    centred on its frame's origin, in the frame ``world_T_square`` is given in."""
    h = half_side
    local = np.array([[-h, h, 0.0, 1.0], [h, h, 0.0, 1.0], [h, -h, 0.0, 1.0], [-h, -h, 0.0, 1.0]])
    return (world_T_square @ local.T).T[:, :3]


def points_window(
    camera_points: Array, K: Array, width: int, height: int, margin_m: float
) -> tuple[int, int, int, int] | None:
    """Pixel window (u0, v0, u1, v1) -- columns u0..u1-1, rows v0..v1-1 -- around where
    ``camera_points`` (N, 3), metres in the camera's optical frame (z forward), project
    through ``K`` (3x3, pixels), ``margin_m`` around them at the nearest point's depth.

    None (read the whole image) when a point is not in front of the camera, the window
    would hold no pixel of the image, or it would cover more than WHOLE_FRACTION of it.
    """
    points = np.asarray(camera_points, dtype=float).reshape(-1, 3)
    if points.shape[0] == 0 or margin_m <= 0.0:
        return None
    depth = points[:, 2]
    if not np.all(np.isfinite(points)) or float(depth.min()) < MIN_DEPTH_M:
        return None
    pixels = (np.asarray(K, dtype=float) @ (points / depth[:, None]).T).T[:, :2]
    margin = max(K[0, 0], K[1, 1]) * margin_m / float(depth.min())
    u0 = max(0, math.floor(float(pixels[:, 0].min()) - margin))
    v0 = max(0, math.floor(float(pixels[:, 1].min()) - margin))
    u1 = min(width, math.ceil(float(pixels[:, 0].max()) + margin) + 1)
    v1 = min(height, math.ceil(float(pixels[:, 1].max()) + margin) + 1)
    if u1 - u0 < 1 or v1 - v0 < 1 or (u1 - u0) * (v1 - v0) > WHOLE_FRACTION * width * height:
        return None
    return (u0, v0, u1, v1)

"""A tag's pose from an RGBD image: its corners from the colour image, its plane from depth.

A small tag far away is a weak pose sensor for its range and its tilt: ``solvePnP`` on four
corners gets the range from the tag's apparent size (a tenth of a pixel on a 50-pixel tag is
a fifth of a percent, 1.5 mm at 0.75 m) and the tilt from the perspective foreshortening,
which is faint, with two nearly equally good answers (the planar flip). The head camera is an
RGBD camera: the depth of the pixels inside the tag says where its plane is, with thousands of
samples. So:

1. fit a plane to the depth pixels well inside the detected quadrilateral (least squares on the
   back-projected points, a few outliers at occluding edges rejected);
2. intersect the rays through the four detected corners with that plane: the tag's corners in
   3D, hence its centre, its normal and its in-plane rotation.

The PnP pose (``robocog.perception.tags.detect_tags``) stays the reference for the tag's orientation: the
refined pose is accepted only if its rotation is within ``max_disagreement_rad`` of one of PnP's
two flip solutions, which also settles the flip. Frames: the optical camera frame (z forward,
x right, y down), metres; the tag frame of :mod:`robocog.perception.tags`.
"""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import NDArray

from robocog.geometry import Mat4, make_transform

Array = NDArray[np.float64]

INNER_FRACTION = 0.7  # depth pixels are taken from this central fraction of the quadrilateral
MIN_DEPTH_PIXELS = 30


def _inside(corners: Array, shape: tuple[int, int]) -> tuple[Array, Array]:
    """Pixel coordinates (u, v) of the pixels inside the quadrilateral shrunk to INNER_FRACTION."""
    centre = corners.mean(axis=0)
    quad = centre + INNER_FRACTION * (corners - centre)
    mask = np.zeros(shape, dtype=np.uint8)
    cv2.fillConvexPoly(mask, np.round(quad).astype(np.int32), 1)
    v, u = np.nonzero(mask)
    return u.astype(float), v.astype(float)


def _rays(pixels: Array, K: Array) -> Array:
    """(N, 3) ray directions (z = 1) through pixels (N, 2)."""
    return np.column_stack(
        [(pixels[:, 0] - K[0, 2]) / K[0, 0], (pixels[:, 1] - K[1, 2]) / K[1, 1], np.ones(len(pixels))]
    )


def fit_plane(points: Array) -> tuple[Array, float] | None:
    """(unit normal n, offset d) with n . p = d for (N, 3) points, two passes of least squares
    (the second without the points farther than 3 sigma from the first plane)."""
    keep = np.ones(len(points), dtype=bool)
    for _ in range(2):
        if keep.sum() < MIN_DEPTH_PIXELS:
            return None
        chosen = points[keep]
        centroid = chosen.mean(axis=0)
        _, _, vt = np.linalg.svd(chosen - centroid, full_matrices=False)
        normal = vt[2]
        distance = (points - centroid) @ normal
        sigma = max(float(np.std(distance[keep])), 1e-5)
        keep = np.abs(distance) <= 3.0 * sigma
    return normal, float(normal @ centroid)


def refine_with_depth(
    corners: Array,
    depth_m: NDArray[np.float32],
    K: Array,
    pnp_pose: Mat4,
    max_disagreement_rad: float = 0.5,
) -> Mat4 | None:
    """camera_T_tag (4x4) from the tag's corners (4, 2) pixels and the depth image (H, W) m.

    corners: top-left, top-right, bottom-right, bottom-left (:class:`robocog.perception.tags.Detection`).
    pnp_pose: the PnP pose of the same tag. The two planar-flip solutions differ in the tilt
    of the normal, not in the direction of the tag's x axis in the image, so the depth pose
    is kept when its x axis is within ``max_disagreement_rad`` of PnP's (and its face turns
    to the camera), whichever flip PnP chose. None when there are too few depth pixels or no
    agreement (the caller keeps the PnP pose).
    """
    corners = np.asarray(corners, dtype=float)
    u, v = _inside(corners, depth_m.shape)
    if len(u) < MIN_DEPTH_PIXELS:
        return None
    z = depth_m[v.astype(int), u.astype(int)].astype(float)
    valid = np.isfinite(z) & (z > 0.0)
    if valid.sum() < MIN_DEPTH_PIXELS:
        return None
    rays = _rays(np.column_stack([u[valid], v[valid]]), K)
    plane = fit_plane(rays * z[valid, None])
    if plane is None:
        return None
    normal, offset = plane
    corner_rays = _rays(corners, K)
    along = corner_rays @ normal
    if np.any(np.abs(along) < 1e-9):
        return None
    points = corner_rays * (offset / along)[:, None]  # (4, 3): TL, TR, BR, BL
    x_axis = (points[1] - points[0]) + (points[2] - points[3])  # left to right
    y_axis = (points[0] - points[3]) + (points[1] - points[2])  # bottom to top
    z_axis = np.cross(x_axis, y_axis)
    z_axis /= np.linalg.norm(z_axis)
    x_axis -= (x_axis @ z_axis) * z_axis
    x_axis /= np.linalg.norm(x_axis)
    rotation = np.column_stack([x_axis, np.cross(z_axis, x_axis), z_axis])
    centre = points.mean(axis=0)
    if float(z_axis @ centre) >= 0.0:
        return None  # the face would turn away from the camera
    agreement = float(np.arccos(np.clip(x_axis @ np.asarray(pnp_pose)[:3, 0], -1.0, 1.0)))
    if agreement > max_disagreement_rad:
        return None
    return make_transform(rotation, centre)


"""The image window a measurement asks for (robocog/perception/roi.py)."""

from __future__ import annotations

import numpy as np

from robocog.geometry import make_transform
from robocog.perception.roi import points_window, square_corners

K = np.array([[415.7, 0.0, 320.0], [0.0, 415.7, 239.0], [0.0, 0.0, 1.0]])


def test_the_window_holds_the_points_with_the_margin_at_their_depth() -> None:
    corners = square_corners(make_transform(translation=np.array([0.05, -0.02, 0.6])), 0.02)
    window = points_window(corners, K, 640, 480, 0.03)
    assert window is not None
    u0, v0, u1, v1 = window
    pixels = (K @ (corners / corners[:, 2:3]).T).T[:, :2]
    margin = 415.7 * 0.03 / 0.6  # ~21 px
    assert u0 <= pixels[:, 0].min() - margin + 1 and u1 >= pixels[:, 0].max() + margin
    assert v0 <= pixels[:, 1].min() - margin + 1 and v1 >= pixels[:, 1].max() + margin
    assert (u1 - u0) < 2 * margin + 30 and (v1 - v0) < 2 * margin + 30  # and not much more


def test_no_window_behind_the_camera_too_wide_or_without_a_margin() -> None:
    ahead = square_corners(make_transform(translation=np.array([0.0, 0.0, 0.6])), 0.02)
    behind = square_corners(make_transform(translation=np.array([0.0, 0.0, -0.6])), 0.02)
    assert points_window(np.vstack([ahead, behind]), K, 640, 480, 0.03) is None
    assert points_window(ahead, K, 640, 480, 0.5) is None  # more than half the image
    assert points_window(ahead, K, 640, 480, 0.0) is None


def test_the_window_is_clipped_to_the_image() -> None:
    corner = square_corners(make_transform(translation=np.array([0.46, 0.33, 0.6])), 0.02)
    window = points_window(corner, K, 640, 480, 0.03)
    assert window is not None
    u0, v0, u1, v1 = window
    assert 0 <= u0 < u1 <= 640 and 0 <= v0 < v1 <= 480 and u1 == 640 and v1 == 480


def test_one_render_serves_a_tick_of_requests_with_the_union_of_their_windows() -> None:
    from sim.driver import _union_roi

    small = {"width": 640, "height": 480, "roi": [100, 100, 200, 180]}
    other = {"width": 640, "height": 480, "roi": [150, 50, 260, 120]}
    whole = {"width": 640, "height": 480}
    assert _union_roi([small, other], 640, 480) == (100, 50, 260, 180)
    assert _union_roi([small, whole], 640, 480) is None  # someone wants all of it
    assert _union_roi([{"roi": "no"}], 640, 480) is None
    assert _union_roi([{"width": 320, "height": 240}, small], 640, 480) == (100, 100, 200, 180)

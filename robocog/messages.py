"""The values actors exchange through the blackboard: small frozen records in SI units.

They are plain dataclasses (not pydantic) because they are created hundreds of times per
simulated second; arrays inside them are made read-only so a reader cannot change what a
writer committed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray


def frozen_array(values: object) -> NDArray[np.float64]:
    array = np.array(values, dtype=float)
    array.setflags(write=False)
    return array


@dataclass(frozen=True)
class Twist:
    """Base velocity in the robot frame: vx forward, vy left (m/s), wz counter-clockwise (rad/s)."""

    vx: float = 0.0
    vy: float = 0.0
    wz: float = 0.0


@dataclass(frozen=True)
class Scan:
    """A planar laser scan in the laser frame: ranges in metres (inf = no return)."""

    stamp: float
    ranges: NDArray[np.float64]
    angles: NDArray[np.float64]

    def points(self) -> NDArray[np.float64]:
        """(N, 3) returns in the laser frame, no-return rays dropped."""
        valid = np.isfinite(self.ranges)
        r, a = self.ranges[valid], self.angles[valid]
        return np.column_stack([r * np.cos(a), r * np.sin(a), np.zeros_like(r)])


@dataclass(frozen=True)
class PoseEstimate:
    """Planar pose (x, y, yaw) in the world frame with its 3x3 covariance."""

    stamp: float
    pose: NDArray[np.float64]
    cov: NDArray[np.float64]


@dataclass(frozen=True)
class CameraImage:
    """A rendered head-camera image with the pinhole intrinsics it was rendered with.

    ``roi``: (u0, v0, u1, v1) when only that window was read out (columns u0..u1-1, rows
    v0..v1-1; the rest black, depth inf), None for the whole image.
    """

    stamp: float
    rgb: NDArray[np.uint8]
    depth_m: NDArray[np.float32]
    K: NDArray[np.float64]  # 3x3 pinhole intrinsics, pixels
    roi: tuple[int, int, int, int] | None = None

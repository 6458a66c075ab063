"""The simulated world's sensors: odometry with the scenario's slip model, the 2D laser
(one batched ray test) and the head camera (rendered RGB and depth).
"""

from __future__ import annotations

import math

import numpy as np
import pybullet as pb
from numpy.typing import NDArray

from robocog.geometry import (
    invert_transform,
    relative2,
)

from sim.scene import (
    CAMERA_FAR,
    CAMERA_NEAR,
    CAMERA_OPTICAL_FRAME,
    LASER_LINK,
    WORLD_GROUP,
    camera_intrinsics,
)

Array = NDArray[np.float64]


class SensorsMixin:
    """Part of :class:`sim.world.SimWorld` (a mixin: it uses the world's pybullet client
    and bodies)."""

    def odometry_delta(self) -> tuple[float, float, float]:
        """(dx, dy, dyaw) of the base since the last call, in the robot frame at that call.

        The true relative motion plus seeded noise from ``robot.odometry_noise`` (all in
        metres and radians). With ``d`` the distance and ``|dyaw|`` the turn of this
        interval and ``u`` the unit direction of motion:

        * translation: ``(dx, dy) * (1 + bias_scale) + u * N(0, translation_per_m**2 * d)``;
        * rotation: ``dyaw * (1 + bias_scale) + N(0, rotation_per_rad**2 * |dyaw| +
          rotation_per_m**2 * d)``.

        Variances grow linearly with distance and turn, so the error after travelling
        ``D`` metres has std ``translation_per_m * sqrt(D)`` whatever the call rate (one
        metre gives exactly the configured std). All parameters zero: the exact motion.
        """
        now = self.true_pose()
        delta = relative2(self._odometry_pose, now)
        self._odometry_pose = now
        noise = self.robot_spec.odometry_noise
        dx, dy, dyaw = delta
        distance = math.hypot(dx, dy)
        turn = abs(dyaw)
        scale = 1.0 + noise.bias_scale
        dx, dy, dyaw = dx * scale, dy * scale, dyaw * scale
        translation_var = noise.translation_per_m**2 * distance
        if translation_var > 0.0:
            error = self.rng.normal(0.0, math.sqrt(translation_var))
            dx, dy = dx + error * delta[0] / distance, dy + error * delta[1] / distance
        rotation_var = noise.rotation_per_rad**2 * turn + noise.rotation_per_m**2 * distance
        if rotation_var > 0.0:
            dyaw += self.rng.normal(0.0, math.sqrt(rotation_var))
        return float(dx), float(dy), float(dyaw)

    # ---- laser ------------------------------------------------------------------------

    def _make_laser_angles(self) -> Array:
        laser = self.robot_spec.laser
        if laser.fov_deg >= 360.0:
            count = round(360.0 / laser.resolution_deg)
            return np.radians(-180.0 + laser.resolution_deg * np.arange(count))
        count = math.floor(laser.fov_deg / laser.resolution_deg + 1e-9) + 1
        return np.radians(-0.5 * laser.fov_deg + laser.resolution_deg * np.arange(count))

    @property
    def laser_angles(self) -> Array:
        """(K,) beam angles in the laser frame, radians, counter-clockwise from its x axis."""
        return self._laser_angles.copy()

    def scan(self) -> tuple[Array, Array]:
        """One laser scan: (ranges (K,) metres, angles (K,) radians) in ``laser_link``.

        Rays are cast in the laser's xy plane from its origin out to ``max_range_m``; they
        hit walls, boxes and people, never the robot (collision filter mask). A range gets
        Gaussian noise of ``noise_std_m``; a ray with no return, or whose noisy range falls
        below ``min_range_m`` or beyond ``max_range_m``, reads ``inf``.
        """
        laser = self.robot_spec.laser
        world_T_laser = self.true_link_pose(LASER_LINK)
        origin = world_T_laser[:3, 3]
        directions = self._laser_directions @ world_T_laser[:3, :3].T
        ends = origin + laser.max_range_m * directions
        starts = np.repeat(origin[None, :], len(ends), axis=0)
        # numpy arrays go in faster than lists; numThreads=0 lets bullet use every core
        hits = self._call(
            pb.rayTestBatch, starts, ends, numThreads=0, collisionFilterMask=WORLD_GROUP
        )
        fractions = np.array([hit[2] if hit[0] >= 0 else np.inf for hit in hits])
        ranges = fractions * laser.max_range_m
        if laser.noise_std_m > 0.0:
            ranges = ranges + self.rng.normal(0.0, laser.noise_std_m, ranges.shape)
        ranges[(ranges < laser.min_range_m) | (ranges > laser.max_range_m)] = np.inf
        return ranges, self._laser_angles.copy()

    # ---- camera -----------------------------------------------------------------------

    camera_intrinsics = staticmethod(camera_intrinsics)

    def render_camera(
        self, width: int = 640, height: int = 480, fov_deg: float = 60.0
    ) -> tuple[NDArray[np.uint8], NDArray[np.float32]]:
        """Render the head camera from ``camera_optical_frame`` (tiny renderer, no shadows).

        Returns (rgb (H, W, 3) uint8, depth (H, W) float32 metres along the optical axis,
        ``inf`` where nothing is within CAMERA_FAR). ``fov_deg`` is vertical; the matching
        K is :func:`camera_intrinsics` (width, height, fov_deg).
        """
        world_T_optical = self.true_link_pose(CAMERA_OPTICAL_FRAME)
        # OpenGL's camera looks down -z with y up: the optical frame turned about its x
        world_T_gl = world_T_optical @ np.diag([1.0, -1.0, -1.0, 1.0])
        view = invert_transform(world_T_gl).T.reshape(-1)  # column-major, as OpenGL
        projection = pb.computeProjectionMatrixFOV(fov_deg, width / height, CAMERA_NEAR, CAMERA_FAR)
        _, _, rgba, depth_buffer, _ = self._call(
            pb.getCameraImage,
            width,
            height,
            view.tolist(),
            projection,
            shadow=0,
            renderer=pb.ER_TINY_RENDERER,
            flags=pb.ER_NO_SEGMENTATION_MASK,
        )
        rgb = np.asarray(rgba, dtype=np.uint8).reshape(height, width, 4)[:, :, :3].copy()
        buffer = np.asarray(depth_buffer, dtype=np.float64).reshape(height, width)
        depth = CAMERA_FAR * CAMERA_NEAR / (CAMERA_FAR - (CAMERA_FAR - CAMERA_NEAR) * buffer)
        depth[buffer >= 1.0 - 1e-7] = np.inf
        return rgb, depth.astype(np.float32)

    # ---- people -----------------------------------------------------------------------

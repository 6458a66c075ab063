"""CGR, Corrective Gradient Refinement localization (Biswas, Coltin, Veloso, IROS 2011).

A particle filter over the planar base pose whose map is a list of 2D line segments. What
makes it cheap, and why this module is shaped the way it is:

* **Analytic observation model.** Each laser ray is matched to the map line it is expected
  to hit, by an exact ray/segment intersection from the particle's own pose (nearest hit
  wins, which is how occlusion is handled). The residual of a ray is the perpendicular
  distance from the observed point to that line; it is differentiable in the pose.
* **Shared visibility.** As in CGR, the set of lines that can be seen is computed once per
  update -- by ray casting the whole map from the weighted mean pose and from the particles
  farthest from it -- and every particle then ray casts against that short list only. This
  keeps the (particles x rays x segments) block small (see :mod:`robocog.localization.raycast`).
  On a building's map (thousands of lines) that one cast walks a uniform grid of the
  segments (:class:`robocog.mapping.segment_grid.SegmentGrid`), so it costs what the cells
  the rays cross hold, not the whole map.
* **Corrective gradient refinement.** Before weighting, every particle takes a few damped
  Gauss-Newton steps on the robust sum of squared point-to-line residuals, with the
  analytic Jacobian. The proposal then sits near the likelihood peak, so a few tens of
  particles do the work of hundreds.
* **Robust to what is not in the map.** People and unmodeled boxes are in the laser. Each
  ray's likelihood is a mixture of a Gaussian on the residual and a uniform outlier term;
  the refinement weights each ray by the same mixture's inlier responsibility (an EM step),
  at a scale set per particle from the median residual (between ``sigma_m`` and
  ``refine_sigma_max_m``): a particle far off still feels a gradient, while one already on
  the map keeps the tight scale and is not pulled by people standing a few decimetres
  in front of a wall.
* **Correlated rays.** Neighbouring rays are not independent (map error, people), so the
  scan's log-likelihood is scaled to count as ``effective_rays`` independent rays; without
  this the weights collapse onto one particle every update.

Poses are ``(x, y, yaw)`` of the robot base in the world, metres and radians, yaw wrapped
to (-pi, pi]. The laser sits at ``base_T_laser`` in the base frame. No I/O, no clocks: the
localizer actor feeds odometry and scans in and reads the estimate out.

Long: one algorithm (predict, refine, update, resample) over one particle layout, with the
vectorised kernels its profile asked for; split, each part would need the whole layout.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from robocog.geometry import Array, Pose2, Segments, box_segments, wrap_angle
from robocog.localization.raycast import IntArray, raycast, raycast_with_index
from robocog.mapping.segment_grid import SegmentGrid

INDEX_MIN_SEGMENTS = 400
"""Maps with more segments than this find the visible lines through a :class:`SegmentGrid`
(cost: the cells the rays cross); smaller ones are cheaper cast against whole."""

__all__ = [
    "CGRConfig",
    "CGRFilter",
    "UpdateResult",
    "raycast",
    "raycast_with_index",
    "wall_faces",
]


@dataclass(frozen=True)
class CGRConfig:
    """Tuning of :class:`CGRFilter`. Distances in metres, angles in radians.

    Observation model:
        sigma_m: standard deviation of one ray's point-to-line residual.
        outlier_weight: prior probability that a ray hit something not in the map.
        outlier_window_m: the outlier term is uniform over a residual window this wide.
        effective_rays: the scan's log-likelihood counts as this many independent rays.
        min_range_m, max_range_m: returns outside this interval are ignored.
        ray_stride: use every n-th ray of the scan.
    Refinement (gradient steps on each particle before weighting):
        refine, refine_iterations: whether, and how many Gauss-Newton steps per update.
        refine_step: fraction of the Gauss-Newton step taken.
        refine_sigma_max_m: widest residual scale of a step; each step uses 1.48 x the
            particle's median absolute residual, clipped to [sigma_m, refine_sigma_max_m].
        refine_damping: Levenberg damping added to the Gauss-Newton matrix's diagonal, per
            unit of inlier weight; keeps unobservable directions (a corridor's axis) still.
        refine_max_translation_m, refine_max_rotation_rad: clamp on one step.
        refine_min_inliers: a particle whose rays are explained by the map (inlier weight)
            less than this fraction does not move: with the laser mostly blocked (a person
            right in front) the few remaining rays would drag it anywhere.
    Motion model (standard deviations of the odometry increment's error):
        rot_per_rad, rot_per_m: yaw error per radian turned and per metre travelled.
        trans_per_m, trans_per_rad: x and y error per metre travelled and per radian turned.
    Resampling and visibility:
        resample_threshold: resample (low variance) when ESS < this fraction of particles.
        visibility_particles: besides the mean, how many of the particles farthest from it
            ray cast the whole map to build the shared list of visible lines ...
        visibility_spread: ... counting only those farther than this from the mean (metres,
            plus radians of yaw), so a converged filter casts the whole map once.
    """

    particles: int = 30
    ray_stride: int = 6
    min_range_m: float = 0.05
    max_range_m: float = 10.0
    sigma_m: float = 0.05
    outlier_weight: float = 0.2
    outlier_window_m: float = 2.0
    effective_rays: float = 12.0
    refine: bool = True
    refine_iterations: int = 5
    refine_step: float = 1.0
    refine_sigma_max_m: float = 0.25
    refine_damping: float = 1e-3
    refine_max_translation_m: float = 0.1
    refine_max_rotation_rad: float = 0.05
    refine_min_inliers: float = 0.3
    rot_per_rad: float = 0.1
    rot_per_m: float = 0.05
    trans_per_m: float = 0.1
    trans_per_rad: float = 0.05
    resample_threshold: float = 0.5
    visibility_particles: int = 4
    visibility_spread: float = 0.1

    def __post_init__(self) -> None:
        if self.particles < 1:
            raise ValueError(f"particles must be >= 1, got {self.particles}")
        if self.ray_stride < 1:
            raise ValueError(f"ray_stride must be >= 1, got {self.ray_stride}")
        if self.sigma_m <= 0.0 or self.outlier_window_m <= 0.0:
            raise ValueError("sigma_m and outlier_window_m must be positive")
        if not 0.0 <= self.outlier_weight < 1.0:
            raise ValueError(f"outlier_weight must be in [0, 1), got {self.outlier_weight}")
        if self.refine_iterations < 0:
            raise ValueError(f"refine_iterations must be >= 0, got {self.refine_iterations}")
        if not 0.0 <= self.resample_threshold <= 1.0:
            raise ValueError(f"resample_threshold must be in [0, 1], got {self.resample_threshold}")


@dataclass(frozen=True)
class UpdateResult:
    """What one observation update produced.

    mean: (3,) x, y, yaw of the base in the world, metres and radians.
    cov: (3, 3) weighted particle covariance (yaw deviations wrapped around the mean).
    log_likelihood_mean: weight-averaged, per-ray mean log-likelihood (log density in
        1/m) of the scan at the refined particles, NaN when no ray was usable. A perfect
        match scores log((1 - outlier_weight) / (sqrt(2 pi) sigma_m)), 1.85 by default; an
        unexplained ray log(outlier_weight / outlier_window_m), -2.30; a drop signals trouble.
    inlier_fraction: weight-averaged fraction of usable rays the map explains.
    ess: effective sample size of the weights before any resampling, in particles.
    rays_used: rays with a valid return that entered the update.
    resampled: whether the particles were resampled.
    """

    mean: Pose2
    cov: Array
    log_likelihood_mean: float
    inlier_fraction: float
    ess: float
    rays_used: int
    resampled: bool


@dataclass(frozen=True)
class _Association:
    """Per particle and ray: whether a visible line is expected, and that line n . p = c."""

    hit: NDArray[np.bool_]  # (P, N)
    normal: Array  # (P, N, 2) unit normal of the line, world frame
    offset: Array  # (P, N) c, metres


class CGRFilter:
    """Particle filter with corrective gradient refinement on a line-segment map.

    Args:
        segments: (M, 4) map lines x1, y1, x2, y2, metres, world frame.
        base_T_laser: (3,) planar pose of the laser in the base frame, metres and radians.
        config: tuning.
        rng: the only source of randomness (motion noise, resampling).

    Call :meth:`reset` before :meth:`predict` or :meth:`update`.
    """

    def __init__(
        self,
        segments: Segments,
        base_T_laser: Pose2,
        config: CGRConfig,
        rng: np.random.Generator,
    ) -> None:
        segments = np.asarray(segments, dtype=float).reshape(-1, 4)
        direction = segments[:, 2:4] - segments[:, 0:2]
        length = np.linalg.norm(direction, axis=1)
        self._segments: Segments = segments[length > 1e-9]
        if self._segments.shape[0] == 0:
            raise ValueError("the map has no segment of non-zero length")
        unit = direction[length > 1e-9] / length[length > 1e-9, None]
        self._normals = np.column_stack([-unit[:, 1], unit[:, 0]])
        self._offsets = np.sum(self._normals * self._segments[:, 0:2], axis=1)
        self._index = (
            SegmentGrid(self._segments, cell_m=1.0)
            if self._segments.shape[0] > INDEX_MIN_SEGMENTS
            else None
        )
        self._base_T_laser = np.asarray(base_T_laser, dtype=float).reshape(3)
        self.config = config
        self._rng = rng
        self._particles: Array | None = None
        self._weights = np.full(config.particles, 1.0 / config.particles)

    @property
    def particles(self) -> Array:
        """(P, 3) particle poses x, y, yaw, metres and radians, world frame."""
        return self._require_particles().copy()

    @property
    def weights(self) -> Array:
        """(P,) normalised particle weights."""
        return self._weights.copy()

    @property
    def segments(self) -> Segments:
        """(M, 4) the map lines in use (zero-length segments dropped)."""
        return self._segments.copy()

    def reset(self, pose: Pose2, cov: Array) -> None:
        """Seed the particles from a Gaussian around ``pose`` (3,) with covariance (3, 3)."""
        pose = np.asarray(pose, dtype=float).reshape(3)
        cov = np.asarray(cov, dtype=float).reshape(3, 3)
        count = self.config.particles
        particles = self._rng.multivariate_normal(pose, cov, size=count, method="eigh")
        particles[:, 2] = wrap_angle(particles[:, 2])
        self._particles = particles
        self._weights = np.full(count, 1.0 / count)

    def predict(self, odom_delta: Pose2) -> None:
        """Move every particle by a noisy sample of the odometry increment.

        Args:
            odom_delta: (3,) motion since the last predict, in the robot base frame at the
                start of the motion (x forward, y left, yaw), metres and radians.
        """
        particles = self._require_particles()
        delta = np.asarray(odom_delta, dtype=float).reshape(3)
        config = self.config
        travelled = float(np.hypot(delta[0], delta[1]))
        turned = abs(float(wrap_angle(delta[2])))
        std_xy = config.trans_per_m * travelled + config.trans_per_rad * turned
        std_yaw = config.rot_per_rad * turned + config.rot_per_m * travelled
        std = np.array([std_xy, std_xy, std_yaw])
        noisy = delta + self._rng.standard_normal((particles.shape[0], 3)) * std
        cos, sin = np.cos(particles[:, 2]), np.sin(particles[:, 2])
        moved = np.empty_like(particles)
        moved[:, 0] = particles[:, 0] + cos * noisy[:, 0] - sin * noisy[:, 1]
        moved[:, 1] = particles[:, 1] + sin * noisy[:, 0] + cos * noisy[:, 1]
        moved[:, 2] = wrap_angle(particles[:, 2] + noisy[:, 2])
        self._particles = moved

    def update(self, ranges: Array, angles: Array) -> UpdateResult:
        """Refine, weight and (when the weights degenerate) resample on one laser scan.

        Args:
            ranges: (K,) measured ranges, metres; NaN or inf for no return.
            angles: (K,) ray angles in the laser frame, radians.
        """
        particles = self._require_particles()
        config = self.config
        points_base = self._scan_points_in_base(ranges, angles)
        if points_base.shape[0] == 0:
            mean, cov = self.estimate()
            ess = _effective_sample_size(self._weights)
            return UpdateResult(mean, cov, float("nan"), 0.0, ess, 0, False)

        visible = self._visible_segments(points_base)
        if config.refine:
            particles = self._refine(particles, points_base, visible)
            self._particles = particles
        association = self._associate(particles, points_base, visible)
        residual, _ = self._residuals(particles, points_base, association)
        log_like, inlier = self._ray_log_likelihood(residual, association.hit, config.sigma_m)
        scan_log_like = log_like.sum(axis=1)
        gamma = min(1.0, config.effective_rays / points_base.shape[0])
        log_weights = np.log(np.maximum(self._weights, 1e-300)) + gamma * scan_log_like
        weights = np.exp(log_weights - log_weights.max())
        weights /= weights.sum()
        self._weights = weights
        ess = _effective_sample_size(weights)
        log_like_mean = float(weights @ scan_log_like) / points_base.shape[0]
        inlier_fraction = float(weights @ inlier.mean(axis=1))
        resampled = ess < config.resample_threshold * weights.shape[0]
        if resampled:
            self._resample()
        mean, cov = self.estimate()
        return UpdateResult(
            mean, cov, log_like_mean, inlier_fraction, ess, points_base.shape[0], resampled
        )

    def estimate(self) -> tuple[Pose2, Array]:
        """Weighted mean (3,) with circular mean for yaw, and covariance (3, 3)."""
        particles = self._require_particles()
        weights = self._weights
        yaw = wrap_angle(
            np.arctan2(weights @ np.sin(particles[:, 2]), weights @ np.cos(particles[:, 2]))
        )
        mean = np.array([weights @ particles[:, 0], weights @ particles[:, 1], yaw])
        deviation = particles - mean
        deviation[:, 2] = wrap_angle(deviation[:, 2])
        cov = (deviation * weights[:, None]).T @ deviation
        return mean, 0.5 * (cov + cov.T)

    # -- observation model -------------------------------------------------------------

    def _require_particles(self) -> Array:
        if self._particles is None:
            raise RuntimeError("CGRFilter.reset(pose, cov) must be called first")
        return self._particles

    def _scan_points_in_base(self, ranges: Array, angles: Array) -> Array:
        """(N, 3) usable rays of the strided scan: end point x, y and direction, base frame."""
        ranges = np.asarray(ranges, dtype=float).reshape(-1)
        angles = np.asarray(angles, dtype=float).reshape(-1)
        if ranges.shape != angles.shape:
            raise ValueError(f"ranges {ranges.shape} and angles {angles.shape} differ in shape")
        config = self.config
        ranges, angles = ranges[:: config.ray_stride], angles[:: config.ray_stride]
        with np.errstate(invalid="ignore"):
            usable = np.isfinite(ranges) & (ranges >= config.min_range_m)
            usable &= ranges <= config.max_range_m
        ranges, angles = ranges[usable], angles[usable]
        lx, ly, lyaw = self._base_T_laser
        direction = angles + lyaw
        return np.column_stack(
            [lx + ranges * np.cos(direction), ly + ranges * np.sin(direction), direction]
        )

    def _laser_rays(self, poses: Array, points_base: Array) -> tuple[Array, Array]:
        """World laser origins (P, 2) and world ray angles (P, N) for base poses (P, 3)."""
        lx, ly, _ = self._base_T_laser
        cos, sin = np.cos(poses[:, 2]), np.sin(poses[:, 2])
        origins = np.column_stack(
            [poses[:, 0] + cos * lx - sin * ly, poses[:, 1] + sin * lx + cos * ly]
        )
        return origins, poses[:, 2:3] + points_base[None, :, 2]

    def _visible_segments(self, points_base: Array) -> IntArray:
        """Indices of the map lines hit from the mean pose or the outermost particles."""
        particles = self._require_particles()
        mean, _ = self.estimate()
        poses = mean[None, :]
        extra = min(self.config.visibility_particles, particles.shape[0])
        if extra > 0:
            # Distance from the mean, a radian of yaw counted as a metre.
            spread = np.hypot(particles[:, 0] - mean[0], particles[:, 1] - mean[1])
            spread += np.abs(wrap_angle(particles[:, 2] - mean[2]))
            farthest = np.argpartition(-spread, extra - 1)[:extra]
            farthest = farthest[spread[farthest] > self.config.visibility_spread]
            poses = np.vstack([poses, particles[farthest]])
        origins, angles = self._laser_rays(poses, points_base)
        reach = self.config.max_range_m + 1.0
        if self._index is not None:
            _, index = self._index.raycast(
                np.repeat(origins, angles.shape[1], axis=0), angles.ravel(), max_range=reach
            )
        else:
            _, index = raycast_with_index(origins, angles, self._segments, max_range=reach)
        visible = np.unique(index)
        return visible[visible >= 0]

    def _associate(self, poses: Array, points_base: Array, visible: IntArray) -> _Association:
        """Match each ray of each pose (P, 3) to the visible line it is expected to hit."""
        origins, angles = self._laser_rays(poses, points_base)
        _, local = raycast_with_index(
            origins, angles, self._segments[visible], max_range=self.config.max_range_m + 1.0
        )
        hit = local >= 0
        line = visible[np.where(hit, local, 0)]
        return _Association(hit, self._normals[line], self._offsets[line])

    @staticmethod
    def _residuals(
        poses: Array, points_base: Array, association: _Association
    ) -> tuple[Array, Array]:
        """Point-to-line residuals (P, N), metres, and their Jacobian (P, N, 3) in the pose.

        The residual is n . (t + R(yaw) p) - c for the ray's end point p in the base frame;
        its derivative in yaw is n . (-oy, ox) with o = R(yaw) p. Zero where no line is hit.
        """
        cos, sin = np.cos(poses[:, 2:3]), np.sin(poses[:, 2:3])
        px, py = points_base[None, :, 0], points_base[None, :, 1]
        offset_x, offset_y = cos * px - sin * py, sin * px + cos * py
        nx, ny = association.normal[..., 0], association.normal[..., 1]
        residual = (
            nx * (poses[:, 0:1] + offset_x) + ny * (poses[:, 1:2] + offset_y) - association.offset
        )
        residual = np.where(association.hit, residual, 0.0)
        jacobian = np.stack([nx, ny, ny * offset_x - nx * offset_y], axis=-1)
        return residual, jacobian

    def _ray_log_likelihood(
        self, residual: Array, hit: NDArray[np.bool_], sigma: float | Array
    ) -> tuple[Array, Array]:
        """Per-ray mixture log-likelihood (P, N) and inlier responsibility (P, N).

        A ray with no expected line is explained by the outlier term alone.
        """
        inlier_density, total = self._densities(residual, hit, sigma)
        return np.log(np.maximum(total, 1e-300)), inlier_density / total

    def _inlier_weight(self, residual: Array, hit: NDArray[np.bool_], sigma: Array) -> Array:
        """The inlier responsibility of :meth:`_ray_log_likelihood` alone (no logarithm)."""
        return np.divide(*self._densities(residual, hit, sigma))

    def _densities(self, residual: Array, hit: NDArray[np.bool_], sigma: Any) -> tuple[Array, ...]:
        """The mixture's inlier and total density (P, N), 1/m; ``sigma`` m, broadcastable."""
        config = self.config
        gauss = np.exp(-0.5 * (residual / sigma) ** 2) / (np.sqrt(2.0 * np.pi) * sigma)
        inlier_density = np.where(hit, (1.0 - config.outlier_weight) * gauss, 0.0)
        return inlier_density, inlier_density + config.outlier_weight / config.outlier_window_m

    # -- refinement --------------------------------------------------------------------

    def _refine(self, particles: Array, points_base: Array, visible: IntArray) -> Array:
        """Damped Gauss-Newton steps on each particle, lines matched once at the start.

        Each step weights a ray by its inlier responsibility under the observation mixture,
        at the particle's robust residual scale (iteratively reweighted least squares).
        """
        config = self.config
        association = self._associate(particles, points_base, visible)
        refined = particles.copy()
        for _ in range(config.refine_iterations):
            residual, jacobian = self._residuals(refined, points_base, association)
            # Robust scale per particle: the residuals' median absolute value (a ray with
            # no line counts as infinitely far), between sigma_m and the widest allowed.
            spread = _row_median(np.where(association.hit, np.abs(residual), np.inf))
            sigma = np.clip(1.4826 * spread, config.sigma_m, config.refine_sigma_max_m)
            weight = self._inlier_weight(residual, association.hit, sigma[:, None])
            weighted_jacobian_t = (jacobian * weight[..., None]).transpose(0, 2, 1)
            hessian = weighted_jacobian_t @ jacobian
            gradient = (weighted_jacobian_t @ residual[..., None])[..., 0]
            damping = config.refine_damping * weight.sum(axis=1) + 1e-9
            hessian += damping[:, None, None] * np.eye(3)
            newton = np.linalg.solve(hessian, gradient[..., None])[..., 0]
            step = self._clamp_step(-config.refine_step * np.asarray(newton, dtype=float))
            step[weight.sum(axis=1) < config.refine_min_inliers * points_base.shape[0]] = 0.0
            refined[:, 0:2] += step[:, 0:2]
            refined[:, 2] = wrap_angle(refined[:, 2] + step[:, 2])
        return refined

    def _clamp_step(self, step: Array) -> Array:
        """Scale the translation to at most the clamp, and clip the rotation."""
        config = self.config
        translation = np.hypot(step[:, 0], step[:, 1])
        scale = np.minimum(1.0, config.refine_max_translation_m / np.maximum(translation, 1e-12))
        step[:, 0:2] *= scale[:, None]
        limit = config.refine_max_rotation_rad
        step[:, 2] = np.clip(step[:, 2], -limit, limit)
        return step

    def _resample(self) -> None:
        """Low-variance (systematic) resampling to equal weights."""
        particles = self._require_particles()
        count = particles.shape[0]
        positions = (self._rng.random() + np.arange(count)) / count
        index = np.searchsorted(np.cumsum(self._weights), positions)
        self._particles = particles[np.minimum(index, count - 1)].copy()
        self._weights = np.full(count, 1.0 / count)


def wall_faces(segments: Segments, thickness_m: float) -> Segments:
    """The laser-visible outline (4M, 4) of walls built as boxes centred on their segments.

    A scenario gives a wall as its centre line and the simulator builds it ``thickness_m``
    thick (length unchanged), so the laser sees faces ``thickness_m / 2`` either side of
    the line. Pass the result as the filter's map to remove that systematic offset.

    Args:
        segments: (M, 4) wall centre lines x1, y1, x2, y2, metres, world frame.
        thickness_m: wall thickness, metres.
    """
    segments = np.asarray(segments, dtype=float).reshape(-1, 4)
    start, end = segments[:, 0:2], segments[:, 2:4]
    length = np.linalg.norm(end - start, axis=1)
    yaw = np.arctan2(end[:, 1] - start[:, 1], end[:, 0] - start[:, 0])
    faces = [
        box_segments(0.5 * (a + b), np.array([size, thickness_m]), float(angle))
        for a, b, size, angle in zip(start, end, length, yaw, strict=True)
    ]
    return np.vstack(faces) if faces else np.zeros((0, 4))


def _row_median(values: Array) -> Array:
    """``np.median(values, axis=1)`` of (P, N) without NaN: the same floats, one partition."""
    count = values.shape[1]
    middle = count // 2
    if count % 2:
        return np.partition(values, middle, axis=1)[:, middle]
    part = np.partition(values, (middle - 1, middle), axis=1)
    return (part[:, middle - 1] + part[:, middle]) / 2.0


def _effective_sample_size(weights: Array) -> float:
    return float(1.0 / np.sum(weights * weights))

"""The localizer's arithmetic: odometry propagation, fusion with CGR, and the lost detector.

The paper's Localizer receives poses with their uncertainty from the base (odometry) and
from CGR, and combines them "with an empirically obtained threshold over the variance".
Here that threshold is kept as a gate (a CGR estimate whose particle spread is wider than
``max_fusion_std_m`` is not used) and the combination itself is covariance weighted: the
belief is a planar Gaussian, propagated by odometry increments with the odometry's own
slip model (first-order, as an EKF predict) and corrected by CGR's estimate as a direct
measurement of the pose, weighted by the two covariances (an EKF update with H = I).
CGR's particle covariance collapses to millimetres once every particle is refined onto
the same optimum, which says more about the refinement than about the pose, so it is
floored (``min_std``) and inflated when the scan is poorly explained by the map (people,
boxes in front of the laser).

:class:`LocalizationMonitor` turns CGR's per-update quality into a state the rest of the
robot can act on: ``converging`` until corrections stay small, ``tracking``, and ``lost``
after a sustained collapse of the likelihood (few rays explained) or blow-up of the spread;
each change is returned so the actor can post an event.

Poses are (x, y, yaw) in the world frame, metres and radians; covariances 3x3 in the same
order. Pure numpy, no clocks: times are sim seconds passed in.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from robocog.geometry import Array, Pose2, compose2, relative2, wrap_angle


@dataclass(frozen=True)
class OdometryModel:
    """Standard deviations of an odometry increment's error, as the scenario specifies them.

    translation_per_m: std (m) of the distance travelled, per sqrt(metre) travelled.
    rotation_per_rad: std (rad) of the heading change, per sqrt(radian) turned.
    rotation_per_m: std (rad) of the heading change, per sqrt(metre) travelled.
    inflation: every variance is multiplied by this (margin for unmodelled slip and bias).
    """

    translation_per_m: float = 0.02
    rotation_per_rad: float = 0.02
    rotation_per_m: float = 0.005
    inflation: float = 4.0

    def covariance(self, delta: Pose2) -> Array:
        """3x3 covariance, robot frame at the start of the motion, of increment (3,)."""
        distance = float(np.hypot(delta[0], delta[1]))
        turn = abs(float(wrap_angle(delta[2])))
        translation = self.translation_per_m**2 * distance + 1e-8
        rotation = self.rotation_per_rad**2 * turn + self.rotation_per_m**2 * distance + 1e-8
        return self.inflation * np.diag([translation, translation, rotation])


@dataclass
class Gaussian2:
    """A planar pose estimate: mean (3,) and covariance (3, 3)."""

    mean: Pose2
    cov: Array

    def copy(self) -> Gaussian2:
        return Gaussian2(self.mean.copy(), self.cov.copy())

    @property
    def position_std(self) -> float:
        """Standard deviation, metres, along the worst direction in the plane."""
        return float(np.sqrt(max(np.linalg.eigvalsh(self.cov[:2, :2]).max(), 0.0)))

    @property
    def yaw_std(self) -> float:
        return float(np.sqrt(max(self.cov[2, 2], 0.0)))


def propagate(belief: Gaussian2, delta: Pose2, model: OdometryModel) -> Gaussian2:
    """The belief moved by an odometry increment (3,), robot frame, with grown covariance."""
    yaw = belief.mean[2]
    c, s = np.cos(yaw), np.sin(yaw)
    jacobian_pose = np.array(
        [
            [1.0, 0.0, -s * delta[0] - c * delta[1]],
            [0.0, 1.0, c * delta[0] - s * delta[1]],
            [0.0, 0.0, 1.0],
        ]
    )
    rotation = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    cov = jacobian_pose @ belief.cov @ jacobian_pose.T
    cov += rotation @ model.covariance(delta) @ rotation.T
    return Gaussian2(compose2(belief.mean, delta), 0.5 * (cov + cov.T))


def innovation(belief: Gaussian2, measurement: Pose2) -> Array:
    """measurement - belief mean (3,), yaw wrapped."""
    difference = np.asarray(measurement, dtype=float) - belief.mean
    difference[2] = wrap_angle(difference[2])
    return difference


def fuse(belief: Gaussian2, measurement: Pose2, measurement_cov: Array) -> Gaussian2:
    """Covariance-weighted combination of the belief with a direct pose measurement."""
    gain = belief.cov @ np.linalg.inv(belief.cov + measurement_cov)
    mean = belief.mean + gain @ innovation(belief, measurement)
    mean[2] = wrap_angle(mean[2])
    cov = (np.eye(3) - gain) @ belief.cov
    return Gaussian2(mean, 0.5 * (cov + cov.T))


def mahalanobis2(belief: Gaussian2, measurement: Pose2, measurement_cov: Array) -> float:
    """Squared Mahalanobis distance of the measurement from the belief (3 DOF)."""
    difference = innovation(belief, measurement)
    return float(difference @ np.linalg.solve(belief.cov + measurement_cov, difference))


def measurement_covariance(
    cgr_cov: Array, inlier_fraction: float, min_std: tuple[float, float]
) -> Array:
    """CGR's covariance (3, 3), floored at ``min_std`` (m, rad), inflated by 1 / inliers."""
    floor = np.diag([min_std[0] ** 2, min_std[0] ** 2, min_std[1] ** 2])
    cov = np.asarray(cgr_cov, dtype=float) + floor
    return 0.5 * (cov + cov.T) / max(inlier_fraction, 0.1) ** 2


class OdometryHistory:
    """Recent odometry poses by sim time, to read the odometry at a scan's stamp."""

    def __init__(self, horizon_s: float = 2.0) -> None:
        self.horizon_s = horizon_s
        self._stamps: list[float] = []
        self._poses: list[Pose2] = []

    def add(self, stamp: float, pose: Pose2) -> None:
        if self._stamps and stamp <= self._stamps[-1]:
            self._poses[-1] = np.asarray(pose, dtype=float)
            self._stamps[-1] = max(stamp, self._stamps[-1])
            return
        self._stamps.append(float(stamp))
        self._poses.append(np.asarray(pose, dtype=float))
        while len(self._stamps) > 2 and self._stamps[0] < stamp - self.horizon_s:
            del self._stamps[0], self._poses[0]

    def at(self, stamp: float) -> Pose2 | None:
        """Odometry (3,) at ``stamp``, interpolated; None if outside the history."""
        stamps = self._stamps
        if not stamps or stamp < stamps[0] - 1e-9 or stamp > stamps[-1] + 1e-9:
            return None
        index = int(np.searchsorted(stamps, stamp))
        if index < len(stamps) and abs(stamps[index] - stamp) < 1e-9:
            return self._poses[index].copy()
        if index == 0:
            return self._poses[0].copy()
        t0, t1 = stamps[index - 1], stamps[index]
        fraction = (stamp - t0) / (t1 - t0)
        step = relative2(self._poses[index - 1], self._poses[index])
        return compose2(self._poses[index - 1], fraction * step)


@dataclass(frozen=True)
class MonitorConfig:
    """Thresholds of :class:`LocalizationMonitor`; metres, radians, sim seconds.

    converged_innovation_m: an update whose correction is below this counts toward
        convergence; ``converged_updates`` such updates in a row mean converged.
    min_inlier_fraction: below this fraction of rays explained, an update is bad ...
    lost_std_m: ... and also when CGR's particle spread exceeds this.
    lost_after_s: bad updates for this long, with no good one in between, mean lost.
    recovered_updates: good updates in a row that end a lost (or converging) spell.
    blind_max_m: while tracking, a scan that explains too little but contradicts nothing (the
        walls hidden by a box and a person right in front) is no evidence against the belief:
        the belief coasts on odometry instead, until the robot has moved this far (metres of
        travel, a radian of turning counting as ``BLIND_TURN_M``) without a good update.
    """

    converged_innovation_m: float = 0.02
    converged_updates: int = 5
    min_inlier_fraction: float = 0.25
    lost_std_m: float = 0.5
    lost_after_s: float = 1.5
    recovered_updates: int = 5
    blind_max_m: float = 1.0


BLIND_TURN_M = 0.3  # a radian of turning wears odometry like this much travel (metres)


CONVERGING, TRACKING, LOST = "converging", "tracking", "lost"


class LocalizationMonitor:
    """Convergence and loss of the localization, from CGR's quality per update."""

    def __init__(self, config: MonitorConfig | None = None, state: str = CONVERGING) -> None:
        self.config = config or MonitorConfig()
        self.state = state
        self._good_in_row = 0
        self._bad_since: float | None = None
        self.lost_count = 0
        self.converged_at: float | None = None
        self.last_reason = ""
        self.blind = False  # the last update was coasted over (occluded, nothing contradicted)
        self.blind_travel_m = 0.0
        self.blind_updates = 0

    @property
    def confident(self) -> bool:
        """Whether the belief may be acted on (the robot may drive)."""
        return self.state == TRACKING

    def update(
        self,
        now: float,
        inlier_fraction: float,
        spread_m: float,
        correction_m: float,
        consistent: bool = True,
        occluded: bool = False,
        moved_m: float = 0.0,
    ) -> str | None:
        """Feed one CGR update's quality; returns the new state when it changes, else None.

        inlier_fraction: share of rays the map explains (NaN counts as 0). spread_m: CGR's
        particle position std. correction_m: how far the fused update moved the belief.
        consistent: whether the scan, ray cast from the belief, agrees with the map (see
        :func:`robocog.localization.global_search.scan_consistency`). An inconsistent scan
        never lets the state become ``tracking``; once the localization has converged it
        counts as a bad update, and while tracking it drops the state to ``converging`` at
        once: the belief is not acted on while the scan contradicts it.

        occluded: the scan's unexplained rays end short of the map's walls and none sees
        through one. A bad update that is occluded, while tracking, is coasted over (see
        ``blind_max_m``; ``moved_m`` is the odometry travel since the last update): the state
        stays and :attr:`blind` tells the caller not to fuse this update.
        """
        cfg = self.config
        explained = inlier_fraction if np.isfinite(inlier_fraction) else 0.0
        collapsed = explained < cfg.min_inlier_fraction or spread_m > cfg.lost_std_m
        bad = collapsed or (not consistent and self.converged_at is not None)
        settled = not collapsed and consistent and correction_m < cfg.converged_innovation_m
        self.blind = False
        if bad and occluded and self.state == TRACKING:
            if self.blind_travel_m + moved_m <= cfg.blind_max_m:
                self.blind_travel_m += moved_m
                self.blind = True
                self.blind_updates += 1
                return None
        if not bad:
            self.blind_travel_m = 0.0
        if bad:
            self._good_in_row = 0
            if self._bad_since is None:
                self._bad_since = now
            if self.state != LOST and now - self._bad_since >= cfg.lost_after_s - 1e-9:
                self.lost_count += 1
                self.last_reason = (
                    f"inlier fraction {explained:.2f}" if explained < cfg.min_inlier_fraction
                    else f"particle spread {spread_m:.2f} m" if collapsed
                    else "the scan contradicts the map"
                )
                return self._become(LOST)
            if self.state == TRACKING and not consistent:
                self.last_reason = "the scan contradicts the map"
                return self._become(CONVERGING)
            return None
        self._bad_since = None
        self._good_in_row = self._good_in_row + 1 if settled else 0
        needed = cfg.converged_updates if self.state == CONVERGING else cfg.recovered_updates
        if self.state != TRACKING and self._good_in_row >= needed:
            if self.converged_at is None:
                self.converged_at = now
            return self._become(TRACKING)
        return None

    def force(self, state: str, reason: str = "") -> str:
        """Set the state from outside (the localizer lost patience, or relocalized)."""
        if state == LOST and self.state != LOST:
            self.lost_count += 1
        self.last_reason = reason or self.last_reason
        self._bad_since = None
        return self._become(state)

    def _become(self, state: str) -> str:
        self.state = state
        self._good_in_row = 0
        return state

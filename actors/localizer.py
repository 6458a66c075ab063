"""The `localizer` actor: the robot's belief of where it is, from odometry and the laser.

Shaped after the paper's Localizer (Fig. 2): odometry and CGR each give a pose with its
uncertainty, and the belief combines them (see :mod:`robocog.localization.fusion`).

* **Odometry at the actor's rate.** Each step composes the increment of ``odom/pose``
  since the previous step onto the belief and grows its covariance.
* **CGR at the laser's rate.** When ``laser/scan`` is new, the particle filter
  (:class:`robocog.localization.cgr.CGRFilter` on the wall faces of the map in the InnerModel) is
  predicted with the odometry increment up to the scan's stamp and updated with the scan.
  Its estimate is fused into the belief *at the scan's stamp*, and the belief is then
  carried to the present with the odometry since, so a scan older than the latest
  odometry is not applied late.
* **Lost and found.** :class:`robocog.localization.fusion.LocalizationMonitor` watches CGR's
  quality. On a sustained collapse it posts ``localization_lost`` and the particles are
  re-seeded around the belief (the last good estimate carried on by odometry), more widely
  on each attempt that fails; ``localization_recovered`` follows once the laser agrees
  again. ``localization_converged`` marks the first time the belief became trustworthy.

It never reads ground truth; the blackboard would refuse it (``truth/`` is restricted and
this actor declares no such read).

Keys written: ``belief/pose`` (:class:`PoseEstimate`, world -> base_link with
covariance), ``tf/base_link`` (the same as the InnerModel edge), ``belief/status``
(state, confidence and counters, for the controller and the page), ``localizer/particles``
((P, 3) for the page). Keys read: ``odom/pose``, ``laser/scan``, the map node and
``base_link -> laser_link`` of the InnerModel.
"""

from __future__ import annotations

import time
from dataclasses import replace
from typing import Any

import numpy as np

from actors.runtime import Actor, ActorContext
from robocog.localization.cgr import CGRConfig, CGRFilter, UpdateResult, wall_faces
from robocog.geometry import matrix_to_pose2, pose2_to_matrix, relative2
from robocog.localization.fusion import (
    CONVERGING,
    LOST,
    TRACKING,
    Gaussian2,
    LocalizationMonitor,
    MonitorConfig,
    OdometryHistory,
    OdometryModel,
    fuse,
    mahalanobis2,
    measurement_covariance,
    propagate,
)
from robocog.messages import PoseEstimate, Scan, frozen_array
from robocog.scenario import Knowledge

GATE_CHI2 = 16.3  # 3 DOF, 99.9 %: a tracking belief refuses a CGR estimate farther than this
GATE_REFUSALS = 10  # ... unless CGR insists this many updates in a row
MAX_RESEED_DOUBLINGS = 3


class LocalizerActor(Actor):
    name = "localizer"
    priority = 20
    writes = ("belief/*", "tf/base_link", "localizer/*")
    reads = ("odom/pose", "laser/scan", "attr/map/*", "node/*", "tf/*")

    def __init__(self, scenario: Knowledge):
        spec = scenario.localization
        self.spec = spec
        self.rate_hz = spec.rate_hz or 2.0 * scenario.robot.laser.rate_hz
        self.initial = np.asarray(scenario.robot.belief, dtype=float)
        self.initial_cov = np.diag(np.square(np.maximum(spec.initial_std, 1e-4)))
        noise = scenario.robot.odometry_noise
        self.odometry_model = OdometryModel(
            noise.translation_per_m, noise.rotation_per_rad, noise.rotation_per_m
        )
        self.cgr_config = replace(
            CGRConfig(),
            particles=spec.particles,
            refine=spec.refine,
            refine_iterations=spec.refine_iterations,
            ray_stride=spec.ray_stride,
            min_range_m=scenario.robot.laser.min_range_m,
            max_range_m=scenario.robot.laser.max_range_m,
        )
        self.monitor_config = MonitorConfig(
            converged_innovation_m=spec.converged_innovation_m,
            min_inlier_fraction=spec.lost_inlier_fraction,
            lost_after_s=spec.lost_after_s,
        )
        self.belief = Gaussian2(self.initial.copy(), self.initial_cov.copy())
        self.monitor = LocalizationMonitor(self.monitor_config)
        self.update_ms: list[float] = []
        self.fused = 0
        self.refused = 0
        self.recoveries = 0
        self._filter: CGRFilter | None = None
        self._history = OdometryHistory()
        self._belief_odom: np.ndarray | None = None  # odometry the belief is referred to
        self._filter_odom: np.ndarray | None = None  # odometry the particles are referred to
        self._scan_version = 0
        self._refusals_in_row = 0
        self._reseeds = 0
        self._reseeded_at = 0.0
        self._last_result: UpdateResult | None = None

    # -- hooks ------------------------------------------------------------------------

    def setup(self, ctx: ActorContext) -> None:
        bb = ctx.bb
        segments = np.asarray(bb.get("attr/map/segments"), dtype=float)
        thickness = float(bb.get("attr/map/wall_thickness"))
        base_T_laser = matrix_to_pose2(bb.transform("base_link", "laser_link"))
        self._filter = CGRFilter(
            wall_faces(segments, thickness), base_T_laser, self.cgr_config, ctx.rng
        )
        # After a restart the belief carries on from where it was, with the spread it had.
        self._filter.reset(self.belief.mean, self.belief.cov)
        self._history = OdometryHistory()
        self._belief_odom = self._filter_odom = None
        self._scan_version = bb.key_version("laser/scan")
        self._write(ctx)

    def step(self, ctx: ActorContext) -> None:
        bb = ctx.bb
        if not bb.has("odom/pose"):
            return
        odom_entry = bb.entry("odom/pose")
        odom = np.asarray(odom_entry.value, dtype=float)
        self._history.add(odom_entry.stamp, odom)
        if self._belief_odom is None:
            self._belief_odom = self._filter_odom = odom.copy()
        version = bb.key_version("laser/scan")
        if version != self._scan_version:
            self._scan_version = version
            scan: Scan = bb.get("laser/scan")
            odom_at_scan = self._history.at(scan.stamp)
            if odom_at_scan is not None:
                self._correct(ctx, scan, odom_at_scan)
        self._carry_belief(odom)
        self._write(ctx)

    # -- odometry and CGR -------------------------------------------------------------

    def _carry_belief(self, odom: np.ndarray) -> None:
        assert self._belief_odom is not None
        delta = relative2(self._belief_odom, odom)
        if np.any(delta != 0.0):
            self.belief = propagate(self.belief, delta, self.odometry_model)
        self._belief_odom = odom.copy()

    def _correct(self, ctx: ActorContext, scan: Scan, odom_at_scan: np.ndarray) -> None:
        assert self._filter is not None and self._filter_odom is not None
        started = time.perf_counter()
        self._filter.predict(relative2(self._filter_odom, odom_at_scan))
        self._filter_odom = odom_at_scan.copy()
        result = self._filter.update(scan.ranges, scan.angles)
        self.update_ms.append(1e3 * (time.perf_counter() - started))
        self._last_result = result
        self._carry_belief(odom_at_scan)
        spread = float(np.sqrt(max(np.linalg.eigvalsh(result.cov[:2, :2]).max(), 0.0)))
        before = self.belief.mean.copy()
        usable = (
            result.rays_used > 0
            and result.inlier_fraction >= self.monitor.config.min_inlier_fraction
            and spread <= self.spec.max_fusion_std_m
        )
        if usable:
            self._fuse(result)
        correction = float(np.hypot(*(self.belief.mean[:2] - before[:2])))
        if not usable:
            correction = np.inf
        previous = self.monitor.state
        change = self.monitor.update(ctx.now, result.inlier_fraction, spread, correction)
        if change is not None:
            self._on_state_change(ctx, previous, change)
        elif self.monitor.state == LOST and ctx.now - self._reseeded_at >= self.spec.lost_after_s:
            self._reseed(ctx, widen=True)

    def _fuse(self, result: UpdateResult) -> None:
        measurement_cov = measurement_covariance(
            result.cov, result.inlier_fraction, self.spec.min_std
        )
        tracking = self.monitor.state == TRACKING
        if tracking and mahalanobis2(self.belief, result.mean, measurement_cov) > GATE_CHI2:
            self._refusals_in_row += 1
            self.refused += 1
            if self._refusals_in_row < GATE_REFUSALS:
                return
        self._refusals_in_row = 0
        self.belief = fuse(self.belief, result.mean, measurement_cov)
        self.fused += 1

    def _on_state_change(self, ctx: ActorContext, previous: str, state: str) -> None:
        data = {"pose": [round(float(v), 4) for v in self.belief.mean], "stamp": ctx.now}
        if state == LOST:
            ctx.log.warning("localization_lost", reason=self.monitor.last_reason, **data)
            ctx.bb.post("localization_lost", {"reason": self.monitor.last_reason, **data})
            self._reseeds = 0
            self._reseed(ctx, widen=False)
        elif state == TRACKING and previous == LOST:
            self.recoveries += 1
            ctx.log.info("localization_recovered", **data)
            ctx.bb.post("localization_recovered", data)
        elif state == TRACKING and previous == CONVERGING:
            ctx.log.info("localization_converged", **data)
            ctx.bb.post("localization_converged", data)

    def _reseed(self, ctx: ActorContext, *, widen: bool) -> None:
        """Scatter the particles around the belief: the last good estimate, carried by odometry."""
        assert self._filter is not None
        if widen:
            self._reseeds = min(self._reseeds + 1, MAX_RESEED_DOUBLINGS)
        std = np.asarray(self.spec.recovery_std) * 2.0**self._reseeds
        cov = np.diag(np.square(std))
        self._filter.reset(self.belief.mean, cov)
        self.belief = Gaussian2(self.belief.mean.copy(), np.maximum(self.belief.cov, cov))
        self._reseeded_at = ctx.now
        ctx.log.info("particles_reseeded", std=[round(float(v), 3) for v in std])

    # -- output -----------------------------------------------------------------------

    def status(self) -> dict[str, Any]:
        result = self._last_result
        return {
            "state": self.monitor.state,
            "confident": self.monitor.confident,
            "position_std_m": round(self.belief.position_std, 6),
            "yaw_std_rad": round(self.belief.yaw_std, 6),
            "inlier_fraction": None if result is None else round(result.inlier_fraction, 4),
            "updates": len(self.update_ms),
            "fused": self.fused,
            "refused": self.refused,
            "lost": self.monitor.lost_count,
            "recoveries": self.recoveries,
            "converged_at_s": self.monitor.converged_at,
        }

    def _write(self, ctx: ActorContext) -> None:
        values: dict[str, Any] = {
            "belief/pose": PoseEstimate(
                ctx.now, frozen_array(self.belief.mean), frozen_array(self.belief.cov)
            ),
            "tf/base_link": frozen_array(pose2_to_matrix(self.belief.mean)),
            "belief/status": self.status(),
        }
        if self._filter is not None and self._last_result is not None:
            values["localizer/particles"] = frozen_array(self._filter.particles)
        ctx.bb.update(values)

    def report(self) -> dict[str, Any]:
        """The localizer's block of the run report (update times are wall-clock)."""
        times = np.asarray(self.update_ms) if self.update_ms else np.zeros(1)
        status = self.status()
        return {
            "particles": self.cgr_config.particles,
            "refine": self.cgr_config.refine,
            "state": status["state"],
            "updates": status["updates"],
            "fused": status["fused"],
            "refused": status["refused"],
            "lost": status["lost"],
            "recoveries": status["recoveries"],
            "converged_at_s": status["converged_at_s"],
            "update_ms_p50": round(float(np.percentile(times, 50)), 4),
            "update_ms_p99": round(float(np.percentile(times, 99)), 4),
        }

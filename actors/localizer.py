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
* **An honest confidence.** Every scan is also ray cast from the belief and compared with
  the map (:func:`robocog.localization.global_search.scan_consistency`): the state only
  becomes ``tracking`` while the scan is explained and not contradicted (the laser seeing
  through a wall the belief puts in front of it), and a contradicting scan while tracking
  drops it to ``converging`` at once, so the controller holds the base.
* **Lost and found, globally.** :class:`robocog.localization.fusion.LocalizationMonitor`
  watches CGR's quality. On a sustained collapse (or a belief that does not converge within
  ``CONVERGING_TIMEOUT_S``) it posts ``localization_lost`` and the localizer stops trusting
  the belief altogether: once per ``global_period_s`` the whole map's free space is searched
  for the scan (:class:`robocog.localization.global_search.GlobalSearch`). Only an
  unambiguous, consistent hypothesis found twice in a row (the second time where odometry
  carried the first) re-seeds CGR there (``localization_relocalized``); the state is then
  ``converging`` until CGR and the consistency check agree, and ``localization_recovered``
  follows. A symmetric place stays lost. The same search runs from the start when
  ``initial_std`` covers the map. The wall AprilTags are not used here (evaluation only).
  ``localization_converged`` marks the first time the belief became trustworthy.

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
from robocog.keys import ESTIMATION
from robocog.localization.cgr import CGRConfig, CGRFilter, UpdateResult
from robocog.running import Quantiles
from robocog.geometry import compose2, matrix_to_pose2, pose2_to_matrix, relative2, wrap_angle
from robocog.localization.global_search import (
    Consistency,
    GlobalSearch,
    GlobalSearchConfig,
    map_extent,
    scan_consistency,
    scan_points,
)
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
    BLIND_TURN_M,
    mahalanobis2,
    measurement_covariance,
    propagate,
)
from robocog.messages import PoseEstimate, Scan, frozen_array
from robocog.scenario import Knowledge

GATE_CHI2 = 16.3  # 3 DOF, 99.9 %: a tracking belief refuses a CGR estimate farther than this
GATE_REFUSALS = 10  # ... unless CGR insists this many updates in a row
CONVERGING_TIMEOUT_S = 6.0  # converging this long without becoming confident: lost
CONSISTENCY_STRIDE = 4  # the consistency check ray casts every n-th laser ray
FIX_AGREE_M, FIX_AGREE_RAD = 0.25, 0.15  # two global fixes in a row must agree this well
FIX_STD = (0.08, 0.08, 0.04)  # belief spread (m, m, rad) right after a global fix


OCCLUDED_MIN_EXPLAINED = 0.5  # of min_explained_fraction: what an occluded scan still matches


class LocalizerActor(Actor):
    name = "localizer"
    stage = ESTIMATION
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
        self.update_ms = Quantiles()  # wall ms, constant memory
        self.fused = 0
        self.refused = 0
        self.recoveries = 0
        self.aliases = 0  # CGR jumps refused because the scan fit the belief as well
        self._coasting = False
        self._filter: CGRFilter | None = None
        self._history = OdometryHistory()
        self._belief_odom: np.ndarray | None = None  # odometry the belief is referred to
        self._filter_odom: np.ndarray | None = None  # odometry the particles are referred to
        self._scan_version = 0
        self._last_scan_stamp = -np.inf
        self._refusals_in_row = 0
        self._last_result: UpdateResult | None = None
        self._faces = np.zeros((0, 4))
        self._base_T_laser = np.zeros(3)
        self._search: GlobalSearch | None = None
        self._global: bool | None = None  # searching the whole map (None: decided at setup)
        self._last_search = -np.inf
        self._pending_fix: tuple[np.ndarray, np.ndarray] | None = None  # (pose, odom at it)
        self._recovering = False
        self._converging_since = 0.0
        self._consistency: Consistency | None = None
        self.global_searches = 0
        self.global_fixes = 0
        self.search_ms_max = 0.0  # wall ms of the slowest whole-map search
        self.last_search_reason = ""

    # -- hooks ------------------------------------------------------------------------

    def setup(self, ctx: ActorContext) -> None:
        bb = ctx.bb
        faces = np.asarray(bb.get("attr/map/faces"), dtype=float)
        base_T_laser = matrix_to_pose2(bb.transform("base_link", "laser_link"))
        self._faces = faces
        self._base_T_laser = np.asarray(base_T_laser, dtype=float)
        self._filter = CGRFilter(self._faces, base_T_laser, self.cgr_config, ctx.rng)
        if self._search is None:
            self._search = GlobalSearch(
                self._faces,
                self._base_T_laser,
                GlobalSearchConfig(
                    min_range_m=self.cgr_config.min_range_m,
                    max_range_m=self.cgr_config.max_range_m,
                ),
            )
        if self._global is None:  # the first setup: is the initial belief a guess at all?
            extent = map_extent(self._faces)
            self._global = bool(np.all(np.asarray(self.spec.initial_std[:2]) >= 0.25 * extent))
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
            # A scan no newer than the last one used is a repeat (a hung driver): skipped.
            if odom_at_scan is not None and scan.stamp > self._last_scan_stamp:
                self._last_scan_stamp = scan.stamp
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
        if self._global:
            self._carry_belief(odom_at_scan)
            self._global_step(ctx, scan, odom_at_scan)
            return
        started = time.perf_counter()
        step = relative2(self._filter_odom, odom_at_scan)
        self._filter.predict(step)
        self._filter_odom = odom_at_scan.copy()
        moved = float(np.hypot(step[0], step[1]) + BLIND_TURN_M * abs(step[2]))
        result = self._filter.update(scan.ranges, scan.angles)
        self.update_ms.append(1e3 * (time.perf_counter() - started))
        self._last_result = result
        self._carry_belief(odom_at_scan)
        spread = float(np.sqrt(max(np.linalg.eigvalsh(result.cov[:2, :2]).max(), 0.0)))
        coasted = self.belief
        before = self.belief.mean.copy()
        usable = (
            result.rays_used > 0
            and result.inlier_fraction >= self.monitor.config.min_inlier_fraction
            and spread <= self.spec.max_fusion_std_m
        )
        fused_before = self.fused
        if usable:
            self._fuse(result, scan)
        correction = float(np.hypot(*(self.belief.mean[:2] - before[:2])))
        if not usable:
            correction = np.inf
        self._consistency = self._check(self.belief.mean, scan)
        consistent = self._explains(self._consistency)
        # hidden walls, not a wrong belief: nothing seen through a wall, and what is seen of
        # the walls still matches (a covered laser matches nothing and is lost as before)
        occluded = (
            self._consistency.contradicted <= self.spec.max_contradicted_fraction
            and self._consistency.explained
            >= OCCLUDED_MIN_EXPLAINED * self.spec.min_explained_fraction
        )
        previous = self.monitor.state
        change = self.monitor.update(
            ctx.now, result.inlier_fraction, spread, correction, consistent=consistent,
            occluded=occluded, moved_m=moved,
        )
        if self.monitor.blind:
            # nothing seen contradicts the belief, but too little is seen to correct it: keep
            # the odometry's belief, and the particles with it (they would follow the boxes)
            self.belief = coasted
            self.fused = fused_before
            self._filter.reset(self.belief.mean, self.belief.cov)
            if not self._coasting:
                self._coasting = True
                ctx.log.info("localization_coasting", reason="the walls are hidden, nothing "
                             "contradicts the belief", pose=[round(float(v), 4) for v in before])
        else:
            self._coasting = False
        if (
            change is None
            and self.monitor.state == CONVERGING
            and ctx.now - self._converging_since >= CONVERGING_TIMEOUT_S
        ):
            change = self.monitor.force(LOST, "the belief does not converge")
        if change is not None:
            self._on_state_change(ctx, previous, change)

    def _fuse(self, result: UpdateResult, scan: Scan) -> None:
        measurement_cov = measurement_covariance(
            result.cov, result.inlier_fraction, self.spec.min_std
        )
        tracking = self.monitor.state == TRACKING
        if tracking and mahalanobis2(self.belief, result.mean, measurement_cov) > GATE_CHI2:
            self._refusals_in_row += 1
            self.refused += 1
            if self._refusals_in_row < GATE_REFUSALS:
                return
            if self._explains(self._check(self.belief.mean, scan)):
                # CGR insists on a pose odometry cannot have reached, yet the scan fits the
                # belief as well: a repeating place (a warehouse aisle's shelf units, one
                # period on). Odometry decides; the particles come back to the belief.
                self._refusals_in_row = 0
                self.aliases += 1
                self._filter.reset(self.belief.mean, self.belief.cov)
                return
        self._refusals_in_row = 0
        self.belief = fuse(self.belief, result.mean, measurement_cov)
        self.fused += 1

    def _check(self, pose: np.ndarray, scan: Scan) -> Consistency:
        """The scan (every CONSISTENCY_STRIDE-th ray) ray cast from pose (3,) on the map."""
        return scan_consistency(
            self._faces,
            self._base_T_laser,
            pose,
            np.asarray(scan.ranges)[::CONSISTENCY_STRIDE],
            np.asarray(scan.angles)[::CONSISTENCY_STRIDE],
            config=self._search.config if self._search is not None else None,
        )

    def _explains(self, check: Consistency) -> bool:
        """Whether a consistency check explains the scan and contradicts little enough."""
        return (
            check.explained >= self.spec.min_explained_fraction
            and check.contradicted <= self.spec.max_contradicted_fraction
        )

    def _on_state_change(self, ctx: ActorContext, previous: str, state: str) -> None:
        data = {"pose": [round(float(v), 4) for v in self.belief.mean], "stamp": ctx.now}
        if state == LOST:
            ctx.log.warning("localization_lost", reason=self.monitor.last_reason, **data)
            ctx.bb.post("localization_lost", {"reason": self.monitor.last_reason, **data})
            self._start_global(ctx)
        elif state == CONVERGING:
            self._converging_since = ctx.now
            ctx.log.warning("localization_doubted", reason=self.monitor.last_reason, **data)
            ctx.bb.post("localization_doubted", {"reason": self.monitor.last_reason, **data})
        elif state == TRACKING and (previous == LOST or self._recovering):
            self._recovering = False
            self.recoveries += 1
            ctx.log.info("localization_recovered", **data)
            ctx.bb.post("localization_recovered", data)
        elif state == TRACKING and previous == CONVERGING:
            ctx.log.info("localization_converged", **data)
            ctx.bb.post("localization_converged", data)

    # -- global search ----------------------------------------------------------------

    def _start_global(self, ctx: ActorContext) -> None:
        """Stop trusting the belief: search the whole map from the next scan on."""
        self._global = True
        self._recovering = True
        self._pending_fix = None
        self._last_search = -np.inf
        extent = map_extent(self._faces)
        wide = np.diag([extent[0] ** 2, extent[1] ** 2, np.pi**2])
        self.belief = Gaussian2(self.belief.mean.copy(), np.maximum(self.belief.cov, wide))

    def _global_step(self, ctx: ActorContext, scan: Scan, odom_at_scan: np.ndarray) -> None:
        """One whole-map search per ``global_period_s``; relocalize on two agreeing fixes."""
        assert self._search is not None
        if ctx.now - self._last_search < self.spec.global_period_s - 1e-9:
            return
        self._last_search = ctx.now
        started = time.perf_counter()
        points = scan_points(
            scan.ranges,
            scan.angles,
            self._base_T_laser,
            stride=self.cgr_config.ray_stride,
            min_range_m=self.cgr_config.min_range_m,
            max_range_m=self.cgr_config.max_range_m,
        )
        result = self._search.search(points, np.asarray(scan.ranges), np.asarray(scan.angles))
        self.search_ms_max = max(self.search_ms_max, 1e3 * (time.perf_counter() - started))
        self.global_searches += 1
        self.last_search_reason = result.reason
        best = None if result.best is None else [round(float(v), 3) for v in result.best.pose]
        ctx.log.info(
            "global_search", accepted=result.accepted, reason=result.reason, best=best,
            explained=None if result.best is None else round(result.best.consistency.explained, 3),
        )
        if not result.accepted or result.best is None:
            self._pending_fix = None
            return
        fix = np.asarray(result.best.pose, dtype=float)
        pending = self._pending_fix
        self._pending_fix = (fix, odom_at_scan.copy())
        if pending is None:
            return
        predicted = compose2(pending[0], relative2(pending[1], odom_at_scan))
        if (
            np.hypot(*(predicted[:2] - fix[:2])) <= FIX_AGREE_M
            and abs(float(wrap_angle(predicted[2] - fix[2]))) <= FIX_AGREE_RAD
        ):
            self._relocalize(ctx, fix, odom_at_scan)

    def _relocalize(self, ctx: ActorContext, fix: np.ndarray, odom_at_scan: np.ndarray) -> None:
        assert self._filter is not None
        cov = np.diag(np.square(FIX_STD))
        self._filter.reset(fix, 0.5 * cov)
        self._filter_odom = odom_at_scan.copy()
        self.belief = Gaussian2(fix.copy(), cov)
        self._global = False
        self._pending_fix = None
        self.global_fixes += 1
        previous = self.monitor.state
        self.monitor.force(CONVERGING)
        self._converging_since = ctx.now
        data = {"pose": [round(float(v), 4) for v in fix], "stamp": ctx.now}
        ctx.log.info("localization_relocalized", previous=previous, **data)
        ctx.bb.post("localization_relocalized", data)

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
            "coasted_updates": self.monitor.blind_updates,
            "aliases_refused": self.aliases,
            "converged_at_s": self.monitor.converged_at,
            "global_search": bool(self._global),
            "explained": None if self._consistency is None
            else round(self._consistency.explained, 4),
            "contradicted": None if self._consistency is None
            else round(self._consistency.contradicted, 4),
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
            "global_searches": self.global_searches,
            "global_fixes": self.global_fixes,
            "search_ms_max": round(self.search_ms_max, 3) if self.global_searches else None,
            "update_ms_p50": round(self.update_ms.percentile(50), 4) if self.update_ms else 0.0,
            "update_ms_p99": round(self.update_ms.percentile(99), 4) if self.update_ms else 0.0,
        }

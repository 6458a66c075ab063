"""Run metrics and the JSON report.

:class:`RunMetrics` accumulates what the evaluator measures tick by tick; :func:`build_report`
turns it, the runtime's result and the task outcomes into the report dictionary. Fields that
depend on the wall clock (``wall_time_s``, ``real_time_factor``, step times, overruns) are
listed in :data:`WALL_CLOCK_FIELDS`, so two runs with the same seed can be compared without
them (:func:`deterministic_view`).
"""

from __future__ import annotations

import json
import math
from collections import Counter
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np

from robocog.atomic import atomic_open
from robocog.geometry import wrap_angle
from robocog.scenario import Scenario

REPORT_VERSION = 1
WALL_CLOCK_FIELDS = ("wall_time_s", "real_time_factor")
WALL_CLOCK_ACTOR_FIELDS = ("step_ms_p50", "step_ms_p99", "step_ms_max", "overruns")
# Wall-clock fields inside other blocks: block -> fields
WALL_CLOCK_BLOCK_FIELDS = {
    "localizer": ("update_ms_p50", "update_ms_p99"),
    "apriltag": ("detect_ms_p50",),
    "planner": ("replan_wall_ms_max",),
    "arm": ("timing",),  # wall-clock step times, and whether the grid was built or loaded
}
CONVERGED_M = 0.05  # localization.converged_s: the belief is within this of the truth


class RunMetrics:
    """Belief and odometry errors against truth, distance, collisions, clearance, events."""

    def __init__(self) -> None:
        self.position_errors: list[float] = []
        self.yaw_errors: list[float] = []
        self.odometry_errors: list[float] = []
        self.odometry_yaw_errors: list[float] = []
        self.distance_m = 0.0
        self.collisions = 0
        self.min_clearance_m = math.inf
        self.events: Counter[str] = Counter()
        self.belief_times: list[float] = []
        self.apriltag_errors: list[float] = []
        self.apriltag_yaw_errors: list[float] = []
        self.belief_vs_apriltag: list[float] = []
        self.belief_vs_apriltag_yaw: list[float] = []
        self.apriltag_unaligned = 0
        self._last_truth: np.ndarray | None = None

    def add(
        self,
        truth: np.ndarray,
        belief: np.ndarray | None,
        odometry: np.ndarray | None,
        collisions: int,
        clearance: float | None,
        time: float | None = None,
    ) -> None:
        """One sample at sim ``time`` (s): planar poses (x, y, yaw) in the world frame."""
        if self._last_truth is not None:
            self.distance_m += float(np.hypot(*(truth[:2] - self._last_truth[:2])))
        self._last_truth = truth.copy()
        if belief is not None:
            self.position_errors.append(float(np.hypot(*(belief[:2] - truth[:2]))))
            self.yaw_errors.append(abs(float(wrap_angle(belief[2] - truth[2]))))
            self.belief_times.append(float(time) if time is not None else float("nan"))
        if odometry is not None:
            self.odometry_errors.append(float(np.hypot(*(odometry[:2] - truth[:2]))))
            self.odometry_yaw_errors.append(abs(float(wrap_angle(odometry[2] - truth[2]))))
        self.collisions = collisions
        if clearance is not None:
            self.min_clearance_m = min(self.min_clearance_m, float(clearance))

    def add_apriltag(
        self, truth: np.ndarray, estimate: np.ndarray, belief: np.ndarray | None
    ) -> None:
        """AprilLoc's estimate against the truth, and the belief (same instant) against it."""
        self.apriltag_errors.append(float(np.hypot(*(estimate[:2] - truth[:2]))))
        self.apriltag_yaw_errors.append(abs(float(wrap_angle(estimate[2] - truth[2]))))
        if belief is not None:
            self.belief_vs_apriltag.append(float(np.hypot(*(belief[:2] - estimate[:2]))))
            self.belief_vs_apriltag_yaw.append(abs(float(wrap_angle(belief[2] - estimate[2]))))

    def count_events(self, types: Iterable[str]) -> None:
        self.events.update(types)

    def converged_s(self, threshold_m: float = CONVERGED_M) -> float | None:
        """Sim time from which the belief stayed within ``threshold_m`` of the truth to the
        end of the run; None if it is not within it at the end."""
        errors = np.asarray(self.position_errors)
        if errors.size == 0 or errors[-1] > threshold_m:
            return None
        outside = np.flatnonzero(errors > threshold_m)
        first = 0 if outside.size == 0 else int(outside[-1]) + 1
        stamp = self.belief_times[first]
        return round(stamp, 6) if math.isfinite(stamp) else None

    def localization(self) -> dict[str, Any]:
        block = _error_block(self.position_errors, self.yaw_errors)
        block["converged_s"] = self.converged_s()
        return block

    def apriltag(self) -> dict[str, Any]:
        """The AprilLoc block: its error against truth, and the belief's error against it."""
        return {
            "samples": len(self.apriltag_errors),
            "unaligned": self.apriltag_unaligned,
            "apriltag_vs_truth": _error_block(self.apriltag_errors, self.apriltag_yaw_errors),
            "belief_vs_apriltag": _error_block(
                self.belief_vs_apriltag, self.belief_vs_apriltag_yaw
            ),
        }

    def odometry(self) -> dict[str, Any]:
        block = _error_block(self.odometry_errors, self.odometry_yaw_errors)
        block["final_m"] = round(self.odometry_errors[-1], 6) if self.odometry_errors else None
        per_metre = block["final_m"] / self.distance_m if block["final_m"] and self.distance_m > 0.5 else None
        block["final_per_m"] = round(per_metre, 6) if per_metre is not None else None
        return block

    def summary(self) -> dict[str, Any]:
        return {
            "distance_m": round(self.distance_m, 4),
            "collisions": self.collisions,
            "min_clearance_m": _finite_or_none(self.min_clearance_m),
            "localization": self.localization(),
        }


def _finite_or_none(value: float) -> float | None:
    return round(value, 6) if math.isfinite(value) else None


def _error_block(position: list[float], yaw: list[float]) -> dict[str, Any]:
    if not position:
        return {"samples": 0, "mean_m": None, "std_m": None, "max_m": None, "mean_yaw_rad": None,
                "max_yaw_rad": None}
    p, y = np.asarray(position), np.asarray(yaw)
    return {
        "samples": int(p.size),
        "mean_m": round(float(p.mean()), 6),
        "std_m": round(float(p.std()), 6),
        "max_m": round(float(p.max()), 6),
        "mean_yaw_rad": round(float(y.mean()), 6),
        "max_yaw_rad": round(float(y.max()), 6),
    }


def evaluate_checks(scenario: Scenario, metrics: RunMetrics) -> list[dict[str, Any]]:
    """The scenario's acceptance bounds, each with its measured value and verdict."""
    expect = scenario.expect
    loc = metrics.localization()
    checks: list[tuple[str, Any, Any]] = [("collisions", metrics.collisions, expect.max_collisions)]
    for name, bound in (
        ("localization.mean_m", expect.localization_mean_m),
        ("localization.max_m", expect.localization_max_m),
        ("localization.mean_yaw_rad", expect.localization_mean_yaw_rad),
    ):
        if bound is not None:
            checks.append((name, loc[name.split(".")[1]], bound))
    result = [
        {"name": name, "value": value, "max": bound, "ok": value is not None and value <= bound}
        for name, value, bound in checks
    ]
    if expect.max_convergence_s is not None:
        converged = metrics.converged_s()
        result.append(
            {
                "name": "localization.converged_s",
                "value": converged,
                "max": expect.max_convergence_s,
                "ok": converged is not None and converged <= expect.max_convergence_s,
            }
        )
    if expect.min_distance_m is not None:
        result.append(
            {
                "name": "distance_m",
                "value": round(metrics.distance_m, 4),
                "min": expect.min_distance_m,
                "ok": metrics.distance_m >= expect.min_distance_m,
            }
        )
    return result


def build_report(
    scenario: Scenario,
    seed: int,
    metrics: RunMetrics,
    *,
    run_success: bool,
    reason: str,
    sim_time_s: float,
    wall_time_s: float,
    actors: dict[str, dict[str, Any]],
    tasks: list[dict[str, Any]],
    extra: dict[str, Any] | None = None,
    extra_checks: list[dict[str, Any]] | None = None,
) -> dict[str, Any]:
    """The report; ``extra`` blocks are merged in, ``extra_checks`` (``{name, value, min|max,
    ok}``, e.g. the arm experiment's) are judged like the scenario's own bounds."""
    checks = evaluate_checks(scenario, metrics) + list(extra_checks or [])
    failed = [check["name"] for check in checks if not check["ok"]]
    success = run_success and not failed
    if run_success and failed:
        reason = "bounds not met: " + ", ".join(failed)
    report: dict[str, Any] = {
        "report_version": REPORT_VERSION,
        "scenario": scenario.name,
        "seed": seed,
        "success": success,
        "reason": reason,
        "sim_time_s": round(sim_time_s, 6),
        "wall_time_s": round(wall_time_s, 3),
        "real_time_factor": round(sim_time_s / wall_time_s, 3) if wall_time_s > 0 else None,
        "distance_m": round(metrics.distance_m, 4),
        "collisions": metrics.collisions,
        "min_clearance_m": _finite_or_none(metrics.min_clearance_m),
        "localization": metrics.localization(),
        "odometry": metrics.odometry(),
        "apriltag": metrics.apriltag(),
        "events": dict(sorted(metrics.events.items())),
        "checks": checks,
        "tasks": tasks,
        "actors": actors,
    }
    for key, value in (extra or {}).items():
        if isinstance(value, dict) and isinstance(report.get(key), dict):
            report[key] = {**report[key], **value}
        else:
            report[key] = value
    return report


def deterministic_view(report: dict[str, Any]) -> dict[str, Any]:
    """The report without wall-clock fields: equal for equal scenario and seed."""
    view = {k: v for k, v in report.items() if k not in WALL_CLOCK_FIELDS}
    for block, fields in WALL_CLOCK_BLOCK_FIELDS.items():
        if isinstance(view.get(block), dict):
            view[block] = {k: v for k, v in view[block].items() if k not in fields}
    view["actors"] = {
        name: {k: v for k, v in stats.items() if k not in WALL_CLOCK_ACTOR_FIELDS}
        for name, stats in report.get("actors", {}).items()
    }
    return view


def write_json_atomic(path: str | Path, data: Any) -> None:
    """Write JSON so that a reader never sees half a file (see :mod:`robocog.atomic`)."""
    with atomic_open(path) as handle:
        handle.write((json.dumps(data, indent=2) + "\n").encode("utf-8"))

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
from robocog.running import Running
from robocog.scenario import Scenario

REPORT_VERSION = 1
WALL_CLOCK_FIELDS = ("wall_time_s", "real_time_factor")
WALL_CLOCK_ACTOR_FIELDS = (
    "step_ms_p50", "step_ms_p99", "step_ms_mean", "step_ms_max", "overruns", "setup_ms"
)
# Wall-clock fields inside other blocks: block -> fields
WALL_CLOCK_BLOCK_FIELDS = {
    "localizer": ("update_ms_p50", "update_ms_p99", "search_ms_max"),
    "apriltag": ("detect_ms_p50",),
    "planner": ("replan_wall_ms_max",),
    "arm": ("timing",),  # wall-clock step times, and whether the grid was built or loaded
}
CONVERGED_M = 0.05  # localization.converged_s: the belief is within this of the truth
BELIEF_TASKS = ("route", "navigate", "tour")  # tasks that drive on the localizer's belief
FIX_M = 0.1  # localization.first_fix_s: tracking and this close to the truth
CONFIDENT_WRONG_M = 0.5  # localization.confident_wrong_s: tracking, yet this far off the truth


class RunMetrics:
    """Belief and odometry errors against truth, distance, collisions, clearance, events.

    Every error series is a :class:`robocog.running.Running` (count, mean, std, max, last),
    not a list: the metrics of a day-long run take the memory of a minute-long one.
    """

    def __init__(self) -> None:
        self.position_errors = Running()
        self.yaw_errors = Running()
        self.odometry_errors = Running()
        self.odometry_yaw_errors = Running()
        self.distance_m = 0.0
        self.collisions = 0
        self.collisions_at_fault = 0
        self.min_clearance_m = math.inf
        self.events: Counter[str] = Counter()
        self.apriltag_errors = Running()
        self.apriltag_yaw_errors = Running()
        self.belief_vs_apriltag = Running()
        self.belief_vs_apriltag_yaw = Running()
        # converged_s, streamed: the time of the first sample after the last one outside
        self._outside_seen = False  # a sample beyond CONVERGED_M since the start
        self._after_outside: float | None = None  # stamp of the sample after the last outside
        self._first_time: float | None = None
        self._expect_after = False
        self.apriltag_unaligned = 0
        self.confident_wrong_s = 0.0
        self.confident_s = 0.0
        self.ever_confident = False
        self.first_fix_s: float | None = None  # first time tracking within FIX_M of the truth
        self.moved_before_fix_m = 0.0
        self._last_truth: np.ndarray | None = None
        self._last_time: float | None = None

    def add(
        self,
        truth: np.ndarray,
        belief: np.ndarray | None,
        odometry: np.ndarray | None,
        collisions: int,
        clearance: float | None,
        time: float | None = None,
        tracking: bool | None = None,
        collisions_at_fault: int = 0,
    ) -> None:
        """One sample at sim ``time`` (s): planar poses (x, y, yaw) in the world frame.

        ``tracking``: whether the localizer reported ``tracking`` (confident) at this instant;
        the interval since the previous sample counts as confident, and as confidently
        wrong when the belief is more than ``CONFIDENT_WRONG_M`` off the truth.
        collisions: contacts begun so far; collisions_at_fault: of those, the ones where the
        base drove into the contact (the simulator's judgement on the truth).
        """
        if self._last_truth is not None:
            self.distance_m += float(np.hypot(*(truth[:2] - self._last_truth[:2])))
        self._last_truth = truth.copy()
        dt = 0.0 if time is None or self._last_time is None else float(time) - self._last_time
        self._last_time = None if time is None else float(time)
        if self.first_fix_s is None and self._last_truth is not None and time is not None:
            error = np.inf if belief is None else float(np.hypot(*(belief[:2] - truth[:2])))
            if tracking and error < FIX_M:
                self.first_fix_s = float(time)
            else:
                self.moved_before_fix_m = self.distance_m
        if tracking:
            self.ever_confident = True
            self.confident_s += dt
            if belief is not None and float(np.hypot(*(belief[:2] - truth[:2]))) > CONFIDENT_WRONG_M:
                self.confident_wrong_s += dt
        if belief is not None:
            error = float(np.hypot(*(belief[:2] - truth[:2])))
            self.position_errors.append(error)
            self.yaw_errors.append(abs(float(wrap_angle(belief[2] - truth[2]))))
            stamp = float(time) if time is not None else float("nan")
            if self._first_time is None:
                self._first_time = stamp
            if self._expect_after:
                self._after_outside = stamp
                self._expect_after = False
            if error > CONVERGED_M:
                self._outside_seen = True
                self._expect_after = True
                self._after_outside = None
        if odometry is not None:
            self.odometry_errors.append(float(np.hypot(*(odometry[:2] - truth[:2]))))
            self.odometry_yaw_errors.append(abs(float(wrap_angle(odometry[2] - truth[2]))))
        self.collisions = collisions
        self.collisions_at_fault = collisions_at_fault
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

    def converged_s(self) -> float | None:
        """Sim time from which the belief stayed within ``CONVERGED_M`` of the truth to the
        end of the run; None if it is not within it at the end."""
        errors = self.position_errors
        if not errors or errors.last > CONVERGED_M:
            return None
        stamp = self._after_outside if self._outside_seen else self._first_time
        return round(stamp, 6) if stamp is not None and math.isfinite(stamp) else None

    def localization(self) -> dict[str, Any]:
        block = _error_block(self.position_errors, self.yaw_errors)
        block["converged_s"] = self.converged_s()
        block["confident_s"] = round(self.confident_s, 6)
        block["confident_wrong_s"] = round(self.confident_wrong_s, 6)
        block["ever_confident"] = self.ever_confident
        block["first_fix_s"] = None if self.first_fix_s is None else round(self.first_fix_s, 6)
        block["moved_before_fix_m"] = round(self.moved_before_fix_m, 4)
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
        block["final_m"] = round(self.odometry_errors.last, 6) if self.odometry_errors else None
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


def _error_block(position: Running, yaw: Running) -> dict[str, Any]:
    if not position:
        return {"samples": 0, "mean_m": None, "std_m": None, "max_m": None, "mean_yaw_rad": None,
                "max_yaw_rad": None}
    return {
        "samples": position.count,
        "mean_m": round(position.mean, 6),
        "std_m": round(position.std, 6),
        "max_m": round(position.max, 6),
        "mean_yaw_rad": round(yaw.mean, 6),
        "max_yaw_rad": round(yaw.max, 6),
    }


def evaluate_checks(scenario: Scenario, metrics: RunMetrics) -> list[dict[str, Any]]:
    """The scenario's acceptance bounds, each with its measured value and verdict."""
    expect = scenario.expect
    loc = metrics.localization()
    checks: list[tuple[str, Any, Any]] = [("collisions", metrics.collisions, expect.max_collisions)]
    if expect.max_collisions_robot_at_fault is not None:
        checks.append(
            (
                "collisions_robot_at_fault",
                metrics.collisions_at_fault,
                expect.max_collisions_robot_at_fault,
            )
        )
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
    if expect.max_confident_wrong_s is not None:
        result.append(
            {
                "name": "localization.confident_wrong_s",
                "value": round(metrics.confident_wrong_s, 6),
                "max": expect.max_confident_wrong_s,
                "ok": metrics.confident_wrong_s <= expect.max_confident_wrong_s + 1e-9,
            }
        )
    if expect.max_first_fix_s is not None:
        result.append(
            {
                "name": "localization.first_fix_s",
                "value": loc["first_fix_s"],
                "max": expect.max_first_fix_s,
                "ok": loc["first_fix_s"] is not None and loc["first_fix_s"] <= expect.max_first_fix_s,
            }
        )
    if expect.max_moved_before_fix_m is not None:
        result.append(
            {
                "name": "localization.moved_before_fix_m",
                "value": loc["moved_before_fix_m"],
                "max": expect.max_moved_before_fix_m,
                "ok": loc["moved_before_fix_m"] <= expect.max_moved_before_fix_m,
            }
        )
    require = expect.require_confident
    if require is None:  # by default when a task drives on the belief
        require = any(task.kind in BELIEF_TASKS for task in scenario.tasks)
    if require:
        result.append(
            {
                "name": "localization.ever_confident",
                "value": metrics.ever_confident,
                "min": True,
                "ok": metrics.ever_confident,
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


def navigation_checks(scenario: Scenario, block: dict[str, Any]) -> list[dict[str, Any]]:
    """The ``[expect]`` bounds on the report's ``navigation`` block, each with its value."""
    expect = scenario.expect
    result: list[dict[str, Any]] = []
    for name, bound, kind in (
        ("navigation.driven_over_shortest", expect.max_driven_over_shortest, "max"),
        ("navigation.efficiency", expect.min_efficiency, "min"),
        ("navigation.replans_per_goal", expect.max_replans_per_goal, "max"),
    ):
        if bound is None:
            continue
        value = block.get(name.split(".")[1])
        ok = value is not None and (value <= bound if kind == "max" else value >= bound)
        result.append({"name": name, "value": value, kind: bound, "ok": ok})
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
        "collisions_robot_at_fault": metrics.collisions_at_fault,
        "collisions_other": metrics.collisions - metrics.collisions_at_fault,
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


def os_error_text(error: OSError) -> str:
    """An OS error in a few words: ``"Permission denied (EACCES)"``, for one-line reports."""
    import errno

    name = errno.errorcode.get(error.errno or 0)
    text = error.strerror or str(error)
    return f"{text} ({name})" if name else text


def save_failures_outcome(
    report: dict[str, Any], failures: list[dict[str, Any]]
) -> dict[str, Any]:
    """``report`` with ``save_failures`` (``{what, file, error, optional}``) and, for one
    that is not optional, ``success = false`` and a reason naming the file and the error."""
    report["save_failures"] = failures
    required = [f for f in failures if not f["optional"]]
    report["checks"] = [*report.get("checks", []), {
        "name": "learning_saved", "value": len(required), "max": 0, "ok": not required,
    }]
    if required:
        first = required[0]
        why = f"could not save the {first['what']} {first['file']}: {first['error']}"
        more = f" (and {len(required) - 1} more)" if len(required) > 1 else ""
        report["reason"] = why + more if report["success"] else f"{report['reason']}; {why}{more}"
        report["success"] = False
    return report


def write_json_atomic(path: str | Path, data: Any) -> None:
    """Write JSON so that a reader never sees half a file (see :mod:`robocog.atomic`)."""
    with atomic_open(path) as handle:
        handle.write((json.dumps(data, indent=2) + "\n").encode("utf-8"))

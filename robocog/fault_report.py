"""The record of injected faults: when each struck, when the robot noticed, when it recovered.

The evaluator (the only actor that knows the world, faults included) feeds this, tick by
tick, the truth, the belief and its status, and the events of the tick; at the end it turns
into the report's ``faults`` block (one entry per ``[[faults]]`` entry, in scenario order)
and one check, ``faults.ok``. What counts as detected and recovered, per kind, with the
bounds from ``[expect]``:

* ``kidnap``: detected at the ``localization_lost`` that follows it (within
  ``max_lost_detection_s``); recovered when the localizer first reports ``tracking`` again
  within 0.1 m of the truth (within ``max_relocalization_s``); the base moves at most
  ``max_moved_while_lost_m`` in between (true distance, the teleport itself excluded).
* ``laser_dropout`` / ``laser_freeze``: detected at the controller's ``scan_stale`` event,
  at most ``max_stale_stop_s`` after the scan it names turned stale (two laser periods
  old); recovered at the ``scan_fresh`` after the fault ends.
* ``odometry_slip``: the belief stays within ``max_slip_error_m`` of the truth from the slip's
  start until two seconds after its end; recovered at its end if so.
* ``actor_crash``: detected at the supervisor's ``actor_failed``, recovered at its
  ``actor_restarted`` (the actor set up again).
* ``camera_blackout``: detected at the arm's first ``arm_camera_blind`` (a black image: the
  arm waits and asks again), recovered at its ``arm_camera_restored`` (the next real image).

Every entry also says whether the run's tasks survived. Times are sim seconds.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np

from robocog.scenario import ExpectSpec

RECOVERED_M = 0.1
SLIP_SETTLE_S = 2.0


class FaultRecorder:
    """Detection and recovery of each injected fault, from what the evaluator sees."""

    def __init__(self, faults: Sequence[Any], expect: ExpectSpec, laser_rate_hz: float) -> None:
        self.expect = expect
        self.laser_period_s = 1.0 / laser_rate_hz
        self.records: list[dict[str, Any]] = []
        for fault in faults:
            record: dict[str, Any] = {
                "kind": fault.kind,
                "at_s": float(fault.at_s),
                "detected_s": None,
                "recovered_s": None,
            }
            if fault.kind == "kidnap":
                record.update(to=[float(v) for v in fault.to], moved_m=0.0)
            if fault.kind in ("laser_dropout", "laser_freeze", "camera_blackout", "odometry_slip"):
                record["duration_s"] = float(fault.duration_s)
            if fault.kind in ("laser_dropout", "laser_freeze"):
                record["stop_delay_s"] = None
            if fault.kind == "odometry_slip":
                record.update(scale=float(fault.scale), max_error_m=0.0)
            if fault.kind == "actor_crash":
                record["actor"] = fault.actor
            self.records.append(record)
        self._kidnap_truth: dict[int, np.ndarray] = {}

    def observe(
        self,
        now: float,
        truth: np.ndarray,
        belief: np.ndarray | None,
        tracking: bool,
        events: Iterable[Any],
    ) -> None:
        """One evaluator tick: truth and belief (3,) world, the localizer's state, events."""
        events = list(events)
        error = math.inf if belief is None else float(np.hypot(*(belief[:2] - truth[:2])))
        for index, record in enumerate(self.records):
            kind, at = record["kind"], record["at_s"]
            if now + 1e-9 < at:
                continue
            if kind == "kidnap":
                self._kidnap(index, record, now, truth, error, tracking, events)
            elif kind in ("laser_dropout", "laser_freeze"):
                self._laser(record, events)
            elif kind == "odometry_slip":
                if now <= at + record["duration_s"] + SLIP_SETTLE_S + 1e-9:
                    record["max_error_m"] = round(max(record["max_error_m"], error), 6)
                elif record["recovered_s"] is None and record["max_error_m"] <= self.expect.max_slip_error_m:
                    record["recovered_s"] = round(at + record["duration_s"], 6)
            elif kind == "actor_crash":
                for event in events:
                    if event.data.get("actor") != record["actor"]:
                        continue
                    if event.type == "actor_failed" and record["detected_s"] is None:
                        record["detected_s"] = round(event.stamp, 6)
                    elif event.type == "actor_restarted" and record["detected_s"] is not None:
                        record["recovered_s"] = record["recovered_s"] or round(event.stamp, 6)
            elif kind == "camera_blackout":
                for event in events:
                    if event.type == "arm_camera_blind" and record["detected_s"] is None:
                        record["detected_s"] = round(event.stamp, 6)
                    elif (
                        event.type == "arm_camera_restored"
                        and record["detected_s"] is not None
                        and record["recovered_s"] is None
                    ):
                        record["recovered_s"] = round(event.stamp, 6)

    def _kidnap(
        self,
        index: int,
        record: dict[str, Any],
        now: float,
        truth: np.ndarray,
        error: float,
        tracking: bool,
        events: list[Any],
    ) -> None:
        previous = self._kidnap_truth.get(index)
        if previous is None:
            if np.hypot(*(truth[:2] - np.asarray(record["to"][:2]))) < 0.5:
                self._kidnap_truth[index] = truth.copy()  # landed: count motion from here
            return
        if record["recovered_s"] is None:
            record["moved_m"] = round(
                record["moved_m"] + float(np.hypot(*(truth[:2] - previous[:2]))), 6
            )
        self._kidnap_truth[index] = truth.copy()
        for event in events:
            if event.type == "localization_lost" and record["detected_s"] is None:
                record["detected_s"] = round(event.stamp, 6)
        if (
            record["detected_s"] is not None
            and record["recovered_s"] is None
            and tracking
            and error < RECOVERED_M
        ):
            record["recovered_s"] = round(now, 6)

    def _laser(self, record: dict[str, Any], events: list[Any]) -> None:
        end = record["at_s"] + record["duration_s"]
        for event in events:
            if event.type == "scan_stale" and record["detected_s"] is None:
                record["detected_s"] = round(event.stamp, 6)
                stamp = event.data.get("scan_stamp")
                if stamp is not None:
                    stale_at = float(stamp) + 2.0 * self.laser_period_s
                    record["stop_delay_s"] = round(max(0.0, event.stamp - stale_at), 6)
            elif (
                event.type == "scan_fresh"
                and record["detected_s"] is not None
                and record["recovered_s"] is None
                and event.stamp >= end - 1e-9
            ):
                record["recovered_s"] = round(event.stamp, 6)

    def report(self, tasks_survived: bool) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
        """The ``faults`` block and its check (none without faults)."""
        expect = self.expect
        entries = []
        for record in self.records:
            entry = dict(record)
            entry["survived"] = tasks_survived
            entry["ok"] = tasks_survived and self._ok(entry, expect)
            entries.append(entry)
        if not entries:
            return [], []
        failed = [f"{e['kind']}@{e['at_s']:g}" for e in entries if not e["ok"]]
        check = {
            "name": "faults.ok",
            "value": ", ".join(failed) or "all survived",
            "min": "all survived",
            "ok": not failed,
        }
        return entries, [check]

    @staticmethod
    def _ok(entry: dict[str, Any], expect: ExpectSpec) -> bool:
        kind, at = entry["kind"], entry["at_s"]
        detected, recovered = entry["detected_s"], entry["recovered_s"]
        if kind == "kidnap":
            return (
                detected is not None
                and detected - at <= expect.max_lost_detection_s
                and recovered is not None
                and recovered - at <= expect.max_relocalization_s
                and entry["moved_m"] <= expect.max_moved_while_lost_m
            )
        if kind in ("laser_dropout", "laser_freeze"):
            return (
                entry["stop_delay_s"] is not None
                and entry["stop_delay_s"] <= expect.max_stale_stop_s
                and recovered is not None
            )
        if kind == "odometry_slip":
            return entry["max_error_m"] <= expect.max_slip_error_m and recovered is not None
        if kind == "actor_crash":
            return detected is not None and recovered is not None
        if kind == "camera_blackout":  # not noticed at all is fine: no image was wanted
            return detected is None or recovered is not None
        return recovered is not None

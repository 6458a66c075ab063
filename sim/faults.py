"""The simulator's side of fault injection: what the sensors and the base suffer, and when.

A scenario's ``[[faults]]`` are world, like its boxes and people: no algorithm actor is
given them. The simulator driver (:class:`sim.driver.SimActor`) asks this schedule, at each
of its steps, what is wrong at that sim time, and applies it to what it publishes:

* ``kidnap``: the robot is teleported once, at the first laser instant at or after
  ``at_s`` (the odometry does not see the jump: a robot carried away does not turn its
  wheels);
* ``laser_dropout``: no scan is published; ``laser_freeze``: the last scan is published
  again, with its old stamp (a driver that hangs and repeats itself);
* ``camera_blackout``: camera images render black (no depth);
* ``odometry_slip``: the odometry increment is ``scale`` times the true one.

``actor_crash`` is the runtime's (:meth:`actors.runtime.Runtime.inject_crash`), not the
simulator's. Times are sim seconds; an interval fault is active on ``[at_s, at_s +
duration_s)``. Pure bookkeeping, no pybullet: the driver does the applying.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from robocog.scenario import KidnapFault, OdometrySlipFault, SensorFault

SensorOrMotion = KidnapFault | SensorFault | OdometrySlipFault


class FaultSchedule:
    """The sensor and motion faults of one run, asked by sim time."""

    def __init__(self, faults: Sequence[object]) -> None:
        self.kidnaps = sorted(
            (f for f in faults if isinstance(f, KidnapFault)), key=lambda f: f.at_s
        )
        self.intervals = [f for f in faults if isinstance(f, SensorFault | OdometrySlipFault)]
        self._next_kidnap = 0

    def kidnap_due(self, now: float, laser_instant: bool) -> np.ndarray | None:
        """The pose (3,) to teleport to now, once per kidnap; only at a laser instant."""
        if not laser_instant or self._next_kidnap >= len(self.kidnaps):
            return None
        fault = self.kidnaps[self._next_kidnap]
        if now + 1e-9 < fault.at_s:
            return None
        self._next_kidnap += 1
        return np.asarray(fault.to, dtype=float)

    def _active(self, kind: str, now: float) -> SensorFault | OdometrySlipFault | None:
        for fault in self.intervals:
            if fault.kind == kind and fault.at_s - 1e-9 <= now < fault.at_s + fault.duration_s - 1e-9:
                return fault
        return None

    def laser_mode(self, now: float) -> str:
        """``ok``, ``dropout`` or ``freeze`` at sim time ``now``."""
        if self._active("laser_dropout", now) is not None:
            return "dropout"
        if self._active("laser_freeze", now) is not None:
            return "freeze"
        return "ok"

    def camera_black(self, now: float) -> bool:
        return self._active("camera_blackout", now) is not None

    def odometry_scale(self, now: float) -> float:
        fault = self._active("odometry_slip", now)
        return float(fault.scale) if isinstance(fault, OdometrySlipFault) else 1.0

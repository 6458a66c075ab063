"""How the arm moves between two configurations: the timing of a joint-space path.

:class:`JointTrajectory` times straight joint-space segments so that on each segment the joint
that moves most goes at the given speed (rad/s) and the others arrive with it; the arm actor
samples it at its rate. Pure and frozen, taken out of the arm actor so it is tested on its
own. Which configuration to move to (the IK restart policy) is :mod:`robocog.arm.ik_policy`.
:func:`short_only_at_limits` tells a joint stopped at its stop from one still on its way.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from robocog.geometry import Array


@dataclass(frozen=True)
class JointTrajectory:
    """Straight joint-space segments through ``configs`` (N, J) rad, with ``times`` (N,)
    seconds from the motion's start at each configuration, so that on each segment the
    joint that moves most goes at ``speed`` rad/s."""

    configs: Array
    times: Array

    @classmethod
    def through(cls, configs: Array, speed: float) -> JointTrajectory:
        configs = np.atleast_2d(np.asarray(configs, dtype=float))
        steps = np.abs(np.diff(configs, axis=0)).max(axis=1) if len(configs) > 1 else np.zeros(0)
        return cls(configs, np.concatenate([[0.0], np.cumsum(steps / speed)]))

    @property
    def duration_s(self) -> float:
        return float(self.times[-1])

    def at(self, elapsed_s: float) -> Array:
        """The configuration ``elapsed_s`` seconds after the start (the first one before the
        start, the last one after the end)."""
        if elapsed_s >= self.times[-1]:
            return self.configs[-1].copy()
        if elapsed_s < 0.0:
            return self.configs[0].copy()
        index = int(np.searchsorted(self.times, elapsed_s, side="right")) - 1
        span = self.times[index + 1] - self.times[index]
        fraction = 0.0 if span <= 0.0 else (elapsed_s - self.times[index]) / span
        return self.configs[index] + fraction * (self.configs[index + 1] - self.configs[index])


def short_only_at_limits(q: Array, goal: Array, lower: Array, upper: Array,
                         tolerance: float, margin: float) -> bool:
    """Whether the joints ``q`` (J,) rad fall short of ``goal`` (J,) by more than
    ``tolerance`` somewhere, and only in joints whose goal lies within ``margin`` of their
    limit (``lower``, ``upper``). An arm standing still so is at its stops: an encoder off
    toward a limit puts such a goal beyond the real joint's reach, and waiting changes
    nothing (the arm actor then counts it settled instead of waiting out its timeout)."""
    short = np.abs(np.asarray(q) - goal) > tolerance
    near_limit = np.minimum(goal - lower, upper - goal) < margin
    return bool(short.any() and np.all(near_limit[short]))

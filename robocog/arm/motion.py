"""How the arm moves between configurations: trajectory timing and the IK restart policy.

Pure functions and a frozen dataclass, taken out of the arm actor so they can be tested on
their own and reused (the benchmark, a real arm's driver):

* :class:`JointTrajectory` times straight joint-space segments so that on each segment the
  joint that moves most goes at the given speed (rad/s); the others arrive with it.
* :func:`ik_near` answers "a collision-free IK solution for this target near this
  configuration": the arm is redundant, and its calibration error is another on another IK
  branch, where the visual servo would start over. So the answer is the solution from the
  current configuration if it succeeds; else the best of restarts seeded around it (spreads
  :data:`IK_SPREAD_RAD`, four each), preferring a success that moves no joint more than
  :data:`MAX_IK_JUMP_RAD`, then the best near miss (``success`` False: the servo measures
  against what was sent), and only when nothing is near, the answer that moves least. A new
  reach (``anywhere``) also tries random restarts and takes the first success.

The restarts are drawn from a generator seeded with ``seed`` on every call, so the same
question always gets the same answer, whatever was asked before (a run stays a function of
its scenario and seed).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from robocog.arm.kinematics import ArmKinematics, IKResult
from robocog.geometry import Array, Mat4

IK_SPREAD_RAD = (0.15, 0.4)  # spreads (rad, every joint) of the restarts around the seed
IK_RESTARTS_PER_SPREAD = 4
MAX_IK_JUMP_RAD = 1.0  # a servo correction never moves a joint further than this (rad)
IK_RESTART_SEED = 0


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


def ik_score(result: IKResult) -> float:
    """How far a near miss is from its target: metres + 0.1 x radians."""
    return result.pos_err + 0.1 * result.rot_err


def largest_joint_move(result: IKResult, q_seed: Array) -> float:
    """The largest joint motion (rad) from ``q_seed`` to the solution."""
    return float(np.max(np.abs(result.q - q_seed)))


def ik_near(
    kin: ArmKinematics,
    target: Mat4,
    q_seed: Array,
    *,
    anywhere: bool = False,
    seed: int = IK_RESTART_SEED,
) -> IKResult | None:
    """Collision-free IK for ``target`` (``base_link``) near ``q_seed`` (rad), or None when
    every answer collides; the policy is in the module docstring."""
    result = kin.ik(target, q_init=q_seed, random_restarts=0, collision_free=True)
    if result.success:
        return result
    rng = np.random.default_rng(seed)
    tries = [result]
    for spread in IK_SPREAD_RAD:
        for _ in range(IK_RESTARTS_PER_SPREAD):
            start = kin.clip(q_seed + rng.normal(0.0, spread, kin.n_joints))
            tries.append(kin.ik(target, q_init=start, random_restarts=0, collision_free=True))
    if anywhere:
        tries.append(kin.ik(target, random_restarts=10, collision_free=True, rng=rng))
    free = [r for r in tries if not kin.in_collision(r.q)]
    successes = [r for r in free if r.success]
    if anywhere and successes:
        return successes[0]

    def jump(r: IKResult) -> float:
        return largest_joint_move(r, q_seed)

    near = [r for r in successes if jump(r) <= MAX_IK_JUMP_RAD]
    if near:
        return min(near, key=jump)
    near_misses = [r for r in free if jump(r) <= MAX_IK_JUMP_RAD]
    if near_misses:
        return min(near_misses, key=ik_score)
    return min(successes or free, key=jump) if free else None

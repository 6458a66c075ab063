"""Which IK answer the arm is sent to: the policy of the visual servo's corrections.

The arm is redundant (7 joints for a 6D hand pose), and a mis-calibrated arm's error depends
on the configuration: a corrected target solved on another IK branch (elbow up instead of down)
lands with another error, and the servo starts over. So a correction is solved *near* the
configuration the arm stands in, and an answer that would jump is taken only when nothing near
exists. Pure: kinematics in, an :class:`IKResult` out; the arm actor and the servo benchmark
share it.
"""

from __future__ import annotations

import numpy as np

from collections.abc import Sequence

from robocog.arm.kinematics import ArmKinematics, Box, IKResult
from robocog.geometry import Array, Mat4

IK_SPREAD_RAD = (0.15, 0.4)  # spreads of the restarts seeded around the current configuration
RESTARTS_PER_SPREAD = 4
MAX_IK_JUMP_RAD = 1.0  # a servo correction never moves a joint further than this (rad)
RESTART_SEED = 0  # the restarts are the same at every call: a reach is reproducible


def ik_score(result: IKResult) -> float:
    """How near a miss is: position error (m) plus a tenth of the rotation error (rad)."""
    return result.pos_err + 0.1 * result.rot_err


def joint_jump(result: IKResult, q_from: Array) -> float:
    """The largest joint motion (rad) from ``q_from`` to the answer."""
    return float(np.max(np.abs(result.q - q_from)))


def ik_near(
    kin: ArmKinematics,
    target: Mat4,
    q_seed: Array,
    *,
    anywhere: bool = False,
    obstacles: Sequence[Box] | None = None,
) -> IKResult | None:
    """Collision-free IK for ``target`` (4x4, base_link) near ``q_seed`` (7,) rad, or None
    when every answer collides.

    From ``q_seed`` first; on a miss, from restarts seeded around it (and, when ``anywhere``,
    from random ones). The answer is the success that moves no joint more than
    :data:`MAX_IK_JUMP_RAD`, else the best near miss (``success`` False: the servo measures
    against what was sent, so a miss is not read as arm error), and only when nothing is near,
    the answer that moves least. ``anywhere`` (a new reach, not a correction) takes the first
    success. ``obstacles``: boxes (centre, size) in base_link every answer keeps clear of.
    """
    result = kin.ik(target, q_init=q_seed, random_restarts=0, collision_free=True,
                    extra_obstacles=obstacles)
    if result.success:
        return result
    rng = np.random.default_rng(RESTART_SEED)
    tries = [result]
    for spread in IK_SPREAD_RAD:
        for _ in range(RESTARTS_PER_SPREAD):
            seed = kin.clip(q_seed + rng.normal(0.0, spread, kin.n_joints))
            tries.append(kin.ik(target, q_init=seed, random_restarts=0, collision_free=True,
                                extra_obstacles=obstacles))
    if anywhere:
        tries.append(kin.ik(target, random_restarts=10, collision_free=True, rng=rng,
                            extra_obstacles=obstacles))
    free = [r for r in tries if not kin.in_collision(r.q, obstacles)]
    successes = [r for r in free if r.success]
    if anywhere and successes:
        return successes[0]
    near = [r for r in successes if joint_jump(r, q_seed) <= MAX_IK_JUMP_RAD]
    if near:
        return min(near, key=lambda r: joint_jump(r, q_seed))
    near_misses = [r for r in free if joint_jump(r, q_seed) <= MAX_IK_JUMP_RAD]
    if near_misses:
        return min(near_misses, key=ik_score)
    return min(successes or free, key=lambda r: joint_jump(r, q_seed)) if free else None

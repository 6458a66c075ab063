"""Moving the hand along straight lines with the arm held inside the base's footprint.

Carrying a cup through a flat's doors asks two things of the arm that a grid path or a single
straight joint motion do not give:

- *the held object stays upright on the way*: a straight joint motion to an IK answer on
  another branch swings the hand through tilted poses (a cup held by friction slides out or
  is dragged through the torso);
- *nothing sticks out of the disc the navigation drives* (``robot.radius`` about the base's
  axis): the first IK answer of a pose in front of the torso may put the elbow 0.46 m out,
  where it touched door jambs the base itself cleared.

So the hand goes along straight segments through given poses, in short steps (position and
heading interpolated, its back kept up: the held object upright), each step solved by IK
from the last configuration (no jump to another branch). The arm has 7 joints for a 6-D hand
pose: in the one spare direction (the elbow's swivel) every step also pulls the arm's
collision shapes toward the base's axis, by gradient steps in the Jacobian's null space,
penalising how far each shape reaches beyond ``radius``. The answer is the chain of
configurations (to be executed as one joint trajectory), or None when a step has no IK
answer near the last or collides.

:func:`footprint` measures what a configuration sticks out: the largest horizontal distance
of the arm's collision shapes from the base's axis. :func:`compact_answer` is the empty
hand's shortcut: nothing to keep upright, so one straight joint motion to an IK answer of the
pose pulled inside the radius (the least joint travel of a few). :func:`swing_tilt` says how
far a straight joint motion leans a held object.

Pure and synchronous (pinocchio and coal shapes only). Frames: ``base_link``, metres, rad;
the poses are the kinematics' tip frame (``grasp_frame``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import coal
import numpy as np
import pinocchio as pin

from robocog.arm.kinematics import ArmKinematics, Box
from robocog.geometry import Array, Mat4, make_transform

STEP_M = 0.02  # the hand's largest step along a segment, m
STEP_RAD = 0.12  # ... and its largest turn, rad
PULL_STEPS = 3  # null-space pulls per step
PULL_RAD = 0.05  # the largest joint change of one pull, rad
SETTLE_PULLS = 30  # pulls at the last pose
CENTRE_WEIGHT = 0.01  # the joint-centring term's weight, m^2 per unit of range^2
MAX_STEP_JUMP_RAD = 0.35  # a step moving a joint more than this is a branch change: refused
MAX_STEP_MISS_M = 0.03  # a step's IK answer may miss its pose by this (a joint limit), m


def _yaw(tip: Mat4) -> float:
    """Heading (rad, base_link) of a hand's approach axis (its z)."""
    return math.atan2(tip[1, 2], tip[0, 2])


def hand_pose(position: Sequence[float], yaw: float) -> Mat4:
    """base_T_tip with the hand's back up (x axis = base z) and its approach (z) at ``yaw``."""
    z_axis = np.array([math.cos(yaw), math.sin(yaw), 0.0])
    x_axis = np.array([0.0, 0.0, 1.0])
    return make_transform(np.column_stack([x_axis, np.cross(z_axis, x_axis), z_axis]),
                          np.asarray(position, dtype=float))


def line_poses(start: Mat4, waypoints: Sequence[Mat4]) -> list[Mat4]:
    """Hand poses from ``start`` (excluded) through each of ``waypoints`` (included), straight
    in position and heading, back up, spaced at most STEP_M and STEP_RAD."""
    poses: list[Mat4] = []
    here, heading = np.asarray(start[:3, 3], dtype=float), _yaw(start)
    for waypoint in waypoints:
        there = np.asarray(waypoint[:3, 3], dtype=float)
        turn = math.remainder(_yaw(waypoint) - heading, 2.0 * math.pi)
        count = max(1, math.ceil(max(np.linalg.norm(there - here) / STEP_M, abs(turn) / STEP_RAD)))
        for i in range(1, count + 1):
            t = i / count
            poses.append(hand_pose((1.0 - t) * here + t * there, heading + t * turn))
        here, heading = there, heading + turn
    return poses


def _shape_points(kin: ArmKinematics, q: Array) -> list[tuple[int, Array, float]]:
    """The arm's moving collision shapes at ``q``: (parent joint id, points (k, 3) base_link,
    reach about them, m). A cylinder is its axis' two ends and its radius; a box its eight
    corners; anything else its centre and its bounding radius."""
    pin.updateGeometryPlacements(kin.model, kin.data, kin.geometry, kin.geometry_data, kin._to_pin(q))
    shapes = []
    for index, item in enumerate(kin.geometry.geometryObjects):
        if item.parentJoint == 0:
            continue
        placement = kin.geometry_data.oMg[index]
        rotation, origin = placement.rotation, placement.translation
        shape = item.geometry
        if isinstance(shape, coal.Cylinder):
            ends = np.array([[0.0, 0.0, -shape.halfLength], [0.0, 0.0, shape.halfLength]])
            shapes.append((item.parentJoint, origin + ends @ rotation.T, float(shape.radius)))
        elif isinstance(shape, coal.Box):
            half = np.asarray(shape.halfSide, dtype=float)
            corners = np.array([[a, b, c] for a in (-1, 1) for b in (-1, 1) for c in (-1, 1)]) * half
            shapes.append((item.parentJoint, origin + corners @ rotation.T, 0.0))
        else:
            shape.computeLocalAABB()
            shapes.append((item.parentJoint, origin[None, :], float(shape.aabb_radius)))
    return shapes


def footprint(kin: ArmKinematics, q: Array) -> float:
    """The largest horizontal distance (m) of the arm's collision shapes from the base's
    axis (base_link z) at ``q`` (7,) rad."""
    return max(float(np.max(np.hypot(points[:, 0], points[:, 1]))) + reach
               for _, points, reach in _shape_points(kin, q))


def _overreach(kin: ArmKinematics, q: Array, radius: float) -> tuple[float, Array]:
    """sum of (distance beyond ``radius``)^2 over the shapes' points, and its gradient (7,)."""
    q_pin = kin._to_pin(q)
    pin.computeJointJacobians(kin.model, kin.data, q_pin)
    cost, gradient = 0.0, np.zeros(kin.model.nv)
    for joint, points, reach in _shape_points(kin, q):
        jacobian = pin.getJointJacobian(kin.model, kin.data, joint, pin.LOCAL_WORLD_ALIGNED)
        origin = kin.data.oMi[joint].translation
        for point in points:
            distance = float(math.hypot(point[0], point[1]))
            excess = distance + reach - radius
            if excess <= 0.0 or distance < 1e-9:
                continue
            cost += excess * excess
            arm = point - origin  # the point's velocity: v + w x arm
            linear = jacobian[:3] - np.cross(arm, jacobian[3:].T).T
            gradient += 2.0 * excess * (point[:2] / distance) @ linear[:2]
    gradient = gradient[kin._q_index]
    # and a little of the joints' distance from the middle of their range (away from the
    # limits, where the next step's answer would have to jump or bend the wrist into the arm)
    middle, half = 0.5 * (kin.upper + kin.lower), 0.5 * (kin.upper - kin.lower)
    spread = (np.asarray(q) - middle) / half
    cost += CENTRE_WEIGHT * float(spread @ spread)
    gradient += CENTRE_WEIGHT * 2.0 * spread / half
    return cost, gradient


def _pull(kin: ArmKinematics, q: Array, target: Mat4, radius: float,
          obstacles: Sequence[Box] | None) -> Array:
    """One null-space step of ``q`` (at ``target``) toward less overreach, kept when the
    re-solved IK still reaches ``target``, is free and overreaches less."""
    cost, gradient = _overreach(kin, q, radius)
    jacobian = kin.jacobian(q)
    null = np.eye(kin.n_joints) - np.linalg.pinv(jacobian) @ jacobian
    step = -null @ gradient
    largest = float(np.max(np.abs(step)))
    if largest < 1e-9:
        return q
    step *= PULL_RAD / largest
    moved = kin.ik(target, q_init=kin.clip(q + step), random_restarts=0, max_iters=50)
    if not moved.success or kin.in_collision(moved.q, obstacles):
        return q
    if _overreach(kin, moved.q, radius)[0] >= cost:
        return q
    return moved.q


def compact_path(
    kin: ArmKinematics,
    q_start: Array,
    waypoints: Sequence[Mat4],
    radius: float | None,
    obstacles: Sequence[Box] | None = None,
) -> Array | None:
    """Configurations (N, 7) rad from ``q_start`` taking the tip (base_T_tip) along straight
    lines through ``waypoints``, the arm pulled inside ``radius`` m of the base's axis where
    the hand's pose allows (None: only the joints' pull toward the middle of their ranges);
    the last one
    reaches the last waypoint exactly. None when a step
    has no collision-free IK answer near the last configuration (a branch change)."""
    q = kin.clip(np.asarray(q_start, dtype=float))
    configs = [q]
    poses = line_poses(kin.fk(q), waypoints)
    for number, pose in enumerate(poses):
        last = number == len(poses) - 1
        answer = kin.ik(pose, q_init=q, random_restarts=0, max_iters=100)
        if last and not answer.success:
            return None
        if answer.pos_err > MAX_STEP_MISS_M or kin.in_collision(answer.q, obstacles):
            return None
        if float(np.max(np.abs(answer.q - q))) > MAX_STEP_JUMP_RAD:
            return None
        q = answer.q
        if answer.success:
            for _ in range(SETTLE_PULLS if last else PULL_STEPS):
                q = _pull(kin, q, pose, math.inf if radius is None else radius, obstacles)
        configs.append(q)
    path = [configs[0]]
    for config in configs[1:]:  # the pulls' joint changes add up: keep every step short
        previous = path[-1]
        count = math.ceil(float(np.max(np.abs(config - previous))) / MAX_STEP_JUMP_RAD)
        for i in range(1, count):
            path.append(previous + (config - previous) * (i / count))
        path.append(config)
    return np.array(path)


def compact_answer(
    kin: ArmKinematics,
    q_start: Array,
    target: Mat4,
    radius: float,
    max_footprint: float,
    limit_margin: float,
    obstacles: Sequence[Box] | None = None,
    check_step: float = 0.05,
    seeds: int = 6,
) -> Array | None:
    """A configuration (7,) rad reaching ``target`` (base_T_tip) exactly, pulled inside
    ``radius`` m of the base's axis (:func:`compact_path` at the pose), whose
    :func:`footprint` is within ``max_footprint`` m and joined to ``q_start`` by a
    collision-free straight joint motion (checked every ``check_step`` rad); of the IK
    answers of ``seeds`` seeded restarts (the same pose gets the same answers every time),
    the one with the least joint travel, preferring those ``limit_margin`` rad inside every
    joint limit. None when none qualifies. The motion may turn the hand: for an empty hand
    only."""
    best: tuple[tuple[bool, float], Array] | None = None
    for seed in range(seeds):
        solution = kin.ik(target, random_restarts=15, collision_free=True,
                          rng=np.random.default_rng(seed), extra_obstacles=obstacles)
        if not solution.success:
            continue
        pulled = compact_path(kin, solution.q, [target], radius, obstacles)
        if pulled is None:
            continue
        end = pulled[-1]
        margin = float(np.min(np.minimum(end - kin.lower, kin.upper - end)))
        key = (margin < limit_margin, float(np.max(np.abs(end - np.asarray(q_start)))))
        if (footprint(kin, end) <= max_footprint and (best is None or key < best[0])
                and kin.motion_free(q_start, end, check_step, obstacles)):
            best = (key, end)
    return None if best is None else best[1]


def swing_tilt(kin: ArmKinematics, q_start: Array, q_end: Array, step: float = 0.05) -> float:
    """The largest tilt (rad) of the hand's back from straight up along the straight joint
    motion from ``q_start`` to ``q_end`` (7,) rad, sampled every ``step`` rad of the joint that
    moves most: how far a held upright object leans on the way."""
    q_start, q_end = np.asarray(q_start, dtype=float), np.asarray(q_end, dtype=float)
    count = max(1, math.ceil(float(np.max(np.abs(q_end - q_start))) / step))
    return max(math.acos(float(np.clip(kin.fk(q_start + (q_end - q_start) * (i / count))[2, 0],
                                       -1.0, 1.0)))
               for i in range(count + 1))

"""Fetching an object from a table: where the base stands, the hand's poses, the grasp check.

BringMe (paper §1, issue #10) joins the two graphs: G_B takes the base next to a table, G_A
takes the hand to the object. Which base pose is good depends on the arm: the hand reaches
an upright cup with the grid's own grasp orientation (approach along the base's x, the
hand's back up, fingers closing along the base's y) only in a band in front of the right
shoulder. So this module, pure and synchronous:

- :func:`approach_pose` picks the base pose ``(x, y, yaw)`` in the world next to a table so
  that the object's estimated position falls in that band, the pre-grasp and grasp hand
  positions are in covered cells of G_A (a predicate from the caller), and the base itself is
  clear of the map (another predicate, the planner's). Candidates stand square to each edge
  of the table, slid along it; the best is the one whose object position is nearest the
  band's sweet spot, then the shortest trip.
- :func:`grasp_poses` gives the pinch-frame poses of a top-down-entry side grasp: above the
  object (pre-grasp), then straight down around it (grasp), then lifted. The fingers open to
  0.10 m, so the descent straddles a cup of up to 0.09 m.
- :func:`check_grasp` and :func:`holding` judge a grasp from the robot's own senses: the
  fingers' opening (their encoders), the object seen in the hand (the markerless detector
  on the head camera) and lifted off the table.

Frames: world (x, y on the floor, z up) and ``base_link``; metres, radians.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from robocog.geometry import Array, Mat4, make_transform

REACH_X = (0.50, 0.62)  # the object's x in base_link that the forward grasp reaches
REACH_Y = (-0.34, -0.14)  # ... and its y (the arm is on the right)
SWEET_SPOT = (0.55, -0.24)
PREGRASP_UP_M = 0.12  # the pre-grasp is this far above the grasp
LIFT_M = 0.06
PINCH_SHORT_M = 0.012
EDGE_SLIDE_M = (-0.08, -0.04, 0.0, 0.04, 0.08)  # along-edge shifts around the ideal spot


@dataclass(frozen=True)
class Table:
    """A table as the robot knows it (the map): centre (2,) world, size (w, d), yaw, height."""

    center: tuple[float, float]
    size: tuple[float, float]
    yaw: float
    height: float


@dataclass(frozen=True)
class ApproachChoice:
    """A base pose ``pose`` (x, y, yaw) world; where the object then is in base_link
    (``object_base`` (2,)); ``score`` (lower is better)."""

    pose: Array
    object_base: Array
    score: float


def to_base(pose: Sequence[float], point: Sequence[float]) -> Array:
    """A world point (2,) in the frame of base pose (x, y, yaw)."""
    c, s = math.cos(pose[2]), math.sin(pose[2])
    dx, dy = point[0] - pose[0], point[1] - pose[1]
    return np.array([c * dx + s * dy, -s * dx + c * dy])


def to_world(pose: Sequence[float], point: Sequence[float]) -> Array:
    """A base-frame point (2,) of base pose (x, y, yaw) in the world."""
    c, s = math.cos(pose[2]), math.sin(pose[2])
    return np.array([pose[0] + c * point[0] - s * point[1], pose[1] + s * point[0] + c * point[1]])


def in_reach(object_base: Sequence[float], margin: float = 0.0) -> bool:
    """Whether an object at base_link (x, y) lies in the forward grasp's band."""
    x, y = object_base[0], object_base[1]
    return (REACH_X[0] + margin <= x <= REACH_X[1] - margin
            and REACH_Y[0] + margin <= y <= REACH_Y[1] - margin)


def approach_pose(
    table: Table,
    object_xy: Sequence[float],
    standoff_m: float,
    base_free: Callable[[Array], bool],
    arm_covered: Callable[[Array], bool] | None = None,
    start_xy: Sequence[float] | None = None,
    object_z: float | None = None,
) -> ApproachChoice | None:
    """The base pose to grasp (or put down) an object at ``object_xy`` (world) on ``table``.

    standoff_m: the least distance of the base centre from a table edge (the planner's
    clearance from the edge, plus room for the elbow); farther when the object is near the
    edge, so that it lands at SWEET_SPOT's x. base_free(xy (2,) world) says the base may stand
    there (the planner's map check); arm_covered(p (3,) base_link) that G_A has a covered
    cell there (pre-grasp and grasp hand positions are checked; None: not checked).
    object_z: the object's centre height (default the table's height + 0.05 m). None when no
    candidate puts the object in reach.
    """
    cx, cy = table.center
    c, s = math.cos(table.yaw), math.sin(table.yaw)
    along_w = np.array([c, s])  # the table's width axis
    along_d = np.array([-s, c])
    half_w, half_d = 0.5 * table.size[0], 0.5 * table.size[1]
    centre = np.array([cx, cy])
    local = np.array([(np.asarray(object_xy) - centre) @ along_w, (np.asarray(object_xy) - centre) @ along_d])
    z = table.height + 0.05 if object_z is None else object_z
    best: ApproachChoice | None = None
    # each edge: (outward normal, edge's distance from the centre, tangent)
    edges = [(along_d, half_d, along_w, local[1], local[0]),
             (-along_d, half_d, along_w, -local[1], local[0]),
             (along_w, half_w, along_d, local[0], local[1]),
             (-along_w, half_w, along_d, -local[0], local[1])]
    for normal, half, tangent, depth_coordinate, along in edges:
        inward = half - depth_coordinate  # the object's distance from this edge, m
        # stand back from the edge so that the object lands at the sweet spot's x, but never
        # closer than standoff_m (the elbow, below the hand, must stay off the table's front)
        stand = max(standoff_m, SWEET_SPOT[0] - inward)
        base_x = stand + inward  # the object's x in base_link when standing square
        if not REACH_X[0] <= base_x <= REACH_X[1]:
            continue
        yaw = math.atan2(-normal[1], -normal[0])  # facing the table
        right = np.array([math.sin(yaw), -math.cos(yaw)])  # the base's -y in the world
        edge_point = centre + normal * (half + stand) + tangent * along
        for slide in EDGE_SLIDE_M:
            # the object should be SWEET_SPOT[1] to the base's left (negative: to its right)
            position = edge_point + right * SWEET_SPOT[1] + tangent * slide
            pose = np.array([position[0], position[1], yaw])
            object_base = to_base(pose, object_xy)
            if not in_reach(object_base) or not base_free(position):
                continue
            if arm_covered is not None:
                grasp = np.array([object_base[0], object_base[1], z])
                if not (arm_covered(grasp) and arm_covered(grasp + [0.0, 0.0, PREGRASP_UP_M])):
                    continue
            score = float(np.hypot(object_base[0] - SWEET_SPOT[0], object_base[1] - SWEET_SPOT[1]))
            if start_xy is not None:
                score += 0.02 * float(np.hypot(position[0] - start_xy[0], position[1] - start_xy[1]))
            if best is None or score < best.score:
                best = ApproachChoice(pose, object_base, score)
    return best


def grasp_poses(object_base: Sequence[float], grasp_height: float) -> dict[str, Mat4]:
    """base_T_pinch (4x4) of the grasp's steps for an object whose axis stands at
    ``object_base`` (x, y) base_link: ``pregrasp`` (PREGRASP_UP_M above), ``grasp`` (pinch
    at ``grasp_height``, m, base_link), ``lift`` (LIFT_M above the grasp). Orientation: the
    grid's grasp (approach along base x, the hand's back up, fingers closing along y)."""
    z_axis, x_axis = np.array([1.0, 0.0, 0.0]), np.array([0.0, 0.0, 1.0])
    rotation = np.column_stack([x_axis, np.cross(z_axis, x_axis), z_axis])
    # the pinch a little short of the axis: the palm's face is 0.04 m behind the pinch
    # point, so this leaves it 1.7 cm from a 0.035 m cup on the way down
    base = np.array([object_base[0] - PINCH_SHORT_M, object_base[1], grasp_height])
    return {
        "pregrasp": make_transform(rotation, base + [0.0, 0.0, PREGRASP_UP_M]),
        "grasp": make_transform(rotation, base),
        "lift": make_transform(rotation, base + [0.0, 0.0, LIFT_M]),
    }


def _horizontal_hand(yaw_deg: float, position: Sequence[float]) -> Mat4:
    """base_T_pinch with the hand's back up and its approach turned ``yaw_deg`` from x."""
    yaw = math.radians(yaw_deg)
    z_axis = np.array([math.cos(yaw), math.sin(yaw), 0.0])
    x_axis = np.array([0.0, 0.0, 1.0])
    return make_transform(np.column_stack([x_axis, np.cross(z_axis, x_axis), z_axis]),
                          np.asarray(position, dtype=float))


def tuck_pose() -> Mat4:
    """base_T_pinch of the ready pose: the grasp's own orientation, high above the grasp band
    (above any table), so that every move between it and a table is a short direct one. The
    hand is then 0.6 m ahead of the base's centre: it is taken only next to a table. At
    x = 0.55 m its IK answers keep the elbow 0.26 rad inside its limit; at 0.50 m every
    answer bent the elbow to 2.02 of 2.09 rad, beyond the reach of an arm whose encoder is
    4.5 deg off toward the limit (the joint stopped short and never settled)."""
    return _horizontal_hand(0.0, (0.55, -0.25, 1.15))


def retract_pose() -> Mat4:
    """base_T_pinch of the hand drawn back beside the right shoulder from a lift, in the
    grasp's own orientation (reached along a straight line, the object upright). From
    there a straight joint motion turns the hand to :func:`carry_pose` leaning a held
    object about 18 deg on its best IK answer; straight from the lift, every answer leant
    it 58-83 deg (the cup slid out of the fingers of one arm draw). The line itself cannot
    turn the hand: past about 50 deg of turn the wrist meets the forearm."""
    return _horizontal_hand(0.0, (0.49, -0.35, 1.07))


def carry_pose() -> Mat4:
    """base_T_pinch of the carrying pose, for driving: the hand turned 150 deg in, in front of
    the torso, the object upright within the base's footprint and above any table."""
    return _horizontal_hand(150.0, (0.25, -0.05, 1.1))


def stowed_pose() -> Mat4:
    """base_T_pinch of the stowed carrying pose, for driving through doors: the hand turned
    130 deg in, in front of the torso's left, the object upright 0.19 m from the base's axis.
    Reached from :func:`carry_pose` along a straight line with the arm pulled in
    (:func:`robocog.arm.stow.compact_path`), it keeps the whole arm within the base's
    0.28 m (the first IK answer of :func:`carry_pose` puts the elbow 0.46 m out). The
    fingers' lowest point is 0.93 m up, above 0.8 m boxes: at 0.85 m the outer finger of
    the miscalibrated arm (a few centimetres off the model's) touched such a box the base
    drove close by."""
    return _horizontal_hand(130.0, (0.12, 0.15, 0.95))


@dataclass(frozen=True)
class GraspCheck:
    ok: bool
    reason: str
    gap_m: float


def finger_gap(left_m: float, right_m: float) -> float:
    """The gap between the fingers' inner faces (m) from their encoders."""
    return float(left_m + right_m)


def holding(gap_m: float, radius: float, slack_m: float = 0.012) -> bool:
    """Whether closed fingers with this gap hold an object of this radius: they stopped on
    it, not closed past it (a dropped object lets them close to zero)."""
    return gap_m >= 2.0 * radius - slack_m


def check_grasp(
    gap_m: float,
    radius: float,
    seen_offset_m: float | None,
    lifted_m: float | None,
    *,
    max_offset_m: float = 0.04,
    min_lift_m: float = 0.025,
) -> GraspCheck:
    """Judge a grasp after the lift from the robot's senses: the fingers' ``gap_m``; the
    object as the head camera sees it, ``seen_offset_m`` from the pinch point (None: not
    seen) and ``lifted_m`` above the table (its lowest point; None: not seen)."""
    if not holding(gap_m, radius):
        return GraspCheck(False, f"fingers closed to {gap_m * 1e3:.0f} mm: nothing held", gap_m)
    if gap_m > 2.0 * radius + 0.015:
        return GraspCheck(False, f"fingers stopped at {gap_m * 1e3:.0f} mm: not on the object", gap_m)
    if seen_offset_m is None or lifted_m is None:
        return GraspCheck(False, "the object is not seen in the hand", gap_m)
    if seen_offset_m > max_offset_m:
        return GraspCheck(False, f"the object is seen {seen_offset_m * 1e3:.0f} mm from the hand", gap_m)
    if lifted_m < min_lift_m:
        return GraspCheck(False, f"the object is only {lifted_m * 1e3:.0f} mm off the table", gap_m)
    return GraspCheck(True, "held", gap_m)


def hand_yaw(base_T_pinch: Mat4) -> float:
    """The approach direction's heading (rad, base_link) of a hand with its back up."""
    return math.atan2(base_T_pinch[1, 2], base_T_pinch[0, 2])


def transition(start: Mat4, end: Mat4, steps: int) -> list[Mat4]:
    """``steps`` hand poses (base_T_pinch, back up) from ``start`` (excluded) to ``end``
    (included): position and heading interpolated linearly. Chained as short direct moves,
    the hand turns from the carrying pose to the table without the joint-space detours a
    single long move can take (with a poorly calibrated arm they dip into the table)."""
    a, b = hand_yaw(start), hand_yaw(end)
    turn = math.atan2(math.sin(b - a), math.cos(b - a))
    poses = []
    for i in range(1, steps + 1):
        t = i / steps
        position = (1.0 - t) * start[:3, 3] + t * end[:3, 3]
        poses.append(_horizontal_hand(math.degrees(a + t * turn), position))
    return poses

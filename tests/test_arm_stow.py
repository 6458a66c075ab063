"""The carrying pose's way in and out (robocog/arm/stow.py): straight hand lines, the arm
pulled inside the base's footprint, the held object upright on the way; the empty hand's
one-motion stow."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from robocog.arm.fetch import carry_pose, grasp_poses, retract_pose, stowed_pose, tuck_pose
from robocog.arm.kinematics import ArmKinematics, pose_error
from robocog.arm.stow import (
    MAX_STEP_JUMP_RAD,
    STEP_M,
    compact_answer,
    compact_path,
    footprint,
    hand_pose,
    line_poses,
    swing_tilt,
)
from robocog.geometry import invert_transform
from robocog.urdf import parse_urdf

URDF = Path(__file__).resolve().parent.parent / "scenarios" / "robots" / "ursus.urdf"
BASE_RADIUS_M = 0.28  # the base cylinder of ursus.urdf
INSIDE_M = 0.24  # what the bring task asks


@pytest.fixture(scope="module")
def kin() -> ArmKinematics:
    return ArmKinematics(URDF)


@pytest.fixture(scope="module")
def pinch_T_grasp() -> np.ndarray:
    urdf = parse_urdf(URDF)
    return invert_transform(invert_transform(urdf.link_pose("grasp_frame")) @ urdf.link_pose("pinch_frame"))


@pytest.fixture(scope="module")
def carrying_q(kin: ArmKinematics, pinch_T_grasp: np.ndarray) -> np.ndarray:
    """The carrying pose's configuration as the arm actor's ``anywhere`` move finds it."""
    for seed in range(4):
        answer = kin.ik(carry_pose() @ pinch_T_grasp, random_restarts=15, collision_free=True,
                        rng=np.random.default_rng(seed))
        if answer.success:
            return answer.q
    raise AssertionError("no IK answer for the carrying pose")


def _tilt(kin: ArmKinematics, q: np.ndarray) -> float:
    """The hand's back from straight up (rad): a held upright object tilts as much."""
    return math.acos(float(np.clip(kin.fk(q)[2, 0], -1.0, 1.0)))


def test_the_carrying_pose_alone_sticks_the_elbow_out_of_the_base(kin, carrying_q) -> None:
    assert footprint(kin, carrying_q) > 0.4


def test_the_stow_keeps_the_object_upright_and_ends_inside_the_base(kin, carrying_q, pinch_T_grasp) -> None:
    target = stowed_pose() @ pinch_T_grasp
    path = compact_path(kin, carrying_q, [target], INSIDE_M)
    assert path is not None
    assert footprint(kin, path[-1]) <= BASE_RADIUS_M
    assert pose_error(kin.fk(path[-1]), target)[0] < 1e-3
    assert max(_tilt(kin, q) for q in path) < 0.02
    steps = np.abs(np.diff(path, axis=0)).max(axis=1)
    assert steps.max() <= MAX_STEP_JUMP_RAD + 1e-9
    assert not any(kin.in_collision(q) for q in path)
    assert all(kin.motion_free(a, b, 0.05) for a, b in zip(path[:-1], path[1:]))

    # and back along the line, not pulled: the carrying pose again, upright all the way
    back = compact_path(kin, path[-1], [carry_pose() @ pinch_T_grasp], None)
    assert back is not None
    assert pose_error(kin.fk(back[-1]), carry_pose() @ pinch_T_grasp)[0] < 1e-3
    assert max(_tilt(kin, q) for q in back) < 0.02


def test_a_line_without_a_nearby_answer_is_refused(kin, carrying_q, pinch_T_grasp) -> None:
    # 1.5 m out: no IK answer, the path is refused rather than jumping
    far = hand_pose((1.5, 0.0, 1.0), 0.0) @ pinch_T_grasp
    assert compact_path(kin, carrying_q, [far], INSIDE_M) is None


def test_line_poses_are_short_steps_ending_on_each_waypoint(kin) -> None:
    start = hand_pose((0.5, -0.2, 1.0), 0.0)
    middle = hand_pose((0.3, 0.0, 0.9), math.radians(90.0))
    end = hand_pose((0.2, 0.1, 0.9), math.radians(130.0))
    poses = line_poses(start, [middle, end])
    positions = np.array([start[:3, 3]] + [p[:3, 3] for p in poses])
    assert np.linalg.norm(np.diff(positions, axis=0), axis=1).max() <= STEP_M + 1e-9
    assert any(np.allclose(p, middle) for p in poses)
    np.testing.assert_allclose(poses[-1], end, atol=1e-12)
    assert all(abs(p[2, 0] - 1.0) < 1e-12 for p in poses)  # the hand's back up throughout


def test_the_empty_hand_stows_in_one_short_free_motion_inside_the_base(kin, pinch_T_grasp) -> None:
    # where the place leaves the hand: above the living table's place point, from the ready pose
    ready = kin.ik(tuck_pose() @ pinch_T_grasp, random_restarts=15, collision_free=True,
                   rng=np.random.default_rng(0)).q
    up = grasp_poses((0.60, -0.24), 0.75 + 0.045)["grasp"]
    up[2, 3] += 0.12
    q_up = kin.ik(up @ pinch_T_grasp, q_init=ready, random_restarts=0).q
    target = stowed_pose() @ pinch_T_grasp
    end = compact_answer(kin, q_up, target, INSIDE_M, BASE_RADIUS_M, 0.15)
    assert end is not None
    assert footprint(kin, end) <= BASE_RADIUS_M
    assert pose_error(kin.fk(end), target)[0] < 1e-3
    assert kin.motion_free(q_up, end, 0.05)
    # shorter than the way with the object: the carrying pose, then the line
    carrying = kin.ik(carry_pose() @ pinch_T_grasp, random_restarts=15, collision_free=True,
                      rng=np.random.default_rng(0)).q
    assert np.max(np.abs(end - q_up)) < np.max(np.abs(carrying - q_up))
    # nothing qualifies inside a radius the fixed shoulder already exceeds
    assert compact_answer(kin, q_up, target, INSIDE_M, 0.2, 0.15) is None


def _best_swing(kin, q_from, target) -> float:
    """The least lean (rad) of a straight joint motion from ``q_from`` to any of 6 seeded IK
    answers of ``target`` (what the arm actor's ``upright`` picks)."""
    tilts = []
    for seed in range(6):
        answer = kin.ik(target, random_restarts=15, collision_free=True, rng=np.random.default_rng(seed))
        if answer.success and kin.motion_free(q_from, answer.q, 0.05):
            tilts.append(swing_tilt(kin, q_from, answer.q))
    return min(tilts)


def test_drawing_the_hand_back_first_halves_the_lean_of_the_turn_to_the_carrying_pose(kin, pinch_T_grasp) -> None:
    ready = kin.ik(tuck_pose() @ pinch_T_grasp, random_restarts=15, collision_free=True,
                   rng=np.random.default_rng(0)).q
    lift = grasp_poses((0.55, -0.24), 0.85 + 0.045)["lift"]
    q_lift = kin.ik(lift @ pinch_T_grasp, q_init=ready, random_restarts=0).q
    carry = carry_pose() @ pinch_T_grasp
    straight = _best_swing(kin, q_lift, carry)
    path = compact_path(kin, q_lift, [retract_pose() @ pinch_T_grasp], None)
    assert path is not None
    assert max(_tilt(kin, q) for q in path) < 0.02  # the line keeps the object upright
    drawn = _best_swing(kin, path[-1], carry)
    assert straight > math.radians(50.0)  # straight from the lift: the cup slid out
    assert drawn < math.radians(35.0) and drawn < 0.6 * straight


def test_swing_tilt_is_zero_for_a_motion_that_keeps_the_hand_upright(kin, carrying_q, pinch_T_grasp) -> None:
    path = compact_path(kin, carrying_q, [stowed_pose() @ pinch_T_grasp], INSIDE_M)
    assert swing_tilt(kin, path[0], path[1]) < 0.02
    assert swing_tilt(kin, carrying_q, carrying_q) == pytest.approx(_tilt(kin, carrying_q))

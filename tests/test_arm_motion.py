"""The arm's motion: trajectory timing and the stop check (robocog/arm/motion.py), IK near a
seed (ik_policy.py)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from robocog.arm.kinematics import ArmKinematics
from robocog.arm.ik_policy import MAX_IK_JUMP_RAD, ik_near, joint_jump
from robocog.arm.motion import JointTrajectory, short_only_at_limits
from robocog.geometry import make_transform

URDF = Path(__file__).resolve().parent.parent / "scenarios" / "robots" / "ursus.urdf"


@pytest.fixture(scope="module")
def kin() -> ArmKinematics:
    return ArmKinematics(URDF)


@pytest.fixture(scope="module")
def free_q(kin: ArmKinematics) -> np.ndarray:
    """A collision-free configuration with the hand in front of the chest."""
    rng = np.random.default_rng(4)
    for _ in range(500):
        q = kin.random_configuration(rng)
        hand = kin.fk(q)[:3, 3]
        if not kin.in_collision(q) and 0.35 < hand[0] < 0.6 and 0.8 < hand[2] < 1.1:
            return q
    raise AssertionError("no free configuration found")


def test_every_joint_of_a_segment_arrives_together_the_fastest_at_the_speed() -> None:
    path = np.array([[0.0, 0.0, 0.0], [0.4, -0.2, 0.1], [0.4, 0.6, 0.1]])
    trajectory = JointTrajectory.through(path, speed=0.5)
    np.testing.assert_allclose(trajectory.times, [0.0, 0.8, 2.4])
    np.testing.assert_allclose(trajectory.at(0.4), [0.2, -0.1, 0.05])
    np.testing.assert_allclose(trajectory.at(-1.0), path[0])
    np.testing.assert_allclose(trajectory.at(100.0), path[-1])
    single = JointTrajectory.through(path[:1], speed=0.5)
    assert single.duration_s == 0.0 and np.array_equal(single.at(1.0), path[0])


def test_a_target_the_seed_already_solves_is_answered_from_the_seed(kin, free_q) -> None:
    target = kin.fk(free_q)
    result = ik_near(kin, target, free_q)
    assert result is not None and result.success
    assert joint_jump(result, free_q) < 0.05


def test_a_nearby_target_is_reached_without_jumping_to_another_branch(kin, free_q) -> None:
    target = kin.fk(free_q) @ make_transform(translation=np.array([0.03, -0.02, 0.02]))
    result = ik_near(kin, target, free_q)
    assert result is not None and result.success and not kin.in_collision(result.q)
    assert joint_jump(result, free_q) <= MAX_IK_JUMP_RAD


def test_the_same_question_gets_the_same_answer(kin, free_q) -> None:
    target = kin.fk(free_q) @ make_transform(translation=np.array([0.0, 0.25, -0.1]))
    first = ik_near(kin, target, free_q, anywhere=True)
    kin.ik(target, random_restarts=3, rng=np.random.default_rng(9))  # unrelated work between
    second = ik_near(kin, target, free_q, anywhere=True)
    assert (first is None) == (second is None)
    if first is not None and second is not None:
        assert np.array_equal(first.q, second.q)


def test_an_unreachable_target_gives_a_flagged_near_miss_not_an_error(kin, free_q) -> None:
    far = make_transform(translation=np.array([3.0, 0.0, 1.0]))
    result = ik_near(kin, far, free_q)
    assert result is None or (not result.success and not kin.in_collision(result.q))


def test_a_joint_short_of_a_goal_by_its_limit_counts_as_at_its_stop_and_no_other():
    lower, upper = -np.full(3, 2.09), np.full(3, 2.09)
    goal = np.array([0.3, 2.02, -1.0])  # the middle joint's goal 0.07 rad inside its limit
    at_stop = goal - [0.0, 0.077, 0.0]  # an encoder 4.5 deg off: the joint stops that short
    assert short_only_at_limits(at_stop, goal, lower, upper, 0.002, 0.15)
    # arrived: nothing is short
    assert not short_only_at_limits(goal + 0.001, goal, lower, upper, 0.002, 0.15)
    # a joint short of a goal far from its limit is still on its way (or blocked): wait
    on_way = at_stop - [0.05, 0.0, 0.0]
    assert not short_only_at_limits(on_way, goal, lower, upper, 0.002, 0.15)
    # a narrower margin no longer calls 0.07 rad from the limit "at the limit"
    assert not short_only_at_limits(at_stop, goal, lower, upper, 0.002, 0.05)

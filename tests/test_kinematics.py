"""Arm kinematics: FK, Jacobian, IK against pinocchio, limits, collisions, calibration errors."""

from __future__ import annotations

import re
import warnings
from pathlib import Path

import coal
import numpy as np
import pinocchio as pin
import pytest

from robocog.geometry import make_transform
from robocog.arm.kinematics import (
    ARM_JOINTS,
    ENCODER_STEP_RAD,
    ORIGIN_STEP_M,
    ArmKinematics,
    encoder_offsets,
    origin_displacements,
    pose_error,
)

URDF = Path(__file__).resolve().parent.parent / "scenarios" / "robots" / "ursus.urdf"


@pytest.fixture(scope="module")
def kin() -> ArmKinematics:
    return ArmKinematics(URDF)


@pytest.fixture(scope="module")
def full_model() -> tuple[pin.Model, pin.Data]:
    model = pin.buildModelFromUrdf(str(URDF))
    return model, model.createData()


def full_q(model: pin.Model, q7: np.ndarray) -> np.ndarray:
    q = pin.neutral(model)
    for name, value in zip(ARM_JOINTS, q7, strict=True):
        q[model.joints[model.getJointId(name)].idx_q] = value
    return q


def random_free_configurations(kin: ArmKinematics, count: int, seed: int) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    found: list[np.ndarray] = []
    while len(found) < count:
        q = kin.random_configuration(rng)
        if not kin.in_collision(q):
            found.append(q)
    return found


def test_fk_equals_pinocchio_frames_forward_kinematics_on_the_full_model(kin, full_model):
    model, data = full_model
    rng = np.random.default_rng(0)
    for q7 in [kin.home, *(kin.random_configuration(rng) for _ in range(5))]:
        pin.framesForwardKinematics(model, data, full_q(model, q7))
        for frame in ("grasp_frame", "hand_tag_link", "arm_link_4"):
            expected = data.oMf[model.getFrameId(frame)].homogeneous
            np.testing.assert_allclose(kin.fk_frame(q7, frame), expected, atol=1e-12)
        expected_tip = data.oMf[model.getFrameId("grasp_frame")].homogeneous
        np.testing.assert_allclose(kin.fk(q7), expected_tip, atol=1e-12)


def test_home_pose_hangs_the_palm_below_the_shoulder(kin):
    tip = kin.fk(kin.home)
    # shoulder at (0.06, -0.22, 1.05), 0.69 m of arm below it, palm 0.02 m behind the hand axis
    np.testing.assert_allclose(tip[:3, 3], [0.04, -0.22, 0.36], atol=1e-6)


def test_jacobian_matches_finite_differences_of_fk(kin):
    q = np.array([0.3, -0.8, 0.2, 1.2, -0.4, 0.7, 0.1])
    jac = kin.jacobian(q)
    step = 1e-6
    for j in range(7):
        dq = np.zeros(7)
        dq[j] = step
        plus, minus = kin.fk(q + dq), kin.fk(q - dq)
        linear = (plus[:3, 3] - minus[:3, 3]) / (2 * step)
        skew = (plus[:3, :3] - minus[:3, :3]) / (2 * step) @ kin.fk(q)[:3, :3].T
        angular = np.array([skew[2, 1], skew[0, 2], skew[1, 0]])
        np.testing.assert_allclose(jac[:3, j], linear, atol=1e-6)
        np.testing.assert_allclose(jac[3:, j], angular, atol=1e-6)


def test_ik_reproduces_the_pose_of_random_reachable_configurations(kin):
    for q in random_free_configurations(kin, 8, seed=1):
        target = kin.fk(q)
        result = kin.ik(target)
        assert result.success
        pos_err, rot_err = pose_error(kin.fk(result.q), target)
        assert pos_err <= 1e-4 and rot_err <= 1e-3
        assert result.pos_err == pytest.approx(pos_err, abs=1e-9)


def test_ik_from_a_nearby_seed_converges_in_a_few_steps(kin):
    q = np.array([0.2, -0.9, 0.1, 1.4, 0.3, 0.6, -0.2])
    result = kin.ik(kin.fk(q), q_init=q + 0.05, random_restarts=0)
    assert result.success and result.iterations <= 10


def test_ik_keeps_within_the_joint_limits_even_for_poses_beyond_them(kin):
    rng = np.random.default_rng(2)
    beyond = kin.home.copy()
    beyond[3] = 2.6  # elbow past its 2.09 rad limit
    targets = [kin.fk(beyond)]
    targets += [make_transform(translation=rng.uniform(-1.0, 1.5, 3)) for _ in range(3)]
    for target in targets:
        result = kin.ik(target, q_init=beyond, random_restarts=3)
        assert np.all(result.q >= kin.lower) and np.all(result.q <= kin.upper)


def test_ik_reports_failure_for_an_unreachable_target(kin):
    far = make_transform(translation=np.array([2.0, 0.0, 1.0]))
    result = kin.ik(far, random_restarts=2)
    assert not result.success and result.pos_err > 1.0


def test_ik_position_only_ignores_the_orientation(kin):
    target = make_transform(translation=np.array([0.45, -0.3, 0.9]))
    result = kin.ik(target, position_only=True)
    assert result.success and result.pos_err <= 1e-4


def test_ik_is_deterministic(kin):
    target = make_transform(translation=np.array([0.45, -0.3, 0.9]))
    a = kin.ik(target, q_init=kin.home, random_restarts=5)
    b = kin.ik(target, q_init=kin.home, random_restarts=5)
    np.testing.assert_array_equal(a.q, b.q)


def test_home_pose_is_collision_free(kin):
    assert not kin.in_collision(kin.home)


def test_hand_folded_into_the_torso_is_a_self_collision(kin):
    inside_torso = make_transform(translation=np.array([0.0, -0.05, 0.8]))
    result = kin.ik(inside_torso, position_only=True)
    assert result.success
    assert kin.in_collision(result.q)


def test_wrist_folded_onto_the_forearm_is_a_self_collision(kin):
    folded = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 2.09, 0.0])
    assert kin.in_collision(folded)


def test_upper_arm_swung_into_the_torso_is_a_self_collision(kin):
    assert kin.in_collision(np.array([-1.57, 1.2, 0.0, 0.0, 0.0, 0.0, 0.0]))


def test_shapes_overlapping_at_home_are_allowed_contacts_not_collisions(tmp_path):
    text = URDF.read_text()
    yoke = re.search(
        r'(<collision>\s*<origin xyz="0 0 0.75"[^>]*>\s*<geometry><box size=")([^"]*)', text
    )
    assert yoke is not None
    # wide and tall enough to reach arm_link_2's collision cylinder (0.87..0.95 m at home)
    wide = text[: yoke.start(2)] + "0.16 0.50 0.30" + text[yoke.end(2) :]  # into the upper arm
    path = tmp_path / "wide_yoke.urdf"
    path.write_text(wide)
    kin = ArmKinematics(path, package_dirs=[URDF.parent])
    assert ("torso_link_1", "arm_link_1_0") not in kin.allowed_contacts  # adjacent: never checked
    assert ("torso_link_1", "arm_link_2_0") in kin.allowed_contacts
    assert not kin.in_collision(kin.home)
    assert kin.collision_pair_count > 40


def test_a_box_around_the_hand_is_a_collision_and_a_far_box_is_not(kin):
    hand = kin.fk(kin.home)[:3, 3]
    assert kin.in_collision(kin.home, extra_obstacles=[(hand, (0.1, 0.1, 0.1))])
    assert not kin.in_collision(kin.home, extra_obstacles=[(hand + [1.0, 0, 0], (0.1, 0.1, 0.1))])


def test_motion_free_detects_a_sweep_through_an_obstacle(kin):
    a = np.array([0.0, -0.3, 0.0, 0.6, 0.0, 0.5, 0.0])
    b = np.array([0.0, -0.9, 0.0, 0.6, 0.0, 0.5, 0.0])
    middle = kin.fk(0.5 * (a + b))[:3, 3]
    assert kin.motion_free(a, b)
    assert not kin.motion_free(a, b, extra_obstacles=[(middle, (0.05, 0.05, 0.05))])


def test_encoder_offsets_are_level_times_one_and_a_half_degrees_with_random_signs():
    offsets = encoder_offsets(4, np.random.default_rng(3))
    np.testing.assert_allclose(np.abs(offsets), 4 * ENCODER_STEP_RAD)
    assert np.deg2rad(6.0) == pytest.approx(4 * ENCODER_STEP_RAD)
    assert len(set(np.sign(encoder_offsets(1, np.random.default_rng(3))))) == 2
    np.testing.assert_array_equal(offsets, encoder_offsets(4, np.random.default_rng(3)))


def test_origin_displacements_are_level_times_five_millimetres():
    displacements = origin_displacements(3, np.random.default_rng(4))
    assert displacements.shape == (7, 3)
    np.testing.assert_allclose(np.linalg.norm(displacements, axis=1), 3 * ORIGIN_STEP_M)


def test_perturbed_fk_at_level_zero_is_the_nominal_fk(kin):
    q = np.array([0.2, -0.9, 0.1, 1.4, 0.3, 0.6, -0.2])
    rng = np.random.default_rng(5)
    nominal = kin.perturbed_fk(q, encoder_offsets(0, rng), origin_displacements(0, rng))
    np.testing.assert_allclose(nominal, kin.fk(q), atol=1e-12)


def test_perturbed_arm_error_grows_with_the_level(kin):
    configs = random_free_configurations(kin, 10, seed=6)
    means = []
    for level in range(1, 7):
        rng = np.random.default_rng(7)  # the same signs and directions, scaled by the level
        offsets, displacements = encoder_offsets(level, rng), origin_displacements(level, rng)
        errors = [
            pose_error(kin.perturbed_fk(q, offsets, displacements), kin.fk(q)) for q in configs
        ]
        means.append(np.mean(errors, axis=0))
    means = np.array(means)
    assert means[0, 0] > 0.005 and means[0, 1] > 0.01  # already more than the servo tolerance
    assert np.all(np.diff(means, axis=0) > 0)


def test_perturbed_fk_equals_a_urdf_with_displaced_joint_origins(kin, tmp_path):
    """The simulator's way: edit each joint's <origin xyz> and add the encoder offset."""
    rng = np.random.default_rng(8)
    offsets, displacements = encoder_offsets(5, rng), origin_displacements(5, rng)
    text = URDF.read_text()
    for name, shift in zip(ARM_JOINTS, displacements, strict=True):
        pattern = re.compile(rf'(<joint name="{name}".*?<origin xyz=")([^"]*)(")', re.DOTALL)
        match = pattern.search(text)
        assert match is not None
        xyz = np.array([float(v) for v in match.group(2).split()]) + shift
        text = text[: match.start(2)] + " ".join(f"{v:.17g}" for v in xyz) + text[match.end(2) :]
    path = tmp_path / "perturbed.urdf"
    path.write_text(text)
    model = pin.buildModelFromUrdf(str(path))
    data = model.createData()
    q = np.array([0.4, -0.7, -0.3, 1.1, 0.5, -0.6, 0.9])
    pin.framesForwardKinematics(model, data, full_q(model, q + offsets))
    expected = data.oMf[model.getFrameId("grasp_frame")].homogeneous
    np.testing.assert_allclose(kin.perturbed_fk(q, offsets, displacements), expected, atol=1e-12)


def test_perturbed_fk_leaves_the_nominal_model_alone(kin):
    q = np.array([0.2, -0.9, 0.1, 1.4, 0.3, 0.6, -0.2])
    before = kin.fk(q)
    rng = np.random.default_rng(9)
    kin.perturbed_fk(q, encoder_offsets(6, rng), origin_displacements(6, rng))
    np.testing.assert_array_equal(kin.fk(q), before)


def test_unknown_joint_or_frame_is_a_clear_error():
    with pytest.raises(ValueError, match="no joint 'elbow'"):
        ArmKinematics(URDF, joints=("arm_joint_1", "elbow"))
    with pytest.raises(ValueError, match="no frame 'finger'"):
        ArmKinematics(URDF, tip_frame="finger")


def test_collision_checks_start_gjk_from_the_default_guess_not_the_last_call(kin):
    """A cached guess made verdicts on near-contacts (< 1 mm) depend on the earlier checks,
    so that two builds of the same grid differed."""
    for request in kin.geometry_data.collisionRequests:
        assert request.gjk_initial_guess == coal.GJKInitialGuess.DefaultGuess
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", DeprecationWarning)
            assert not request.enable_cached_gjk_guess

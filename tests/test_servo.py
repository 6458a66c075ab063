"""The visual servo state machine on synthetic plants: convergence, learning, frames, give-up."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest

from robocog.geometry import invert_transform, make_transform, rot_axis
from robocog.arm.kinematics import pose_error
from robocog.arm.servo import ServoConfig, ServoStep, VisualServo

Plant = Callable[[np.ndarray], np.ndarray]

TARGET = make_transform(rot_axis(np.array([0.2, 1.0, 0.1]), 0.4), np.array([0.5, -0.3, 0.9]))
# a fixed rigid error of 2 cm and 5 degrees
ERROR = make_transform(
    rot_axis(np.array([1.0, -0.5, 0.3]), np.deg2rad(5.0)), 0.02 * np.array([0.6, 0.8, 0.0])
)


def small_noise(
    rng: np.random.Generator, std_m: float = 0.0005, std_rad: float = 0.005
) -> np.ndarray:
    return make_transform(
        rot_axis(rng.normal(size=3), rng.normal(0.0, std_rad)), rng.normal(0.0, std_m, 3)
    )


def tool_plant(rng: np.random.Generator | None = None) -> Plant:
    """v = k E (+ measurement noise)."""
    return lambda k: k @ ERROR @ (small_noise(rng) if rng is not None else np.eye(4))


def run(
    servo: VisualServo, plant: Plant, target: np.ndarray = TARGET, correction=None
) -> ServoStep:
    k = servo.start(target, correction)
    while True:
        step = servo.update(plant(k))
        if step.done:
            return step
        assert step.next_k is not None
        k = step.next_k


def test_start_sends_the_target_itself():
    np.testing.assert_array_equal(VisualServo().start(TARGET), TARGET)


def test_converges_on_a_biased_noisy_plant_within_five_iterations():
    plant = tool_plant(np.random.default_rng(0))
    assert pose_error(plant(TARGET), TARGET)[0] > 0.015  # open loop misses by about 2 cm
    step = run(VisualServo(), plant)
    assert step.success and step.iteration <= 5
    assert step.trans_err < 0.005 and step.rot_err < 0.1


def test_a_remembered_correction_needs_fewer_iterations():
    first = VisualServo()
    without = run(first, tool_plant(np.random.default_rng(1)))
    learned = first.correction
    again = run(VisualServo(), tool_plant(np.random.default_rng(2)), correction=learned)
    assert again.success and again.iteration < without.iteration
    assert again.iteration == 1


def test_first_correction_is_the_papers_t_v_inverse_t():
    servo = VisualServo()
    servo.start(TARGET)
    v = TARGET @ ERROR
    step = servo.update(v)
    expected = TARGET @ invert_transform(v) @ TARGET  # k_t_t = -v_t_t, k_R_t = v_R_t^-1
    assert step.next_k is not None
    np.testing.assert_allclose(step.next_k, expected, atol=1e-12)


def test_constant_tool_error_is_cancelled_in_one_correction():
    step = run(VisualServo(), tool_plant())
    assert step.success and step.iteration == 2
    assert step.trans_err < 1e-9


def test_base_frame_variant_cancels_a_constant_base_error_in_one_correction():
    step = run(VisualServo(ServoConfig(error_frame="base")), lambda k: ERROR @ k)
    assert step.success and step.iteration == 2 and step.trans_err < 1e-9


def test_iterations_keep_the_correction_instead_of_oscillating():
    """The paper's formula taken literally would send t again at the third step."""
    servo = VisualServo(ServoConfig(tol_m=1e-6, tol_rad=1e-6, max_iterations=4))
    k = servo.start(TARGET)
    for _ in range(3):
        step = servo.update(k @ ERROR)
        if step.done:
            break
        assert step.next_k is not None
        k = step.next_k
        np.testing.assert_allclose(k, TARGET @ invert_transform(ERROR), atol=1e-12)


def test_the_loop_is_the_same_in_camera_and_base_frames():
    base_T_camera = make_transform(
        rot_axis(np.array([0.0, 1.0, 0.0]), 0.7), np.array([0.1, 0.0, 1.4])
    )
    camera_T_base = invert_transform(base_T_camera)

    def base_plant(k: np.ndarray) -> np.ndarray:
        # an error that depends on where the hand is, so no single correction cancels it
        return k @ ERROR @ make_transform(translation=0.05 * k[:3, 3])

    in_base = VisualServo(ServoConfig(tol_m=1e-9, tol_rad=1e-9, max_iterations=3))
    in_camera = VisualServo(ServoConfig(tol_m=1e-9, tol_rad=1e-9, max_iterations=3))
    k_base = in_base.start(TARGET)
    k_camera = in_camera.start(camera_T_base @ TARGET)
    for _ in range(2):
        step_base = in_base.update(base_plant(k_base))
        step_camera = in_camera.update(camera_T_base @ base_plant(base_T_camera @ k_camera))
        assert step_base.next_k is not None and step_camera.next_k is not None
        k_base, k_camera = step_base.next_k, step_camera.next_k
        np.testing.assert_allclose(base_T_camera @ k_camera, k_base, atol=1e-12)
    np.testing.assert_allclose(in_camera.correction, in_base.correction, atol=1e-12)


def test_gain_below_one_still_converges_with_more_iterations():
    full = run(VisualServo(), tool_plant(np.random.default_rng(3)))
    half = run(VisualServo(ServoConfig(gain=0.5)), tool_plant(np.random.default_rng(3)))
    assert half.success and half.iteration > full.iteration


def test_gives_up_after_max_iterations_when_the_hand_never_gets_there():
    stuck = make_transform(translation=TARGET[:3, 3] + [0.0, 0.0, 0.05])  # an obstacle holds it
    step = run(VisualServo(ServoConfig(max_iterations=6)), lambda k: stuck)
    assert step.done and not step.success and step.iteration == 6 and step.next_k is None
    assert step.trans_err == pytest.approx(0.05)


def test_commanded_pose_keeps_an_ik_miss_from_winding_the_target_out():
    """An arm that cannot go 1 cm as far in x as the right IK target: IK clips the pose."""
    x_max = (TARGET @ invert_transform(ERROR))[0, 3] - 0.01

    def reachable(k: np.ndarray) -> np.ndarray:
        sent = k.copy()
        sent[0, 3] = min(sent[0, 3], x_max)
        return sent

    def drift(use_commanded: bool) -> list[float]:
        servo = VisualServo(ServoConfig(max_iterations=8))
        k = servo.start(TARGET)
        distances = []
        for _ in range(6):
            sent = reachable(k)
            step = servo.update(sent @ ERROR, commanded=sent if use_commanded else None)
            assert step.next_k is not None
            k = step.next_k
            distances.append(float(np.linalg.norm(k[:3, 3] - TARGET[:3, 3])))
        return distances

    winding = drift(use_commanded=False)
    assert winding[-1] > 2 * winding[0]  # each miss is read as more arm error
    bounded = drift(use_commanded=True)
    assert max(bounded) < 0.03 and bounded[-1] == pytest.approx(bounded[0], abs=1e-9)


def test_success_stops_without_a_next_target():
    servo = VisualServo()
    servo.start(TARGET)
    step = servo.update(TARGET @ make_transform(translation=np.array([0.001, 0.0, 0.0])))
    assert step == ServoStep(True, True, None, pytest.approx(0.001), pytest.approx(0.0), 1)
    assert servo.done and servo.success


def test_correction_maps_the_target_to_the_current_ik_target():
    servo = VisualServo()
    servo.start(TARGET)
    step = servo.update(TARGET @ ERROR)
    assert step.next_k is not None
    np.testing.assert_allclose(TARGET @ servo.correction, step.next_k, atol=1e-12)


def test_misuse_is_a_clear_error():
    with pytest.raises(RuntimeError, match="before start"):
        VisualServo().update(TARGET)
    servo = VisualServo()
    servo.start(TARGET)
    servo.update(TARGET)
    with pytest.raises(RuntimeError, match="after the loop ended"):
        servo.update(TARGET)
    with pytest.raises(ValueError, match="4x4"):
        VisualServo().start(np.eye(3))
    with pytest.raises(ValueError, match="gain"):
        ServoConfig(gain=1.5)


def test_a_reach_right_at_the_first_measurement_keeps_the_correction_it_was_sent_with():
    """The calibrating servo started from a remembered correction (the grid's, loaded from an
    earlier run) with a fresh calibration estimate: the hand is on the target at the first
    measurement. The correction kept for the next short move (and learned) must be the one
    that got it there, not the nominal model's none."""
    from pathlib import Path

    from robocog.arm.calibration import CalibratingServo
    from robocog.arm.kinematics import ArmKinematics

    kin = ArmKinematics(Path(__file__).resolve().parent.parent / "scenarios" / "robots" / "ursus.urdf")
    q_nominal = kin.random_configuration(np.random.default_rng(3))
    target = kin.fk(q_nominal)
    # the real arm's joints are off: it stands on the target with the encoders reading this
    q_sent = q_nominal + np.array([0.03, -0.02, 0.025, 0.0, -0.03, 0.02, 0.0])[: len(q_nominal)]
    servo = CalibratingServo(kin)
    servo.start(target, q_sent)
    step = servo.update(target, q_sent)
    assert step.done and step.success
    kept = servo.correction
    np.testing.assert_allclose(target @ kept, kin.fk(q_sent), atol=1e-9)
    assert pose_error(target @ kept, target)[0] > 0.01  # a real correction, centimetres


def _level3_arm():
    from pathlib import Path

    from robocog.arm.calibration import CalibratedArm
    from robocog.arm.experiment import ArmCalibration
    from robocog.arm.kinematics import ArmKinematics

    kin = ArmKinematics(Path(__file__).resolve().parent.parent / "scenarios" / "robots" / "ursus.urdf")
    drawn = ArmCalibration.draw(3, 8)
    p_true = np.concatenate([drawn.offsets, drawn.displacements.ravel()])
    truth = CalibratedArm(kin)
    return kin, (lambda q: truth.fk(q, p_true))


def test_the_calibration_is_fitted_to_where_the_encoders_stood_not_where_the_arm_was_sent():
    """A finger on the cup's rim holds the arm 0.06 rad short of its command when the camera
    sees the hand. Fitted to the configuration it was sent to, the model reads the shortfall
    as calibration error and sends the arm centimetres off; fitted to the encoders' reading,
    the next command (the arm free again) lands near the target, and the reach needs fewer
    measurements."""
    from robocog.arm.calibration import CalibratingServo

    kin, plant = _level3_arm()
    landed: dict[bool, list[float]] = {True: [], False: []}
    measurements: dict[bool, int] = {True: 0, False: 0}
    for seed in range(4):
        q_start = kin.random_configuration(np.random.default_rng(seed))
        target = kin.fk(q_start + 0.05)
        for told in (True, False):
            servo = CalibratingServo(kin)
            _, q_sent = servo.start(target, q_start)
            q_read = q_sent.copy()
            q_read[1] -= 0.06  # held short
            step = servo.update(plant(q_read), q_sent, q_read if told else None)
            landed[told].append(pose_error(target, plant(servo.next_q))[0])
            while not step.done:  # free from here on
                q_sent = servo.next_q
                step = servo.update(plant(q_sent), q_sent)
            assert step.success
            measurements[told] += step.iteration
    assert np.mean(landed[True]) < 0.6 * np.mean(landed[False]), landed
    assert measurements[True] < measurements[False], measurements


def test_a_direct_reach_servo_never_swings_round_and_says_how_far_it_stays_short():
    """With a bound on the joints' travel per command (a grasp's short moves near the table)
    the servo keeps within it, and a target it cannot get to so is reported, not sent."""
    from robocog.arm.calibration import CalibratingServo

    kin, plant = _level3_arm()
    q_start = np.array([0.3, -0.6, 0.2, 1.6, -0.1, 0.5, 0.1])[: kin.n_joints]
    target = kin.fk(q_start + 0.05)
    for bound, reachable in ((None, True), (0.5, True), (0.01, False)):
        servo = CalibratingServo(kin, max_step_rad=bound)
        _, q_sent = servo.start(target, q_start)
        step = servo.update(plant(q_sent), q_sent)
        assert not step.done
        if bound is not None:
            assert float(np.max(np.abs(servo.next_q - q_sent))) <= bound + 1e-9
        if reachable:
            assert servo.short is None
        else:
            assert servo.short is not None and servo.short[0] > 0.01


def test_a_reach_out_of_reach_on_its_branch_is_offered_another_branch_that_gets_there():
    """The servo of a direct reach, stopped short on its branch, names a command on another
    (some joint beyond the bound) from which the estimated arm reaches the target; sent
    there, the real arm's hand lands near it, and the servo finishes from there."""
    from robocog.arm.calibration import CalibratingServo

    kin, plant = _level3_arm()
    q_start = np.array([0.3, -0.6, 0.2, 1.6, -0.1, 0.5, 0.1])[: kin.n_joints]
    target = kin.fk(q_start + 0.05)
    # the grid's configurations of the target's cell: IK answers on several branches
    seeds = [kin.ik(target, random_restarts=10, rng=np.random.default_rng(i)).q for i in range(4)]
    servo = CalibratingServo(kin, max_step_rad=0.01)
    _, q_sent = servo.start(target, q_start, seeds)
    servo.update(plant(q_sent), q_sent)
    assert servo.short is not None
    others = servo.other_branches(q_sent)
    assert others
    travel = [float(np.max(np.abs(other - q_sent))) for other in others]
    assert min(travel) > 0.01 and travel == sorted(travel)
    other = others[0]
    assert np.all(other >= kin.lower - 1e-9) and np.all(other <= kin.upper + 1e-9)
    trans, _ = pose_error(target, plant(other))
    assert trans < 0.03, trans  # one measurement's estimate: nearer than the open loop's 4-7 cm
    # the reach goes on from there (a new servo on the same estimate, as the actor's next reach)
    again = CalibratingServo(kin, prior=servo.estimate, max_step_rad=0.5)
    _, q_sent = again.start(target, other)
    step = None
    while step is None or not step.done:
        step = again.update(plant(q_sent), q_sent)
        q_sent = again.next_q
    assert step.success and step.iteration <= 3, step


def test_a_joint_that_stops_short_of_its_limit_is_not_sent_there_again():
    """An encoder off toward its limit: the real joint stops 0.06 rad before the reading the
    URDF allows, and the target needs the joint beyond that stop. Told where the arm stood,
    the servo learns the stop and reaches the target with the other joints (the arm has one
    to spare); sent to the same unreachable reading again, the hand stood a centimetre off,
    measurement after measurement, and 4 of these 21 reaches failed."""
    from robocog.arm.calibration import CalibratingServo

    kin, plant = _level3_arm()
    for joint in range(kin.n_joints):
        for seed in range(3):
            q_target = kin.random_configuration(np.random.default_rng(seed))
            q_target[joint] = kin.upper[joint] - 0.02
            stop = kin.upper[joint] - 0.06
            target = plant(q_target)
            servo = CalibratingServo(kin)
            _, q_sent = servo.start(target, q_target - 0.03)
            step = None
            while step is None or not step.done:
                q_read = q_sent.copy()
                q_read[joint] = min(q_read[joint], stop)
                short = float(np.max(np.abs(q_read - q_sent))) > 0.002
                step = servo.update(plant(q_read), q_sent, q_read if short else None)
                q_sent = servo.next_q
            assert step.success and step.iteration <= 4, (joint, seed, step)

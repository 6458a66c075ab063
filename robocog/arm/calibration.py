"""Online kinematic calibration from camera measurements of the hand.

The arm's errors have a known structure even when their size is unknown: every encoder reads
its joint's angle off by a constant, and every joint origin sits displaced from where the URDF
puts it (the simulated arm is perturbed exactly so; a real arm's calibration model is the
same). That is 7 + 7 x 3 = 28 numbers ``p = (o, d)``:

    base_T_hand = FK(q + o; origins + d)        q: the encoder readings the arm servoes to

Each camera measurement ``v`` of the hand at a commanded ``q`` gives six equations
``log(FK_p(q)^-1 v) = 0``. :class:`CalibrationEstimate` solves them for ``p`` by regularised
Gauss-Newton (a Gaussian prior of ``prior_rad`` / ``prior_m`` on each number), so one
measurement already gives the least-committal estimate and each further one sharpens it. The
Jacobian is analytic: an encoder offset moves the hand along its joint's column of the frame
Jacobian; an origin displacement translates everything distal to it along the parent link's
axes.

:class:`CalibratingServo` is the visual servo on that model: after each measurement it updates
``p`` and sends the configuration that puts the *estimated* arm on the target, solved from the
configuration the arm stands in (so it stays on the same IK branch). Unlike the constant-error
loop of :mod:`robocog.arm.servo` it knows how the error changes with the configuration, which
is what makes big corrections (a level-6 arm is 0.15 m and 0.5 rad off open loop) converge in
two or three measurements. The estimate can be carried from one reach to the next
(``prior=``), which is how the robot learns its calibration by using it.

Units: metres, radians; poses are 4x4 ``base_link`` transforms of the grasp frame.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin

from robocog.arm.kinematics import ArmKinematics, pose_error
from robocog.arm.servo import ServoConfig, ServoStep
from robocog.geometry import Array, Mat4, invert_transform

ROTATION_WEIGHT_M = 0.1  # a radian of hand rotation weighs like this many metres
MEASUREMENT_STD_M = 0.001  # the camera's error on the hand, metres (rotation: / weight)
PRIOR_RAD = 0.1  # prior standard deviation of an encoder offset
PRIOR_M = 0.02  # prior standard deviation of a joint-origin displacement (per axis)
GAUSS_NEWTON_STEPS = 4
IK_STEPS = 100
IK_DAMPING = 1e-4
MAX_IK_STEP_RAD = 0.2
SOLVED_M = 5e-4  # a command whose estimated hand is this close (weighted metres) is taken
STOP_MARGIN_RAD = 0.15  # a joint sent this near its limit and read short of it has met its stop
STOP_SHORT_RAD = 1e-3  # ... read this far short


def _weighted(twist: Array) -> Array:
    return np.concatenate([twist[:3], ROTATION_WEIGHT_M * twist[3:]])


class CalibratedArm:
    """The nominal arm with a parameter vector ``p = (o (n,), d (n, 3) flattened)``."""

    def __init__(self, kin: ArmKinematics) -> None:
        self.kin = kin
        self.n = kin.n_joints
        self.model = pin.Model(kin.model)
        self.data = self.model.createData()
        self._tip = self.model.getFrameId(kin.tip_frame)
        self._joint_ids = list(kin._joint_ids)
        self._nominal = [pin.SE3(self.model.jointPlacements[j]) for j in self._joint_ids]
        # each joint origin hangs from its parent link's frame: the rotation of that frame
        # in the parent joint's frame (fixed joints such as the arm mount in between)
        self._parent_rotation = []
        for joint_id in self._joint_ids:
            frame = self.model.frames[self.model.getFrameId(self.model.names[joint_id])]
            self._parent_rotation.append(self.model.frames[frame.parentFrame].placement.rotation)
        self._q_index = [self.model.joints[j].idx_q for j in self._joint_ids]
        self._v_index = [self.model.joints[j].idx_v for j in self._joint_ids]
        self.size = self.n * 4

    def _apply(self, p: Array) -> None:
        d = p[self.n :].reshape(self.n, 3)
        for joint_id, nominal, rotation, shift in zip(
            self._joint_ids, self._nominal, self._parent_rotation, d, strict=True
        ):
            placement = pin.SE3(nominal)
            placement.translation = nominal.translation + rotation @ shift
            self.model.jointPlacements[joint_id] = placement

    def _q(self, q: Array, p: Array) -> Array:
        return self.kin._to_pin(np.asarray(q, dtype=float) + p[: self.n])

    def fk(self, q: Array, p: Array) -> Mat4:
        """base_T_tip of the arm with parameters ``p`` whose encoders read ``q``."""
        self._apply(p)
        pin.forwardKinematics(self.model, self.data, self._q(q, p))
        return pin.updateFramePlacement(self.model, self.data, self._tip).homogeneous

    def jacobians(self, q: Array, p: Array) -> tuple[Mat4, Array, Array]:
        """(pose, d pose / d q, d pose / d p) at ``q``; Jacobians as local twists of the tip
        (6 x n and 6 x 4n, translation first)."""
        self._apply(p)
        q_pin = self._q(q, p)
        pin.computeJointJacobians(self.model, self.data, q_pin)
        pin.updateFramePlacements(self.model, self.data)
        pose = self.data.oMf[self._tip]
        local = pin.getFrameJacobian(self.model, self.data, self._tip, pin.LOCAL)
        j_q = local[:, self._v_index]
        j_d = np.zeros((6, 3 * self.n))
        tip_rotation_t = pose.rotation.T
        for index, joint_id in enumerate(self._joint_ids):
            parent = self.model.parents[joint_id]
            parent_rotation = self.data.oMi[parent].rotation @ self._parent_rotation[index]
            j_d[:3, 3 * index : 3 * index + 3] = tip_rotation_t @ parent_rotation
        return pose.homogeneous, j_q, np.hstack([j_q, j_d])


@dataclass
class CalibrationEstimate:
    """The Gaussian belief about ``p``: mean and information matrix (prior + measurements).

    ``measurements`` keeps (q, v) pairs so that Gauss-Newton can relinearise; at most
    ``max_measurements`` are kept (the oldest folded into the information as a prior).
    """

    arm: CalibratedArm
    mean: Array = field(default_factory=lambda: np.zeros(0))
    information: Array = field(default_factory=lambda: np.zeros((0, 0)))
    measurements: list[tuple[Array, Mat4]] = field(default_factory=list)
    max_measurements: int = 40

    def __post_init__(self) -> None:
        if self.mean.size == 0:
            self.mean = np.zeros(self.arm.size)
        if self.information.size == 0:
            sigma = np.concatenate(
                [np.full(self.arm.n, PRIOR_RAD), np.full(3 * self.arm.n, PRIOR_M)]
            )
            self.information = np.diag(1.0 / sigma**2)
        self._prior_mean = self.mean.copy()
        self._prior_information = self.information.copy()

    def copy(self) -> CalibrationEstimate:
        fresh = CalibrationEstimate(self.arm, self.mean.copy(), self.information.copy())
        fresh.measurements = list(self.measurements)
        fresh._prior_mean = self._prior_mean.copy()
        fresh._prior_information = self._prior_information.copy()
        fresh.max_measurements = self.max_measurements
        return fresh

    def add(self, q: Array, measured: Mat4) -> None:
        """One camera measurement ``measured`` (4x4) of the hand with the encoders at ``q``."""
        self.measurements.append((np.asarray(q, dtype=float).copy(), np.asarray(measured)))
        if len(self.measurements) > self.max_measurements:
            # fold the oldest into the prior at the current linearisation
            q_old, v_old = self.measurements.pop(0)
            _, jacobian = self._linearised(q_old, v_old, self.mean)
            weight = 1.0 / MEASUREMENT_STD_M**2
            self._prior_information = self._prior_information + weight * jacobian.T @ jacobian
            self._prior_mean = self.mean.copy()  # the estimate the folded measurement supports
        self._solve()

    def _linearised(self, q: Array, v: Mat4, p: Array) -> tuple[Array, Array]:
        pose, _, j_p = self.arm.jacobians(q, p)
        residual = _weighted(pin.log6(pin.SE3(pose).actInv(pin.SE3(v))).vector)
        jacobian = j_p.copy()
        jacobian[3:] *= ROTATION_WEIGHT_M
        return residual, jacobian

    def _solve(self) -> None:
        weight = 1.0 / MEASUREMENT_STD_M**2
        p = self.mean.copy()
        for _ in range(GAUSS_NEWTON_STEPS):
            h = self._prior_information.copy()
            g = self._prior_information @ (self._prior_mean - p)
            for q, v in self.measurements:
                residual, jacobian = self._linearised(q, v, p)
                h += weight * jacobian.T @ jacobian
                g += weight * jacobian.T @ residual
            step = np.linalg.solve(h, g)
            p = p + step
            if np.linalg.norm(step) < 1e-7:
                break
        self.mean = p
        self.information = h

    def predicted(self, q: Array) -> Mat4:
        """Where the hand is believed to be with the encoders at ``q``."""
        return self.arm.fk(q, self.mean)

    def solve_command(
        self, target: Mat4, q_start: Array, limits: tuple[Array, Array] | None = None
    ) -> Array:
        """Encoder readings that put the *estimated* arm on ``target``, from ``q_start``.

        Levenberg-Marquardt on the estimated model within the joint limits (``limits``, lower
        and upper encoder readings, when narrower than the URDF's): a step that does not lower
        the weighted error is refused and the damping raised, so the answer is never worse
        than where it started; steps are capped at :data:`MAX_IK_STEP_RAD` per joint.
        """
        kin = self.arm.kin
        lower, upper = (kin.lower, kin.upper) if limits is None else limits

        def clip(q_: Array) -> Array:
            return np.clip(np.asarray(q_, dtype=float), lower, upper)

        q = clip(q_start)
        goal = pin.SE3(np.asarray(target, dtype=float))

        def error_at(q_: Array) -> tuple[Array, Array]:
            pose, j_q, _ = self.arm.jacobians(q_, self.mean)
            return _weighted(pin.log6(pin.SE3(pose).actInv(goal)).vector), j_q

        error, j_q = error_at(q)
        damping = IK_DAMPING
        for _ in range(IK_STEPS):
            if np.linalg.norm(error) < 1e-6:
                break
            jw = j_q.copy()
            jw[3:] *= ROTATION_WEIGHT_M
            step = jw.T @ np.linalg.solve(jw @ jw.T + damping * np.eye(6), error)
            largest = float(np.max(np.abs(step)))
            if largest > MAX_IK_STEP_RAD:
                step *= MAX_IK_STEP_RAD / largest
            candidate = clip(q + step)
            new_error, new_j = error_at(candidate)
            if new_error @ new_error < error @ error:
                q, error, j_q = candidate, new_error, new_j
                damping = max(damping * 0.3, 1e-6)
            else:
                damping *= 10.0
                if damping > 1.0:
                    break
        return q


def _travel(q: Array, other: Array) -> float:
    """The largest joint travel (rad) between two configurations."""
    return float(np.max(np.abs(np.asarray(q) - np.asarray(other))))


def _off(estimate: CalibrationEstimate, q: Array, target: Mat4) -> float:
    """Weighted distance (m) of the estimated hand at ``q`` from ``target``."""
    twist = pin.log6(pin.SE3(estimate.predicted(q)).actInv(pin.SE3(target))).vector
    return float(np.linalg.norm(_weighted(twist)))


class CalibratingServo:
    """The visual servo on the calibration model: ``start`` then ``update`` per measurement.

    Same stopping rule and step record as :class:`robocog.arm.servo.VisualServo`; the answer
    also carries the configuration to send (``next_q``): the IK target ``next_k`` is its
    nominal forward kinematics, so an IK solver started there returns it.

    Told where the encoders stood when the hand was seen (``q_read``: the arm stopped short),
    it fits the model there, and a joint sent near its limit and read short of it narrows
    :attr:`limits` for the rest of the reach: the model has no joint stops of its own.
    """

    def __init__(
        self, kin: ArmKinematics, config: ServoConfig | None = None,
        prior: CalibrationEstimate | None = None, max_step_rad: float | None = None,
    ) -> None:
        """max_step_rad: no joint of a command moves farther than this from where the arm
        stands (a grasp's short moves, which must not swing round onto another IK branch near
        the table); a target the estimated arm cannot reach so is reported in ``short``."""
        self.kin = kin
        self.config = config or ServoConfig()
        self.max_step_rad = max_step_rad
        # (m, rad) the estimated hand stays from the target at ``next_q``, when it cannot
        # get there within ``max_step_rad``; else None
        self.short: tuple[float, float] | None = None
        self.estimate = prior.copy() if prior is not None else CalibrationEstimate(
            CalibratedArm(kin)
        )
        self._target: Mat4 | None = None
        # the joints' reachable readings: the URDF limits, narrowed where a joint sent near one
        # was read standing short of it (an encoder off toward the limit: the real stop)
        self.limits = (kin.lower.copy(), kin.upper.copy())
        self.next_q: Array | None = None
        self.branch_seeds: list[Array] = []  # other configurations near the target, if stuck
        self.iteration = 0
        self.done = False
        self.success = False

    def start(
        self, target: Mat4, q_now: Array, branch_seeds: Sequence[Array] = ()
    ) -> tuple[Mat4, Array]:
        """Begin a reach: the first IK target and configuration, on the current estimate.

        branch_seeds: configurations near the target on other IK branches (the grid's, for
        its cell), tried when the target cannot be solved from where the arm stands."""
        self._target = np.asarray(target, dtype=float).copy()
        self.branch_seeds = [np.asarray(s, dtype=float) for s in branch_seeds]
        self.limits = (self.kin.lower.copy(), self.kin.upper.copy())
        ik = self.kin.ik(self._target, q_init=q_now, random_restarts=0)
        q0 = ik.q if ik.success else q_now
        q = self.estimate.solve_command(self._target, q0)
        self.next_q = q
        self.iteration, self.done, self.success = 0, False, False
        return self.kin.fk(q), q

    @property
    def correction(self) -> Mat4:
        """``C = t^-1 k`` of the last IK target: the per-cell correction the grid remembers."""
        if self._target is None or self.next_q is None:
            raise RuntimeError("CalibratingServo.start has not been called")
        return invert_transform(self._target) @ self.kin.fk(self.next_q)

    def retarget(self, target: Mat4) -> None:
        """The target seen better (more markers): keep the estimate and the count, aim anew."""
        self._target = np.asarray(target, dtype=float).copy()

    def update(self, measured: Mat4, q_sent: Array, q_read: Array | None = None) -> ServoStep:
        """One measured hand pose ``measured`` (4x4) after sending ``q_sent``.

        q_read: what the encoders read when the image was taken, when the arm did not get all
        the way to ``q_sent`` (held by a contact, or still creeping at the settle timeout).
        The model is fitted to the configuration the hand was seen in: fitted to ``q_sent``
        instead, a hand held 0.06 rad short was read as calibration error, and the next
        commands left it 10 cm from the target, measurement after measurement.
        """
        if self._target is None:
            raise RuntimeError("CalibratingServo.update before start")
        if self.done:
            raise RuntimeError("CalibratingServo.update after the loop ended; call start again")
        self.iteration += 1
        trans_err, rot_err = pose_error(self._target, measured)
        q_seen = np.asarray(q_sent if q_read is None else q_read, dtype=float)
        self.estimate.add(q_seen, measured)
        if q_read is not None:
            self._learn_stops(np.asarray(q_sent, dtype=float), q_seen)
        if trans_err <= self.config.tol_m and rot_err <= self.config.tol_rad:
            # what reached the target is what was sent: its correction is the one to keep
            # (reached at the first measurement, from a remembered correction, ``next_q`` is
            # still the estimate's own answer; a fresh estimate's is the nominal IK, and the
            # "correction" it gave was none: kept for the descent, the hand met the table)
            self.next_q = np.asarray(q_sent, dtype=float).copy()
            self.done = self.success = True
            return ServoStep(True, True, None, trans_err, rot_err, self.iteration)
        if self.iteration >= self.config.max_iterations:
            self.done = True
            return ServoStep(True, False, None, trans_err, rot_err, self.iteration)
        q = self._command(measured, q_seen)
        self.next_q = q
        return ServoStep(False, False, self.kin.fk(q), trans_err, rot_err, self.iteration)

    def _learn_stops(self, q_sent: Array, q_read: Array) -> None:
        """Narrow :attr:`limits` to where joints sent near a limit stopped short of it: sent
        beyond its real stop again, the joint stands there, the hand a centimetre off, and the
        servo measured the same error fifteen times (the model knows no stops)."""
        lower, upper = self.limits
        kin = self.kin
        up = (q_sent > q_read + STOP_SHORT_RAD) & (q_sent > kin.upper - STOP_MARGIN_RAD)
        down = (q_sent < q_read - STOP_SHORT_RAD) & (q_sent < kin.lower + STOP_MARGIN_RAD)
        upper[up] = np.minimum(upper[up], q_read[up])
        lower[down] = np.maximum(lower[down], q_read[down])

    def _command(self, measured: Mat4, q_here: Array) -> Array:
        """The next configuration: the estimated model solved from where the arm stands; when
        that leaves the estimated hand off the target (a local minimum of the solve), also from
        the nominal IK of the constant-error correction ``t v^-1 k``, keeping the better."""
        assert self._target is not None
        target = self._target

        def allowed(candidate: Array) -> bool:
            return self.max_step_rad is None or _travel(candidate, q_here) <= self.max_step_rad

        self.short = None
        q = self.estimate.solve_command(target, q_here, self.limits)
        if _off(self.estimate, q, target) < SOLVED_M and allowed(q):
            return q
        here = self.kin.fk(q_here)
        guess = target @ invert_transform(measured) @ here
        ik = self.kin.ik(guess, q_init=q_here, random_restarts=0)
        best = q if allowed(q) else np.asarray(q_here, dtype=float).copy()
        for seed in (ik.q, self.kin.ik(target, q_init=q_here, random_restarts=0).q):
            candidate = self.estimate.solve_command(target, seed, self.limits)
            if allowed(candidate) and _off(self.estimate, candidate, target) < _off(
                self.estimate, best, target
            ):
                best = candidate
        if _off(self.estimate, best, target) < SOLVED_M:
            return best
        if self.max_step_rad is not None:
            # every other branch is a swing round: the nearest the estimated arm gets, and how
            # far that leaves it (a direct reach ends on it rather than measure it again)
            self.short = pose_error(target, self.estimate.predicted(best))
            return best
        # no solution on this IK branch (a joint would pass its limit): the model predicts the
        # error on every branch, so look on others, and take the solved one that moves least
        solved, nearest, nearest_off = self._branches(q_here)
        if solved:
            return solved[0]
        if nearest is not None and nearest_off < _off(self.estimate, best, target):
            return nearest
        return best

    def other_branches(self, q_here: Array) -> list[Array]:
        """Commands (7,) rad on other IK branches than ``q_here``'s (some joint farther than
        ``max_step_rad`` away) on which the estimated arm reaches the target and the nominal
        arm is free of itself, nearest ``q_here`` first (none found: empty). What a direct
        reach that stopped short (``short``) could go to instead, by a motion its caller
        makes safe."""
        solved, _, _ = self._branches(q_here)
        step = self.max_step_rad if self.max_step_rad is not None else 0.0
        return [c for c in solved if _travel(c, q_here) > step]

    def _branches(self, q_here: Array) -> tuple[list[Array], Array | None, float]:
        """Commands solved from the grid's seeds and from random ones (the same for the same
        measurement count): those on which the estimated arm reaches the target, free of
        itself, by joint travel from ``q_here``; and the nearest miss of the others, with its
        :func:`_off` (inf when there is none)."""
        assert self._target is not None
        target = self._target
        rng = np.random.default_rng(self.iteration)
        seeds = [*self.branch_seeds, *(self.kin.random_configuration(rng) for _ in range(8))]
        solved: list[Array] = []
        nearest: Array | None = None
        nearest_off = math.inf
        for seed in seeds:
            candidate = self.estimate.solve_command(target, seed, self.limits)
            off = _off(self.estimate, candidate, target)
            if off < SOLVED_M and not self.kin.in_collision(candidate):
                solved.append(candidate)
            elif off < nearest_off:
                nearest, nearest_off = candidate, off
        solved.sort(key=lambda c: _travel(c, q_here))
        return solved, nearest, nearest_off

"""Arm kinematics on the robot's URDF with pinocchio: FK, Jacobian, IK, collisions, errors.

The paper (2.4, 2.6) plans the arm with inverse kinematics on the robot model and then lets a
visual loop cancel what the model gets wrong. This module is that model, and also the one
definition of "what the model gets wrong" that the simulator and the arm experiment share.

Shape of it:

- One URDF describes the whole robot; the arm is a fixed-base chain relative to ``base_link``.
  Every joint that is not an arm joint (head pan/tilt) is locked at a reference position with
  ``pin.buildReducedModel``, so the model's configuration *is* the arm's ``q`` (7,) in radians,
  in the order of ``joints``. The head's reference only matters for the head's collision
  shapes (and for ``fk_frame`` of head frames); the camera pose of a moving head is the
  InnerModel's business, not this module's.
- IK is damped least squares on the SE(3) log error ``log6(base_T_tip^-1 base_T_target)``
  in the tip frame, with the joint limits enforced by projection (clamping) after every step,
  tried from the caller's seeds first and then from seeded random configurations. It is a
  pure function of its arguments: the random restarts come from a generator seeded per call.
- Collisions use pinocchio's geometry model (coal) built from the URDF's collision shapes.
  Pairs on the same rigid body or on bodies joined by one joint are never checked, and
  neither are pairs already touching at the home configuration (the arm hanging, q = 0): such
  shapes overlap by construction of the URDF, not because of a motion (as MoveIt's setup
  assistant disables "default" pairs). :attr:`ArmKinematics.allowed_contacts` lists those.
- The calibration error of the paper's experiment (3.2) is defined here once: at level L
  each joint's encoder is off by L x 1.5 deg with a random sign (:func:`encoder_offsets`) and
  each joint origin is displaced by L x 5 mm in a random direction
  (:func:`origin_displacements`). :meth:`ArmKinematics.perturbed_fk` is the forward
  kinematics of the arm so perturbed; the simulator injects the same errors into the
  simulated arm, while IK keeps using the nominal model.

Frames: every pose is a 4x4 ``base_T_<frame>`` in ``base_link`` (x forward, y left, z up).
"""

from __future__ import annotations

import hashlib
import warnings
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import coal
import numpy as np
import pinocchio as pin

from robocog.geometry import Array, Mat4

ARM_JOINTS: tuple[str, ...] = tuple(f"arm_joint_{i}" for i in range(1, 8))
"""The arm's joints, shoulder to wrist; ``q`` (7,) follows this order."""

ENCODER_STEP_RAD = np.deg2rad(1.5)
"""Encoder error per level (paper 3.2): L x 1.5 deg on every joint."""

ORIGIN_STEP_M = 0.005
"""Joint origin displacement per level (paper 3.2): L x 5 mm on every joint."""

Box = tuple[Sequence[float] | Array, Sequence[float] | Array]
"""An axis-aligned box obstacle: (centre (3,) metres, size (3,) metres), base frame."""


@dataclass(frozen=True)
class IKResult:
    """Outcome of :meth:`ArmKinematics.ik`.

    q: (n,) rad, the best configuration found (within the joint limits). success: the pose
    error is within tolerance (and, if asked, ``q`` is collision-free). pos_err: metres,
    rot_err: rad, between the reached and the target tip pose. iterations: DLS steps summed
    over every seed tried.
    """

    q: Array
    success: bool
    pos_err: float
    rot_err: float
    iterations: int


def encoder_offsets(level: float, rng: np.random.Generator, n_joints: int = 7) -> Array:
    """Encoder errors (n_joints,) rad at ``level``: each ``level x 1.5 deg``, random sign.

    Convention: a joint's true angle is its encoder reading plus its offset, so an arm that
    servos its encoders to ``q`` stands at ``q + offsets``. Level 0 gives zeros (one
    draw is still taken from ``rng``, so the stream does not depend on the level).
    """
    signs = rng.integers(0, 2, size=n_joints) * 2.0 - 1.0
    return float(level) * ENCODER_STEP_RAD * signs


def origin_displacements(level: float, rng: np.random.Generator, n_joints: int = 7) -> Array:
    """Joint origin errors (n_joints, 3) m at ``level``: each ``level x 5 mm``, random direction.

    Row j is added to the ``xyz`` of joint j's URDF ``<origin>``, i.e. it is expressed in the
    joint's parent link frame. Directions are uniform on the sphere.
    """
    directions = rng.normal(size=(n_joints, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    return float(level) * ORIGIN_STEP_M * directions


def pose_error(a: Mat4, b: Mat4) -> tuple[float, float]:
    """(translation metres, rotation rad) between two 4x4 poses in one frame."""
    translation = float(np.linalg.norm(a[:3, 3] - b[:3, 3]))
    cosine = 0.5 * (np.trace(a[:3, :3].T @ b[:3, :3]) - 1.0)
    return translation, float(np.arccos(np.clip(cosine, -1.0, 1.0)))


class ArmKinematics:
    """The arm of a URDF robot, fixed to ``base_link``: FK, Jacobian, IK, collision checks.

    urdf_path: the robot URDF (collision shapes are resolved relative to its folder).
    tip_frame: the URDF link whose pose FK returns and IK reaches (default the palm centre).
    joints: the arm's revolute joints in ``q`` order; every other joint is locked at
    ``locked_positions`` (rad, default 0). The model is read once and never perturbed.
    """

    def __init__(
        self,
        urdf_path: str | Path,
        tip_frame: str = "grasp_frame",
        joints: Sequence[str] = ARM_JOINTS,
        locked_positions: Mapping[str, float] | None = None,
        package_dirs: Sequence[str | Path] | None = None,
    ) -> None:
        self.urdf_path = Path(urdf_path)
        self.urdf_text = self.urdf_path.read_text()
        self.tip_frame = tip_frame
        self.joints = tuple(joints)
        self.locked_positions = dict(locked_positions or {})
        dirs = [str(d) for d in (package_dirs or [self.urdf_path.parent])]
        full = pin.buildModelFromUrdf(str(self.urdf_path))
        full_geometry = pin.buildGeomFromUrdf(
            full, str(self.urdf_path), pin.COLLISION, package_dirs=dirs
        )
        for name in self.joints:
            if not full.existJointName(name):
                raise ValueError(f"{self.urdf_path}: no joint {name!r}")
            if full.joints[full.getJointId(name)].nq != 1:
                raise ValueError(f"{self.urdf_path}: joint {name!r} is not a 1-DOF joint")
        unknown = set(self.locked_positions) - set(full.names)
        if unknown:
            raise ValueError(f"{self.urdf_path}: locked_positions names unknown joints {unknown}")
        reference = pin.neutral(full)
        locked = []
        for joint_id in range(1, full.njoints):
            name = full.names[joint_id]
            if name in self.joints:
                continue
            locked.append(joint_id)
            if name in self.locked_positions:
                reference[full.joints[joint_id].idx_q] = self.locked_positions[name]
        self.model, self.geometry = pin.buildReducedModel(full, full_geometry, locked, reference)
        if self.model.nq != len(self.joints):
            raise ValueError(
                f"{self.urdf_path}: the arm joints must be 1-DOF, got nq={self.model.nq}"
            )
        if not self.model.existFrame(tip_frame):
            raise ValueError(f"{self.urdf_path}: no frame {tip_frame!r}")
        self.data = self.model.createData()
        self._tip_id = self.model.getFrameId(tip_frame)
        # q (caller order) -> pinocchio's q vector
        self._q_index = np.array(
            [self.model.joints[self.model.getJointId(n)].idx_q for n in self.joints]
        )
        self._joint_ids = [self.model.getJointId(n) for n in self.joints]
        self.lower = self.model.lowerPositionLimit[self._q_index].copy()
        self.upper = self.model.upperPositionLimit[self._q_index].copy()
        self.home = np.clip(np.zeros(len(self.joints)), self.lower, self.upper)
        self._moving = {
            i for i, g in enumerate(self.geometry.geometryObjects) if g.parentJoint != 0
        }
        self.allowed_contacts = self._setup_collision_pairs()
        self._perturbed: tuple[bytes, pin.Model, pin.Data] | None = None

    # --- configuration helpers ------------------------------------------------------------

    @property
    def n_joints(self) -> int:
        return len(self.joints)

    def _to_pin(self, q: Array) -> Array:
        q = np.asarray(q, dtype=float)
        if q.shape != (self.n_joints,):
            raise ValueError(f"expected q of shape ({self.n_joints},), got {q.shape}")
        full = np.empty(self.model.nq)
        full[self._q_index] = q
        return full

    def _from_pin(self, q_pin: Array) -> Array:
        return np.asarray(q_pin[self._q_index], dtype=float)

    def clip(self, q: Array) -> Array:
        """``q`` projected into the joint limits (rad)."""
        return np.clip(np.asarray(q, dtype=float), self.lower, self.upper)

    def random_configuration(self, rng: np.random.Generator) -> Array:
        """A configuration (n,) rad drawn uniformly within the joint limits."""
        return rng.uniform(self.lower, self.upper)

    def identity_key(self) -> str:
        """Hash of what the model depends on: URDF text, tip frame, joints, locked positions."""
        text = "\n".join(
            [
                self.urdf_text,
                self.tip_frame,
                ",".join(self.joints),
                repr(sorted(self.locked_positions.items())),
            ]
        )
        return hashlib.sha256(text.encode()).hexdigest()

    # --- forward kinematics -------------------------------------------------------------------

    def fk(self, q: Array) -> Mat4:
        """base_T_tip (4x4) at joint angles ``q`` (n,) rad."""
        return self.fk_frame(q, self.tip_frame)

    def fk_frame(self, q: Array, frame_name: str) -> Mat4:
        """base_T_frame (4x4) of any URDF link or joint frame at ``q`` (locked joints at rest)."""
        if not self.model.existFrame(frame_name):
            raise ValueError(f"{self.urdf_path}: no frame {frame_name!r}")
        frame_id = self.model.getFrameId(frame_name)
        pin.forwardKinematics(self.model, self.data, self._to_pin(q))
        return pin.updateFramePlacement(self.model, self.data, frame_id).homogeneous

    def jacobian(self, q: Array) -> Array:
        """Tip Jacobian (6, n) at ``q``: rows vx vy vz (m/rad) of the tip origin, then wx wy wz,
        all expressed in the base frame (pinocchio's LOCAL_WORLD_ALIGNED)."""
        q_pin = self._to_pin(q)
        jac = pin.computeFrameJacobian(
            self.model, self.data, q_pin, self._tip_id, pin.LOCAL_WORLD_ALIGNED
        )
        return np.asarray(jac[:, self._q_index])

    def perturbed_fk(
        self, q: Array, offsets: Array, displacements: Array, frame_name: str | None = None
    ) -> Mat4:
        """base_T_tip of the mis-calibrated arm whose encoders read ``q`` (n,) rad.

        offsets: (n,) rad, true angle minus encoder reading (:func:`encoder_offsets`).
        displacements: (n, 3) metres added to each joint origin, in its parent link frame
        (:func:`origin_displacements`). The nominal model is not modified.
        """
        displacements = np.asarray(displacements, dtype=float)
        offsets = np.asarray(offsets, dtype=float)
        if displacements.shape != (self.n_joints, 3) or offsets.shape != (self.n_joints,):
            raise ValueError(
                f"perturbed_fk needs offsets ({self.n_joints},) and displacements "
                f"({self.n_joints}, 3), got {offsets.shape} and {displacements.shape}"
            )
        model, data = self._perturbed_model(displacements)
        frame_id = model.getFrameId(frame_name or self.tip_frame)
        pin.forwardKinematics(model, data, self._to_pin(np.asarray(q) + offsets))
        return pin.updateFramePlacement(model, data, frame_id).homogeneous

    def _perturbed_model(self, displacements: Array) -> tuple[pin.Model, pin.Data]:
        key = displacements.tobytes()
        if self._perturbed is not None and self._perturbed[0] == key:
            return self._perturbed[1], self._perturbed[2]
        model = pin.Model(self.model)
        for joint_id, shift in zip(self._joint_ids, displacements, strict=True):
            # the URDF origin hangs from the parent link's frame, which may itself be placed
            # in the parent joint's frame through fixed joints (the arm mount, for joint 1)
            joint_frame = model.frames[model.getFrameId(model.names[joint_id])]
            parent_link = model.frames[joint_frame.parentFrame].placement
            placement = model.jointPlacements[joint_id]
            placement.translation = placement.translation + parent_link.rotation @ shift
            model.jointPlacements[joint_id] = placement
        data = model.createData()
        self._perturbed = (key, model, data)
        return model, data

    # --- inverse kinematics -------------------------------------------------------------------

    def ik(
        self,
        target: Mat4,
        seeds: Iterable[Array] = (),
        q_init: Array | None = None,
        position_only: bool = False,
        tol_m: float = 1e-4,
        tol_rad: float = 1e-3,
        max_iters: int = 100,
        random_restarts: int = 10,
        rng: np.random.Generator | None = None,
        collision_free: bool = False,
        extra_obstacles: Sequence[Box] | None = None,
    ) -> IKResult:
        """Joint angles putting the tip at ``target`` (4x4 base_T_tip).

        Tries ``q_init``, then ``seeds``, then ``random_restarts`` configurations drawn from
        ``rng`` (default ``default_rng(0)``, so the call is deterministic), running at most
        ``max_iters`` damped least-squares steps from each, and returns the first success or
        else the closest miss. With ``position_only`` the orientation is free (``rot_err`` is
        still reported). With ``collision_free`` a solution that collides (self or
        ``extra_obstacles``) does not count as a success.
        """
        target_se3 = _se3(target)
        rng = rng if rng is not None else np.random.default_rng(0)
        starts: list[Array] = []
        if q_init is not None:
            starts.append(np.asarray(q_init, dtype=float))
        starts.extend(np.asarray(s, dtype=float) for s in seeds)
        best: IKResult | None = None
        best_score = np.inf
        iterations = 0
        for attempt in range(len(starts) + random_restarts):
            start = starts[attempt] if attempt < len(starts) else self.random_configuration(rng)
            q, pos_err, rot_err, steps = self._dls(
                target_se3, self.clip(start), position_only, tol_m, tol_rad, max_iters
            )
            iterations += steps
            reached = pos_err <= tol_m and (position_only or rot_err <= tol_rad)
            if reached and collision_free and self.in_collision(q, extra_obstacles):
                reached = False
            score = pos_err + 0.1 * rot_err * (not position_only) + (0.0 if reached else 1e3)
            if score < best_score:
                best_score = score
                best = IKResult(self._from_pin(q), reached, pos_err, rot_err, iterations)
            if reached:
                break
        if best is None:
            raise ValueError("ik needs at least one seed or random_restarts >= 1")
        return IKResult(best.q, best.success, best.pos_err, best.rot_err, iterations)

    def _dls(
        self,
        target: pin.SE3,
        q0: Array,
        position_only: bool,
        tol_m: float,
        tol_rad: float,
        max_iters: int,
    ) -> tuple[Array, float, float, int]:
        """Damped least squares from ``q0`` (caller order); returns pinocchio-order q and errors."""
        model, data, tip = self.model, self.data, self._tip_id
        lower, upper = model.lowerPositionLimit, model.upperPositionLimit
        q = self._to_pin(q0)
        damping = 1e-4
        max_step = 0.5  # rad, largest joint change per iteration
        steps = 0
        previous = np.inf
        stalled = 0
        while True:
            pin.forwardKinematics(model, data, q)
            current = pin.updateFramePlacement(model, data, tip)
            tip_T_target = current.actInv(target)
            error = pin.log6(tip_T_target).vector  # tip frame: linear, angular
            pos_err = float(np.linalg.norm(target.translation - current.translation))
            rot_err = float(np.linalg.norm(error[3:]))
            if pos_err <= tol_m and (position_only or rot_err <= tol_rad):
                return q, pos_err, rot_err, steps
            if steps >= max_iters or stalled >= 10:
                return q, pos_err, rot_err, steps
            if position_only:
                jac = pin.computeFrameJacobian(model, data, q, tip, pin.LOCAL_WORLD_ALIGNED)[:3]
                residual = target.translation - current.translation
            else:
                jac = pin.computeFrameJacobian(model, data, q, tip, pin.LOCAL)
                jac = pin.Jlog6(tip_T_target) @ jac
                residual = error
            gram = jac @ jac.T
            gram[np.diag_indices_from(gram)] += damping
            dq = jac.T @ np.linalg.solve(gram, residual)
            largest = np.max(np.abs(dq))
            if largest > max_step:
                dq *= max_step / largest
            q = np.clip(q + dq, lower, upper)
            steps += 1
            score = pos_err + 0.1 * rot_err
            stalled = stalled + 1 if score > 0.99 * previous else 0
            previous = min(previous, score)

    # --- collisions ---------------------------------------------------------------------------

    def _setup_collision_pairs(self) -> tuple[tuple[str, str], ...]:
        geometry, parents = self.geometry, self.model.parents
        objects = geometry.geometryObjects
        geometry.removeAllCollisionPairs()
        for a in range(len(objects)):
            for b in range(a + 1, len(objects)):
                joint_a, joint_b = objects[a].parentJoint, objects[b].parentJoint
                if a not in self._moving and b not in self._moving:
                    continue
                if joint_a == joint_b or parents[joint_a] == joint_b or parents[joint_b] == joint_a:
                    continue
                geometry.addCollisionPair(pin.CollisionPair(a, b))
        self.geometry_data = pin.GeometryData(geometry)
        pin.computeCollisions(
            self.model, self.data, geometry, self.geometry_data, self._to_pin(self.home), False
        )
        allowed = []
        for index in reversed(range(len(geometry.collisionPairs))):
            if self.geometry_data.collisionResults[index].isCollision():
                pair = geometry.collisionPairs[index]
                allowed.append((objects[pair.first].name, objects[pair.second].name))
                geometry.removeCollisionPair(pair)
        self.geometry_data = pin.GeometryData(geometry)
        self._collision_request = coal.CollisionRequest()
        for request in [*self.geometry_data.collisionRequests, self._collision_request]:
            _without_cached_guess(request)
        return tuple(sorted(allowed))

    @property
    def collision_pair_count(self) -> int:
        """Number of shape pairs :meth:`in_collision` checks for self-collision."""
        return len(self.geometry.collisionPairs)

    def in_collision(self, q: Array, extra_obstacles: Sequence[Box] | None = None) -> bool:
        """Does the arm at ``q`` (n,) rad touch the robot itself or any of ``extra_obstacles``?

        extra_obstacles: axis-aligned boxes (centre (3,), size (3,)) metres in the base frame,
        checked against the arm's moving shapes only.
        """
        q_pin = self._to_pin(q)
        if pin.computeCollisions(
            self.model, self.data, self.geometry, self.geometry_data, q_pin, True
        ):
            return True
        if not extra_obstacles:
            return False
        # computeCollisions has placed the shapes at q
        objects = self.geometry.geometryObjects
        for center, size in extra_obstacles:
            box = coal.Box(*np.asarray(size, dtype=float))
            box_pose = coal.Transform3s(np.eye(3), np.asarray(center, dtype=float))
            for index in self._moving:
                placement = self.geometry_data.oMg[index]
                shape_pose = coal.Transform3s(placement.rotation, placement.translation)
                result = coal.CollisionResult()
                coal.collide(
                    objects[index].geometry,
                    shape_pose,
                    box,
                    box_pose,
                    self._collision_request,
                    result,
                )
                if result.isCollision():
                    return True
        return False

    def motion_free(
        self,
        q_from: Array,
        q_to: Array,
        step_rad: float = 0.1,
        extra_obstacles: Sequence[Box] | None = None,
        check_ends: bool = False,
    ) -> bool:
        """Is the straight joint-space motion ``q_from -> q_to`` collision-free?

        Checks configurations spaced at most ``step_rad`` apart on every joint; the ends are
        checked only with ``check_ends`` (callers usually know them to be free).
        """
        q_from, q_to = np.asarray(q_from, dtype=float), np.asarray(q_to, dtype=float)
        count = int(np.ceil(np.max(np.abs(q_to - q_from)) / step_rad))
        fractions = np.linspace(0.0, 1.0, max(count, 1) + 1)
        if not check_ends:
            fractions = fractions[1:-1]
        for s in fractions:
            if self.in_collision(q_from + s * (q_to - q_from), extra_obstacles):
                return False
        return True


def _without_cached_guess(request: coal.CollisionRequest) -> None:
    """Make GJK start from its default guess at every call.

    pinocchio enables coal's cached GJK guess (the last call's separating direction), which
    makes the verdict on shapes touching within a fraction of a millimetre depend on what
    was checked before: the same ``q`` could answer differently, and a grid build would not
    be reproducible. The flag is deprecated in coal 3 but still honoured.
    """
    request.gjk_initial_guess = coal.GJKInitialGuess.DefaultGuess
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        request.enable_cached_gjk_guess = False


def _se3(transform: Mat4) -> pin.SE3:
    transform = np.asarray(transform, dtype=float)
    if transform.shape != (4, 4) or not np.isfinite(transform).all():
        raise ValueError(f"expected a finite 4x4 transform, got shape {transform.shape}")
    return pin.SE3(transform[:3, :3].copy(), transform[:3, 3].copy())

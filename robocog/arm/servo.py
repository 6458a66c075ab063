"""The paper's visual servo (2.6) as a pure, step-wise state machine.

The arm actor cannot block waiting for the hand to move and the camera to see it, so the
loop is cut at the measurement: :meth:`VisualServo.start` gives the first IK target, and each
:meth:`VisualServo.update` takes one measured hand pose and answers "done" or "send this
next IK target". No time, no I/O; the actor owns the clock and the time-out.

The plant. The actor sends an IK target ``k`` (a hand pose, 4x4) to the arm; with a badly
calibrated arm the hand ends at ``v = F(k)``, not at ``k``. The camera measures ``v``; ``t`` is
the target; all three are in one frame (the camera's, or the base's: the update below is the
same in either, because changing the frame left-multiplies all three and cancels out).

The update. The paper asks for a corrected target with ``k_t_t = -v_t_t`` and
``k_R_t = (v_R_t)^-1``: the target seen from k is the inverse of the target seen from v,
i.e. ``k^-1 t = (v^-1 t)^-1``, so ``k = t v^-1 t``. That is exact for the first step
(``k_0 = t``), but taken literally at later steps it forgets the correction already applied
and oscillates between ``t`` and ``t E^-1``. The loop therefore keeps an estimate of the arm's
error and inverts it. We model the error in the hand (tool) frame, ``v = k E``:

    measured error   E_i = k_i^-1 v_i
    estimate         Ê_i = Ê_{i-1} exp(gain * log(Ê_{i-1}^-1 E_i))    (gain = 1: Ê_i = E_i)
    next IK target   k_{i+1} = t Ê_i^-1                                (gain = 1: t v_i^-1 k_i)

With ``k_0 = t`` the first step is the paper's ``t v_0^-1 t``. For a constant error ``E`` the
hand lands on ``t`` after one correction. Why the tool frame: encoder and link errors move
the hand with the arm, so an error expressed on the hand changes little between nearby
targets, and the learned correction ``C = t^-1 k`` (so that ``k = t C``) is independent of
the frame ``t`` is expressed in, which makes it storable per grid cell and reusable
(:meth:`VisualServo.start` takes it as ``correction``). ``error_frame="base"`` models
``v = E k`` instead (``k_{i+1} = k_i v_i^-1 t`` at gain 1), exact when the error is a fixed
rigid motion of the whole arm (e.g. a mis-mounted shoulder) but, for ``v = k E``, exact only
at the first step; each form converges to first order for the other kind of error. On the
arm with the paper's encoder and joint-origin errors (``benchmarks/bench_arm.py``) the two
need about the same number of iterations (which one is ahead changes with the seed), so the
default is the one the learned correction fits.
A gain below 1 averages measurement noise over iterations at the price of more of them.

The secant update (``update="broyden"``, the default). The error is not constant: it changes
with the configuration, so where the IK solution moves quickly with the target the
constant-error loop contracts to a centimetre and then grows again. The loop therefore also
learns how the error changes with the target sent. In the tool frame at ``t``, with
``x = log(t^-1 k)`` the target sent and ``e = log(k^-1 v)`` the error measured there (both
6-vectors, translation in metres, rotation scaled by :data:`ROTATION_LENGTH_M`), it keeps a
first-order model ``e(x) = e_i + A (x - x_i)`` and sends the ``x`` that cancels it, from
``exp(x) exp(e(x)) = 1`` to first order: ``(1 + A) x = A x_i - e_i``. ``A`` starts at zero (the
constant-error model: the first correction is the paper's) and after each measurement takes
Broyden's rank-one update ``A += (de - A dx) dx^T / dx^T dx`` along the step just made, when
that step is large enough for the difference of two measurements to exceed their noise.
A model that would amplify a step (``|A| >= MAX_SENSITIVITY``) is scaled back.

When IK cannot reach ``k`` exactly (a joint limit), the actor passes what it did send
(``commanded``, the nominal FK of the IK solution) to :meth:`VisualServo.update`; the error is
then measured against that pose, so an IK miss is not read as arm error (no wind-up).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
import pinocchio as pin

from robocog.arm.kinematics import pose_error
from robocog.geometry import Mat4, invert_transform

ROTATION_LENGTH_M = 0.1  # a radian of hand rotation weighs like this many metres in the secant
MIN_SECANT_STEP = 0.002  # a step (scaled 6-vector norm) below this does not update the model
MAX_SENSITIVITY = 0.8  # the secant model's largest singular value is kept below this
_SCALE = np.array([1.0, 1.0, 1.0, ROTATION_LENGTH_M, ROTATION_LENGTH_M, ROTATION_LENGTH_M])


@dataclass(frozen=True)
class ServoConfig:
    """Stop when the seen hand is within ``tol_m`` metres and ``tol_rad`` radians of the target;
    give up after ``max_iterations`` measurements. ``gain`` in (0, 1]; ``error_frame`` "tool"
    (``v = k E``) or "base" (``v = E k``); ``update`` "broyden" (the secant model of how the
    error changes, tool frame only) or "constant"; see the module docstring."""

    tol_m: float = 0.005
    tol_rad: float = 0.1
    max_iterations: int = 15
    gain: float = 1.0
    error_frame: Literal["tool", "base"] = "tool"
    update: Literal["broyden", "constant", "model"] = "broyden"

    def __post_init__(self) -> None:
        if not 0.0 < self.gain <= 1.0:
            raise ValueError(f"ServoConfig.gain must be in (0, 1], got {self.gain}")
        if self.tol_m <= 0.0 or self.tol_rad <= 0.0 or self.max_iterations < 1:
            raise ValueError("ServoConfig needs tol_m > 0, tol_rad > 0 and max_iterations >= 1")
        if self.error_frame not in ("tool", "base"):
            raise ValueError(
                f"ServoConfig.error_frame must be 'tool' or 'base', got {self.error_frame!r}"
            )
        if self.update not in ("broyden", "constant", "model"):
            raise ValueError(
                "ServoConfig.update must be 'broyden', 'constant' or 'model', got "
                f"{self.update!r}"
            )


@dataclass(frozen=True)
class ServoStep:
    """What one measurement led to.

    done: the loop has ended (success or give-up); next_k is then None. success: the seen
    hand is within tolerance. next_k: the next IK target (4x4, the frame of t) to send.
    trans_err (m), rot_err (rad): seen hand v against target t. iteration: measurements so far.
    """

    done: bool
    success: bool
    next_k: Mat4 | None
    trans_err: float
    rot_err: float
    iteration: int


class VisualServo:
    """One reach at a time: ``k = start(t)``, then ``update(v)`` per measurement until done."""

    def __init__(self, config: ServoConfig | None = None) -> None:
        self.config = config or ServoConfig()
        self._target: Mat4 | None = None
        self._k: Mat4 | None = None
        self._error = pin.SE3.Identity()  # Ê, in the configured frame convention
        self._sensitivity = np.zeros((6, 6))  # A of the secant model (scaled coordinates)
        self._last: tuple[np.ndarray, np.ndarray] | None = None  # (x, e) of the last measurement
        self.iteration = 0
        self.done = False
        self.success = False

    @property
    def target(self) -> Mat4:
        if self._target is None:
            raise RuntimeError("VisualServo.start has not been called")
        return self._target.copy()

    @property
    def k(self) -> Mat4:
        """The IK target currently sent (4x4)."""
        if self._k is None:
            raise RuntimeError("VisualServo.start has not been called")
        return self._k.copy()

    @property
    def correction(self) -> Mat4:
        """``C = t^-1 k`` of the current IK target: what :meth:`start` may begin with next time."""
        return invert_transform(self.target) @ self.k

    def start(self, target: Mat4, correction: Mat4 | None = None) -> Mat4:
        """Begin a reach to ``target`` (4x4, camera_T_target or base_T_target); returns ``k_0``.

        Without ``correction``, ``k_0 = t`` (the paper). With a remembered correction ``C``
        (4x4, as given by :attr:`correction` at the end of an earlier reach), ``k_0 = t C``.
        """
        t = _checked(target, "target")
        c = np.eye(4) if correction is None else _checked(correction, "correction")
        self._target = t
        self._k = t @ c
        # the error estimate that makes k_0 = t Ê^-1 (tool) or Ê^-1 t (base)
        if self.config.error_frame == "tool":
            self._error = pin.SE3(invert_transform(c))
        else:
            self._error = pin.SE3(t @ invert_transform(c) @ invert_transform(t))
        self._sensitivity = np.zeros((6, 6))
        self._last = None
        self.iteration = 0
        self.done = False
        self.success = False
        return self._k.copy()

    def update(self, measured: Mat4, commanded: Mat4 | None = None) -> ServoStep:
        """Take one measured hand pose ``v`` (4x4, same frame as the target) and decide.

        commanded: the hand pose the arm was actually sent to, as the nominal model sees it
        (FK of the IK solution), when IK could not reach the requested ``k`` exactly (a
        joint limit). The error is then measured against what was sent, not against the
        unreachable ``k``; without it an IK miss would be read as arm error and wind the
        target further out at every iteration. Default: ``k`` itself.
        """
        if self._target is None or self._k is None:
            raise RuntimeError("VisualServo.update before start")
        if self.done:
            raise RuntimeError("VisualServo.update after the loop ended; call start again")
        v = _checked(measured, "measured hand pose")
        self.iteration += 1
        trans_err, rot_err = pose_error(self._target, v)
        if trans_err <= self.config.tol_m and rot_err <= self.config.tol_rad:
            self.done = self.success = True
            return ServoStep(True, True, None, trans_err, rot_err, self.iteration)
        if self.iteration >= self.config.max_iterations:
            self.done = True
            return ServoStep(True, False, None, trans_err, rot_err, self.iteration)
        sent = self._k if commanded is None else _checked(commanded, "commanded hand pose")
        k, t = pin.SE3(sent), pin.SE3(self._target)
        if self.config.error_frame == "tool" and self.config.update == "broyden":
            next_k = self._secant_step(k, t, pin.SE3(v))
        elif self.config.error_frame == "tool":
            measured_error = k.actInv(pin.SE3(v))  # k^-1 v
            step = self._error.actInv(measured_error)  # Ê^-1 E
            self._error = self._error * pin.exp6(self.config.gain * pin.log6(step))
            next_k = t * self._error.inverse()
        else:
            measured_error = pin.SE3(v) * k.inverse()  # v k^-1
            step = measured_error * self._error.inverse()  # E Ê^-1
            self._error = pin.exp6(self.config.gain * pin.log6(step)) * self._error
            next_k = self._error.inverse() * t
        self._k = next_k.homogeneous
        return ServoStep(False, False, self._k.copy(), trans_err, rot_err, self.iteration)

    def _secant_step(self, k: pin.SE3, t: pin.SE3, v: pin.SE3) -> pin.SE3:
        """The next IK target of the secant loop (module docstring): ``x`` sent, ``e`` seen."""
        x = pin.log6(t.actInv(k)).vector * _SCALE  # t^-1 k
        e = pin.log6(k.actInv(v)).vector * _SCALE  # k^-1 v
        if self._last is not None:
            dx, de = x - self._last[0], e - self._last[1]
            norm = float(dx @ dx)
            if norm > MIN_SECANT_STEP**2:
                a = self._sensitivity + np.outer(de - self._sensitivity @ dx, dx) / norm
                largest = float(np.linalg.norm(a, 2))
                if largest > MAX_SENSITIVITY:
                    a *= MAX_SENSITIVITY / largest
                self._sensitivity = a
        self._last = (x, e)
        a = self._sensitivity
        x_next = np.linalg.solve(np.eye(6) + a, a @ x - e)
        step = x_next - x
        x_next = x + self.config.gain * step
        return t * pin.exp6(pin.Motion(x_next / _SCALE))


def _checked(transform: Mat4, what: str) -> Mat4:
    matrix = np.asarray(transform, dtype=float)
    if matrix.shape != (4, 4) or not np.isfinite(matrix).all():
        raise ValueError(f"{what} must be a finite 4x4 transform, got shape {matrix.shape}")
    return matrix.copy()

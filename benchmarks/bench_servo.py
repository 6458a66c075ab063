"""Servo benchmark: the arm experiment's loop for many calibration draws, in seconds.

The scenario ``arm_calibration`` runs the paper's experiment (3.2) in pybullet with rendered
images: 640 reaches take minutes. This replica runs the same loop without the renderer so that
many calibration draws can be compared:

- the same arm (``ArmKinematics`` on ``ursus.urdf``) and the same grid ``G_A`` (built once in a
  temporary folder);
- the same errors: :meth:`ArmCalibration.draw` for ``(level, seed)``, the simulated arm's
  encoder offsets and joint-origin displacements, applied by :meth:`ArmKinematics.perturbed_fk`
  (the analytic counterpart of the perturbed URDF pybullet loads; ``tests/test_kinematics.py``
  checks that the two agree);
- the same targets (``sample_targets`` with the scenario's box, orientation and tilt) reached one
  after the other from where the last reach ended, as the experiment does;
- the same planning: a path through the grid to the first IK target, then each corrected target
  solved near the current configuration (:func:`robocog.arm.ik_policy.ik_near`, the arm actor's
  policy);
- the camera is replaced by the truth plus Gaussian noise of the size the depth-refined tag
  measurement shows in the rendered images (``--noise-mm``, ``--noise-mrad``, per axis, on the
  hand and on the target alike), and the servo stops on what is *seen*, at the scenario's
  4 mm / 0.08 rad; success is judged on the *truth* at 5 mm / 0.1 rad, as the recorder does;
- ``--prior`` starts each reach from the correction learned on the earlier reaches of the same
  draw (the grid's corrections, nearest cell), as a robot that keeps its grid does.

- a joint stops at its URDF limit as the simulated one does (the true target is clipped), so
  an encoder off toward a limit leaves the hand short; the servo is then told the encoders'
  reading, as the arm actor tells it when the joints stood more than ``SETTLE_RAD`` short.

What it does not model: backlash (``--backlash`` adds a dead band like the simulator's) and the
occasional missing tag (the actor then turns the hand to the camera).

Run:  python benchmarks/bench_servo.py [--seeds 0:10] [--levels 1:7] [--targets 50]
          [--update model|broyden|constant] [--prior]
Prints one line per level and seed (success, iterations median / mean / max, true error), then
one line per level over all seeds.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from robocog.arm.calibration import CalibratingServo, CalibrationEstimate
from robocog.arm.experiment import ArmCalibration, sample_targets
from robocog.arm.grid import ArmGrid, ArmGridConfig, ArmPlanningError, build_grid
from robocog.arm.ik_policy import ik_near
from robocog.arm.kinematics import ArmKinematics, IKResult, pose_error
from robocog.arm.servo import ServoConfig, ServoStep, VisualServo
from robocog.geometry import Array, Mat4, make_transform, rot_axis
from robocog.scenario import bundled_scenarios_dir, load_scenario

SUCCESS_M, SUCCESS_RAD = 0.005, 0.1  # judged on the truth, as the recorder does
SETTLE_RAD = 0.002  # the arm actor's default settle_rad: joints nearer their command arrived


@dataclass
class Outcome:
    success: bool
    iterations: int
    true_m: float
    true_rad: float


def noisy(pose: Mat4, rng: np.random.Generator, noise_m: float, noise_rad: float) -> Mat4:
    """``pose`` as a camera would measure it: Gaussian translation and rotation errors."""
    if noise_m <= 0.0 and noise_rad <= 0.0:
        return pose
    turn = rng.normal(0.0, noise_rad, 3)
    angle = float(np.linalg.norm(turn))
    rotation = rot_axis(turn / angle, angle) if angle > 0.0 else np.eye(3)
    return make_transform(rotation @ pose[:3, :3], pose[:3, 3] + rng.normal(0.0, noise_m, 3))


class BacklashArm:
    """Where a joint really stands when commanded ``q``: half a dead band behind after a
    reversal of its direction (as the simulator's backlash model)."""

    def __init__(self, width_rad: float, q: Array) -> None:
        self.width = width_rad
        self.commanded = q.copy()
        self.lag = np.zeros_like(q)

    def move(self, q: Array) -> Array:
        if self.width > 0.0:
            direction = np.sign(q - self.commanded)
            moving = direction != 0.0
            self.lag[moving] = -direction[moving] * self.width / 2.0
        self.commanded = q.copy()
        return q + self.lag


def _servo_loop(
    kin: ArmKinematics,
    target: Mat4,
    q_sent: Array,
    calibration: ArmCalibration,
    rng: np.random.Generator,
    noise: tuple[float, float],
    backlash: BacklashArm,
    measure: Callable[[Mat4, Array, Array | None], ServoStep],
    next_solution: Callable[[Mat4, Array], IKResult | None],
) -> tuple[Outcome, Array]:
    """Measure the perturbed hand at ``q_sent``, let the servo decide, send its next target;
    until the servo is done (or no IK solution is left). Success is judged on the truth."""
    iterations = 0
    offsets = calibration.offsets
    while True:
        # the real joint stops at its URDF limit (the simulator clips the true target), which
        # an encoder off toward the limit puts inside the range the model allows; the
        # encoders then read the stop, and the actor reports that reading (beyond SETTLE_RAD)
        link = backlash.move(q_sent)
        stop = np.clip(link + offsets, kin.lower, kin.upper) - offsets
        q_read = q_sent + (stop - link)
        stopped = float(np.max(np.abs(q_read - q_sent))) > SETTLE_RAD
        hand = kin.perturbed_fk(stop, offsets, calibration.displacements)
        step = measure(noisy(hand, rng, *noise), q_sent, q_read if stopped else None)
        iterations += 1
        true_m, true_rad = pose_error(hand, target)
        if step.done or step.next_k is None:
            ok = true_m <= SUCCESS_M and true_rad <= SUCCESS_RAD and step.success
            return Outcome(ok, iterations, true_m, true_rad), q_sent
        solution = next_solution(step.next_k, q_sent)
        if solution is None:
            return Outcome(False, iterations, true_m, true_rad), q_sent
        q_sent = solution.q


def reach(
    kin: ArmKinematics,
    grid: ArmGrid,
    target: Mat4,
    q: Array,
    calibration: ArmCalibration,
    config: ServoConfig,
    rng: np.random.Generator,
    noise: tuple[float, float],
    backlash: BacklashArm,
    correction: Mat4 | None,
) -> tuple[Outcome, Array, VisualServo]:
    """One reach of the experiment: grid path to the first IK target, then the servo."""
    servo = VisualServo(config)
    seen_target = noisy(target, rng, *noise)
    k = servo.start(seen_target, correction)
    try:
        solution = grid.plan(q, k).final
    except ArmPlanningError:
        solution = ik_near(kin, k, q, anywhere=True)
        if solution is None:
            return Outcome(False, 0, np.inf, np.inf), q, servo
    outcome, q_end = _servo_loop(
        kin, target, solution.q, calibration, rng, noise, backlash,
        lambda seen, sent, read: servo.update(seen, commanded=kin.fk(sent if read is None else read)),
        lambda k_next, sent: ik_near(kin, k_next, sent),
    )
    return outcome, q_end, servo


def reach_model(
    kin: ArmKinematics,
    grid: ArmGrid,
    target: Mat4,
    q: Array,
    calibration: ArmCalibration,
    config: ServoConfig,
    rng: np.random.Generator,
    noise: tuple[float, float],
    backlash: BacklashArm,
    estimate: CalibrationEstimate | None,
) -> tuple[Outcome, Array, CalibratingServo]:
    """One reach with the calibrating servo: grid path to the first configuration, then the
    loop on the estimated arm (each command solved from where the arm stands)."""
    servo = CalibratingServo(kin, config, estimate)
    seen_target = noisy(target, rng, *noise)
    cell = grid.nearest_cell(seen_target[:3, 3])
    seeds = list(grid.cell_configs(cell)) if cell is not None else []
    k, _ = servo.start(seen_target, q, seeds)
    try:
        solution = ik_near(kin, k, grid.plan(q, k).final.q)
    except ArmPlanningError:
        solution = ik_near(kin, k, q, anywhere=True)
    if solution is None:
        return Outcome(False, 0, np.inf, np.inf), q, servo

    def next_solution(k_next: Mat4, sent: Array) -> IKResult | None:
        # k_next is the nominal FK of the servo's configuration: IK from there returns it
        assert servo.next_q is not None
        return ik_near(kin, k_next, servo.next_q) or ik_near(kin, k_next, sent)

    outcome, q_end = _servo_loop(
        kin, target, solution.q, calibration, rng, noise, backlash, servo.update, next_solution
    )
    return outcome, q_end, servo


def run_draw(
    kin: ArmKinematics,
    grid: ArmGrid,
    targets: list[Mat4],
    level: int,
    seed: int,
    config: ServoConfig,
    noise: tuple[float, float],
    backlash_rad: float,
    prior: bool,
) -> list[Outcome]:
    calibration = ArmCalibration.draw(level, seed, backlash_rad)
    rng = np.random.default_rng([seed, level, 7])
    q = kin.home.copy()
    backlash = BacklashArm(backlash_rad, q)
    grid.corrections.clear()  # each draw learns from nothing
    outcomes = []
    estimate: CalibrationEstimate | None = None
    for target in targets:
        if config.update == "model":
            outcome, q, model_servo = reach_model(
                kin, grid, target, q, calibration, config, rng, noise, backlash,
                estimate if prior else None,
            )
            if prior:
                estimate = model_servo.estimate
            outcomes.append(outcome)
            continue
        correction = grid.correction_for(target) if prior else None
        outcome, q, servo = reach(
            kin, grid, target, q, calibration, config, rng, noise, backlash, correction
        )
        cell = grid.nearest_cell(target[:3, 3])
        if prior and outcome.success and cell is not None:
            grid.remember_correction(cell, servo.correction)
        outcomes.append(outcome)
    return outcomes


def parse_range(text: str) -> list[int]:
    if ":" in text:
        low, high = text.split(":", 1)
        return list(range(int(low), int(high)))
    return [int(part) for part in text.split(",")]


def summary(outcomes: list[Outcome]) -> str:
    iterations = np.array([o.iterations for o in outcomes])
    ok = np.array([o.success for o in outcomes])
    true_mm = np.array([o.true_m for o in outcomes if np.isfinite(o.true_m)]) * 1e3
    return (
        f"{ok.mean() * 100:6.1f} % {int(ok.sum()):4d}/{len(ok):<4d} iterations median "
        f"{np.median(iterations):3.1f} mean {iterations.mean():4.2f} max {iterations.max():2d}  "
        f"true mm mean {true_mm.mean():5.2f} max {true_mm.max():6.2f}"
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seeds", default="0:10", help="calibration seeds, a:b or a,b,c")
    parser.add_argument("--levels", default="1:7")
    parser.add_argument("--targets", type=int, default=50)
    parser.add_argument("--update", choices=["model", "broyden", "constant"], default="model",
                        help="the servo's update; default: the arm actor's (model)")
    parser.add_argument("--prior", action="store_true", help="start from learned corrections")
    parser.add_argument("--noise-mm", type=float, default=0.5)
    parser.add_argument("--noise-mrad", type=float, default=1.5)
    parser.add_argument("--backlash", type=float, default=0.0, help="dead band, rad")
    parser.add_argument("--max-iterations", type=int, default=15)
    args = parser.parse_args(argv)
    scenario_path = bundled_scenarios_dir() / "arm_calibration.toml"
    scenario = load_scenario(scenario_path)
    task = next(t for t in scenario.tasks if t.kind == "arm_experiment")
    servo = scenario.arm.servo
    config = ServoConfig(
        tol_m=servo.tol_m,
        tol_rad=servo.tol_rad,
        max_iterations=args.max_iterations,
        update="broyden" if args.update == "model" else args.update,
    )
    if args.update == "model":
        config = replace(config, update="model")  # type: ignore[arg-type]
    kin = ArmKinematics(bundled_scenarios_dir() / "robots" / "ursus.urdf")
    began = time.perf_counter()
    with tempfile.TemporaryDirectory():
        grid = build_grid(kin, ArmGridConfig(lower=scenario.arm.grid.lower,
                                             upper=scenario.arm.grid.upper,
                                             resolution=scenario.arm.grid.resolution))
    print(f"grid built in {time.perf_counter() - began:.1f} s; servo update {args.update}, "
          f"prior {'learned corrections' if args.prior else 'none'}, noise "
          f"{args.noise_mm:g} mm / {args.noise_mrad:g} mrad, backlash {args.backlash:g} rad",
          flush=True)
    noise = (args.noise_mm * 1e-3, args.noise_mrad * 1e-3)
    levels, seeds = parse_range(args.levels), parse_range(args.seeds)
    per_level: dict[int, list[Outcome]] = {level: [] for level in levels}
    worst: dict[int, float] = {level: 1.0 for level in levels}
    for level in levels:
        for seed in seeds:
            targets = sample_targets(
                args.targets, task.box_lower, task.box_upper, task.orientation, task.tilt_rad,
                seed,
            )
            outcomes = run_draw(
                kin, grid, targets, level, seed, config, noise, args.backlash, args.prior
            )
            per_level[level] += outcomes
            worst[level] = min(worst[level], float(np.mean([o.success for o in outcomes])))
            print(f"level {level} seed {seed:2d}: {summary(outcomes)}", flush=True)
    print("all seeds:")
    for level in levels:
        print(f"level {level}: {summary(per_level[level])}  worst seed "
              f"{worst[level] * 100:5.1f} %")
    print(f"wall {time.perf_counter() - began:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())

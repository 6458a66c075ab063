"""Arm benchmark: the grid G_A (build, coverage, path queries) against planning without it, and
the calibration errors the visual servo has to cancel.

1. Build the default grid (``ArmGridConfig()``): build time, coverage, graph size.
2. ``--reaches`` random reaches chained one after the other (each starts where the last one
   ended, the first from the arm hanging down). Targets are uniform in the grid's box with the
   grasp orientation tilted by up to 0.3 rad, kept only if some collision-free IK solution
   exists, so both planners face the same solvable problems:
   - grid: :meth:`ArmGrid.plan` (entry motion, Dijkstra, final IK step);
   - no grid: IK from the current configuration (plus random restarts), then the straight
     joint-space motion checked for collision; when it is blocked, RRT-Connect in joint space.
3. Open-loop error per calibration level 1..6 (paper 3.2): the nominal IK solution of each
   target run through the perturbed arm (:meth:`ArmKinematics.perturbed_fk`), and the closed
   loop: :class:`VisualServo` with the perturbed arm as the plant (perfect camera), IK from
   the previous configuration at every iteration; the same reach repeated from the learned
   correction; and the servo's base-frame variant.

Run:  python benchmarks/bench_arm.py [--reaches 100] [--seed 0] [--resolution 0.05]
Timings are of this machine; nothing is judged here.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace

import numpy as np

from robocog.arm.grid import ArmGrid, ArmGridConfig, ArmPlanningError, build_grid
from robocog.geometry import Array, Mat4, make_transform, rot_axis
from robocog.arm.kinematics import (
    ArmKinematics,
    encoder_offsets,
    origin_displacements,
    pose_error,
)
from robocog.scenario import bundled_scenarios_dir
from robocog.arm.servo import ServoConfig, ServoStep, VisualServo

TILT_RAD = 0.3  # targets: grasp orientation tilted by up to this much


def sample_targets(
    kin: ArmKinematics, config: ArmGridConfig, count: int, rng: np.random.Generator
) -> list[Mat4]:
    rotation = config.grasp_rotation()
    targets: list[Mat4] = []
    while len(targets) < count:
        position = rng.uniform(config.lower, config.upper)
        tilt = rot_axis(rng.normal(size=3), rng.uniform(0.0, TILT_RAD))
        target = make_transform(rotation @ tilt, position)
        if kin.ik(target, random_restarts=10, collision_free=True).success:
            targets.append(target)
    return targets


def rrt_connect_joint(
    kin: ArmKinematics,
    start: Array,
    goal: Array,
    rng: np.random.Generator,
    step: float = 0.3,
    max_iterations: int = 2000,
) -> list[Array] | None:
    """Plain RRT-Connect in joint space; motions checked with ``kin.motion_free``."""
    trees = [[start.copy()], [goal.copy()]]
    parents: list[list[int]] = [[-1], [-1]]

    def extend(tree: int, toward: Array) -> int | None:
        nodes = np.array(trees[tree])
        nearest = int(np.argmin(np.linalg.norm(nodes - toward, axis=1)))
        delta = toward - nodes[nearest]
        distance = float(np.linalg.norm(delta))
        new = toward if distance <= step else nodes[nearest] + delta * (step / distance)
        if kin.in_collision(new) or not kin.motion_free(nodes[nearest], new, 0.1):
            return None
        trees[tree].append(new)
        parents[tree].append(nearest)
        return len(trees[tree]) - 1

    def branch(tree: int, node: int) -> list[Array]:
        out = []
        while node != -1:
            out.append(trees[tree][node])
            node = parents[tree][node]
        return out

    grow = 0
    for _ in range(max_iterations):
        sample = kin.random_configuration(rng)
        added = extend(grow, sample)
        if added is not None:
            other = 1 - grow
            reached = None
            while True:  # connect: run the other tree toward the new node
                node = extend(other, trees[grow][added])
                if node is None:
                    break
                if np.linalg.norm(trees[other][node] - trees[grow][added]) < 1e-9:
                    reached = node
                    break
            if reached is not None:
                a = branch(grow, added)[::-1]
                b = branch(other, reached)
                path = a + b[1:]
                return path if grow == 0 else path[::-1]
        grow = 1 - grow
    return None


def percentiles(values: list[float]) -> str:
    if not values:
        return "   -        -   "
    array = np.asarray(values) * 1e3
    return f"{np.percentile(array, 50):7.2f} {np.percentile(array, 99):8.2f}"


def bench_grid(kin: ArmKinematics, config: ArmGridConfig) -> ArmGrid:
    grid = build_grid(kin, config)
    stats = grid.stats()
    print(
        f"grid {grid.shape[0]}x{grid.shape[1]}x{grid.shape[2]} at {config.resolution:.3f} m "
        f"over x {config.lower[0]:.2f}..{config.upper[0]:.2f}, y {config.lower[1]:.2f}.."
        f"{config.upper[1]:.2f}, z {config.lower[2]:.2f}..{config.upper[2]:.2f} m"
    )
    print(
        f"  build {stats['build_time_s']:.2f} s, coverage {stats['coverage'] * 100:.1f} % "
        f"({stats['covered_cells']}/{stats['cells']} cells), {stats['configurations']} "
        f"configurations, {stats['edges']} edges, {stats['components']} components"
    )
    return grid


def bench_reaches(kin: ArmKinematics, grid: ArmGrid, targets: list[Mat4], seed: int) -> None:
    rng = np.random.default_rng(seed)
    grid_times: list[float] = []
    grid_ok = 0
    plain_times: list[float] = []
    plain_straight = 0
    rrt_times: list[float] = []
    rrt_ok = 0
    q = kin.home.copy()
    for target in targets:
        began = time.perf_counter()
        try:
            path = grid.plan(q, target)
            grid_ok += 1
        except ArmPlanningError:
            path = None
        grid_times.append(time.perf_counter() - began)

        began = time.perf_counter()
        result = kin.ik(target, q_init=q, random_restarts=10, collision_free=True, rng=rng)
        straight = result.success and kin.motion_free(q, result.q, 0.1)
        plain_times.append(time.perf_counter() - began)
        plain_straight += straight
        if result.success and not straight:
            began = time.perf_counter()
            found = rrt_connect_joint(kin, q, result.q, rng)
            rrt_times.append(time.perf_counter() - began)
            rrt_ok += found is not None
        if path is not None:
            q = path.configs[-1]
    n = len(targets)
    print(f"{n} chained reaches (targets with a collision-free IK solution)")
    print(f"  {'planner':34s} {'success':>8s} {'p50_ms':>7s} {'p99_ms':>8s}")
    print(
        f"  {'grid: entry + Dijkstra + final IK':34s} {grid_ok / n * 100:7.0f}% "
        f"{percentiles(grid_times)}"
    )
    print(
        f"  {'no grid: IK + straight motion':34s} {plain_straight / n * 100:7.0f}% "
        f"{percentiles(plain_times)}"
    )
    blocked = len(rrt_times)
    print(
        f"  {'  + RRT-Connect when blocked':34s} {(plain_straight + rrt_ok) / n * 100:7.0f}% "
        f"{percentiles(rrt_times)}   (RRT on the {blocked} blocked reaches only)"
    )


def run_servo(
    kin: ArmKinematics,
    target: Mat4,
    q: Array,
    offsets: Array,
    displacements: Array,
    config: ServoConfig,
    correction: Mat4 | None = None,
) -> tuple[ServoStep, VisualServo]:
    """One closed-loop reach with the perturbed arm as the plant and a perfect camera."""
    servo = VisualServo(config)
    k = servo.start(target, correction)
    while True:
        q = kin.ik(k, q_init=q, random_restarts=2).q
        seen = kin.perturbed_fk(q, offsets, displacements)
        step = servo.update(seen, commanded=kin.fk(q))
        if step.done or step.next_k is None:
            return step, servo
        k = step.next_k


def bench_levels(kin: ArmKinematics, targets: list[Mat4], seed: int) -> None:
    solutions = [kin.ik(t, random_restarts=10, collision_free=True) for t in targets]
    print(
        "calibration error per level: open loop (nominal IK through the perturbed arm) and "
        "closed loop (visual servo, perfect camera, 5 mm / 0.1 rad, at most 15 iterations); "
        "'again' repeats the reach starting from the learned correction"
    )
    print(
        f"  {'level':>5s} {'open_mm':>8s} {'max_mm':>7s} {'open_rad':>8s} | {'tool_ok':>7s} "
        f"{'iter':>5s} {'final_mm':>8s} {'final_rad':>9s} | {'again':>5s} | "
        f"{'base_ok':>7s} {'iter':>5s}"
    )
    tool, base = ServoConfig(), ServoConfig(error_frame="base")
    for level in range(1, 7):
        open_loop, closed, again, other = [], [], [], []
        for trial, (target, solution) in enumerate(zip(targets, solutions, strict=True)):
            rng = np.random.default_rng([seed, level, trial])
            offsets, displacements = encoder_offsets(level, rng), origin_displacements(level, rng)
            reached = kin.perturbed_fk(solution.q, offsets, displacements)
            open_loop.append(pose_error(reached, target))
            step, servo = run_servo(kin, target, solution.q, offsets, displacements, tool)
            closed.append((step.success, step.iteration, step.trans_err, step.rot_err))
            if step.success:
                repeat, _ = run_servo(
                    kin, target, solution.q, offsets, displacements, tool, servo.correction
                )
                again.append(repeat.iteration)
            step, _ = run_servo(kin, target, solution.q, offsets, displacements, base)
            other.append((step.success, step.iteration))
        errors, loop, loop_base = np.array(open_loop), np.array(closed, float), np.array(other)
        print(
            f"  {level:5d} {errors[:, 0].mean() * 1e3:8.1f} {errors[:, 0].max() * 1e3:7.1f} "
            f"{errors[:, 1].mean():8.3f} | {loop[:, 0].mean() * 100:6.0f}% "
            f"{loop[:, 1].mean():5.2f} {loop[:, 2].mean() * 1e3:8.2f} {loop[:, 3].mean():9.4f} | "
            f"{np.mean(again):5.2f} | {loop_base[:, 0].mean() * 100:6.0f}% "
            f"{loop_base[:, 1].mean():5.2f}"
        )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--reaches", type=int, default=100)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--resolution", type=float, default=ArmGridConfig().resolution)
    args = parser.parse_args()
    kin = ArmKinematics(bundled_scenarios_dir() / "robots" / "ursus.urdf")
    config = replace(ArmGridConfig(), resolution=args.resolution)
    grid = bench_grid(kin, config)
    targets = sample_targets(kin, config, args.reaches, np.random.default_rng(args.seed))
    bench_reaches(kin, grid, targets, args.seed)
    bench_levels(kin, targets, args.seed)


if __name__ == "__main__":
    main()

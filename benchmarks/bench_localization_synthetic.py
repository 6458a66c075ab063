"""Synthetic localization benchmark: CGR (refinement on) against plain MCL (refinement off).

A robot drives a closed loop through a three-room apartment whose map has ~90 segments
(walls with doorways, furniture). As in the simulator, every map segment stands in the
world as a box WALL_THICKNESS_M thick centred on it, so the filters are given its faces
(``wall_faces``, ~360 segments); one extra row shows CGR given the bare centre lines. The world also holds two boxes and three walking people
that are not in the map. Scans (541 rays over 270 deg, 0.01 m range noise) come from the
exact ray cast of the world; odometry is the true increment with scale, slip and a yaw
bias. Every filter sees the same drive (same seed) and differs only in the particle count
and in whether particles are refined. Run:

    python benchmarks/bench_localization_synthetic.py [--seed N] [--particles 10 30 100]
"""

from __future__ import annotations

import argparse
import time
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from robocog.localization.cgr import CGRConfig, CGRFilter, wall_faces
from robocog.geometry import Array, Segments, box_segments, compose2, relative2, wrap_angle
from robocog.localization.raycast import raycast, raycast_circles

BASE_T_LASER = np.array([0.22, 0.0, 0.0])
SCAN_ANGLES = np.linspace(-0.75 * np.pi, 0.75 * np.pi, 541)
MAX_RANGE_M = 10.0
RANGE_NOISE_M = 0.01
DT_S = 0.1
SPEED_M_S = 0.5
TURN_RATE_MAX = 1.0
WALL_THICKNESS_M = 0.1
START_ERROR = np.array([0.25, -0.2, 0.1])  # initial belief minus truth
START_STD = np.array([0.3, 0.3, 0.15])  # the initial covariance the filter is told
SETTLE_S = 2.0  # "tracking" errors are counted after this


def apartment_map() -> Segments:
    """Centre lines of a 10 x 7 m flat: three rooms (A left, B bottom right, C top right),
    doors between all three, furniture as rectangles; as a scenario's [map] gives them."""
    walls = [
        [0.0, 0.0, 10.0, 0.0],
        [10.0, 0.0, 10.0, 7.0],
        [10.0, 7.0, 0.0, 7.0],
        [0.0, 7.0, 0.0, 0.0],
        [4.0, 0.0, 4.0, 1.5],  # A|B door at y in [1.5, 2.5]
        [4.0, 2.5, 4.0, 5.0],  # A|C door at y in [5.0, 6.0]
        [4.0, 6.0, 4.0, 7.0],
        [4.0, 4.0, 8.0, 4.0],  # B|C door at x in [8.0, 9.0]
        [9.0, 4.0, 10.0, 4.0],
    ]
    furniture = [  # centre, size, yaw
        ((2.4, 3.4), (0.9, 0.9), 0.0),  # table in A
        ((0.35, 3.0), (0.5, 1.6), 0.0),  # shelf along A's west wall
        ((3.2, 6.6), (1.2, 0.5), 0.0),  # sideboard in A
        ((0.8, 6.2), (0.8, 0.8), 0.4),  # armchair
        ((3.5, 0.35), (0.8, 0.5), 0.0),  # cabinet
        ((6.0, 0.35), (2.0, 0.5), 0.0),  # kitchen counter in B
        ((9.6, 1.0), (0.6, 1.2), 0.0),  # fridge
        ((6.5, 3.0), (1.0, 0.6), 0.2),  # island
        ((4.6, 3.6), (0.6, 0.5), 0.0),  # bin
        ((6.0, 6.5), (2.0, 0.8), 0.0),  # bed in C
        ((9.5, 6.0), (0.6, 1.4), 0.0),  # wardrobe
        ((7.3, 4.4), (0.5, 0.4), 0.0),  # night stand
        ((1.8, 0.3), (0.8, 0.4), 0.0),  # low cupboard
        ((5.2, 5.1), (0.4, 0.4), 0.0),  # plant stand
        ((8.0, 2.8), (0.4, 0.4), 0.0),  # stool
        ((0.4, 1.2), (0.3, 0.3), 0.0),  # lamp
        ((9.5, 3.5), (0.5, 0.5), 0.0),  # crate
        ((4.5, 6.6), (0.5, 0.5), 0.0),  # desk drawer
        ((2.8, 4.9), (0.3, 0.3), 0.0),  # plant
        ((7.0, 1.6), (0.3, 0.3), 0.0),  # chair
    ]
    boxes = [box_segments(np.array(c), np.array(s), y) for c, s, y in furniture]
    return np.vstack([np.array(walls, dtype=float), *boxes])


UNMODELED_BOXES = [((5.0, 2.9), (0.5, 0.4), 0.3), ((8.0, 6.6), (0.6, 0.4), 0.0)]
# People walk their segments back and forth, starting this far along them; the phases are
# set so that they pass 0.75-0.85 m from the robot (occluding much of the scan) without
# walking into it, since the robot here only follows its route.
PEOPLE_PATHS = [((0.7, 4.0), (3.3, 4.4)), ((5.6, 0.9), (5.6, 3.7)), ((4.6, 4.6), (6.7, 4.6))]
PEOPLE_START_M = [0.4, 0.4, 0.0]
PEOPLE_RADIUS_M = 0.25
PEOPLE_SPEED_M_S = 0.6
ROUTE = np.array(
    [
        [1.5, 1.2],
        [3.0, 2.0],
        [4.0, 2.0],
        [5.5, 2.1],
        [8.5, 2.1],
        [8.5, 4.0],
        [8.5, 5.3],
        [6.2, 5.5],
        [4.0, 5.5],
        [2.6, 5.7],
        [1.4, 4.6],
        [1.2, 2.6],
        [1.5, 1.2],
    ]
)


@dataclass(frozen=True)
class Drive:
    """What the filters see (odometry increments, scans) and the truth they are scored on."""

    truth: Array  # (T + 1, 3) true base poses
    odometry: Array  # (T, 3) measured increments in the base frame
    scans: Array  # (T, 541) ranges, metres, inf for no return
    unmodeled: Array  # (T,) fraction of each scan's rays that hit a person or unmapped box


def people_at(time_s: float) -> Array:
    """(N, 2) centres of the people at ``time_s``, metres, world frame."""
    centers = []
    for (start, end), offset in zip(PEOPLE_PATHS, PEOPLE_START_M, strict=True):
        a, b = np.array(start), np.array(end)
        length = float(np.linalg.norm(b - a))
        phase = (offset + PEOPLE_SPEED_M_S * time_s) % (2.0 * length)
        along = phase if phase <= length else 2.0 * length - phase
        centers.append(a + (b - a) * along / length)
    return np.array(centers)


def simulate_drive(rng: np.random.Generator, odometry_noise: float = 1.0) -> Drive:
    """Drive the route once with a heading controller; record odometry and scans."""
    world = np.vstack(
        [
            wall_faces(apartment_map(), WALL_THICKNESS_M),
            *(box_segments(np.array(c), np.array(s), y) for c, s, y in UNMODELED_BOXES),
        ]
    )
    pose = np.array([ROUTE[0, 0], ROUTE[0, 1], 0.5])
    segments = wall_faces(apartment_map(), WALL_THICKNESS_M)
    truth, odometry, scans, unmodeled = [pose], [], [], []
    target, time_s = 1, 0.0
    while target < len(ROUTE):
        to_goal = ROUTE[target] - pose[:2]
        if np.linalg.norm(to_goal) < 0.15:
            target += 1
            continue
        heading_error = float(wrap_angle(np.arctan2(to_goal[1], to_goal[0]) - pose[2]))
        turn = float(np.clip(2.0 * heading_error, -TURN_RATE_MAX, TURN_RATE_MAX))
        speed = SPEED_M_S * max(0.0, np.cos(heading_error)) ** 2
        true_delta = np.array([speed * DT_S, 0.0, turn * DT_S])
        pose = compose2(pose, true_delta)
        time_s += DT_S
        odometry.append(noisy_odometry(true_delta, rng, odometry_noise))
        truth.append(pose)
        scan = simulate_scan(pose, world, people_at(time_s), rng)
        scans.append(scan)
        unmodeled.append(unmodeled_fraction(pose, segments, scan))
    return Drive(np.array(truth), np.array(odometry), np.array(scans), np.array(unmodeled))


def noisy_odometry(true_delta: Array, rng: np.random.Generator, factor: float = 1.0) -> Array:
    """Wheel odometry: 3 % scale noise, lateral slip, yaw noise and a 0.02 rad/m yaw bias,
    all multiplied by ``factor``."""
    travelled = float(np.hypot(true_delta[0], true_delta[1]))
    turned = abs(float(true_delta[2]))
    yaw_noise = rng.normal(0.0, 0.03 * turned + 0.01 * travelled)
    return np.array(
        [
            true_delta[0] * (1.0 + factor * rng.normal(0.0, 0.03)),
            true_delta[1] + factor * rng.normal(0.0, 0.01 * travelled),
            true_delta[2] + factor * (0.02 * travelled + yaw_noise),
        ]
    )


def simulate_scan(pose: Array, world: Segments, people: Array, rng: np.random.Generator) -> Array:
    """541 ranges from the laser at ``pose``: walls, furniture, unmodeled boxes, people."""
    laser = compose2(pose, BASE_T_LASER)
    angles = laser[2] + SCAN_ANGLES
    ranges = np.minimum(
        raycast(laser[:2], angles, world, MAX_RANGE_M),
        raycast_circles(laser[:2], angles, people, PEOPLE_RADIUS_M, MAX_RANGE_M),
    )
    ranges = ranges + rng.normal(0.0, RANGE_NOISE_M, ranges.shape)
    ranges[ranges > MAX_RANGE_M] = np.inf
    return ranges


def unmodeled_fraction(pose: Array, segments: Segments, scan: Array) -> float:
    """Fraction of rays returning more than 0.1 m short of what the map predicts."""
    laser = compose2(pose, BASE_T_LASER)
    expected = raycast(laser[:2], laser[2] + SCAN_ANGLES, segments, MAX_RANGE_M)
    return float(np.mean(scan < expected - 0.1))


# The best plain MCL found by a grid over sigma_m {0.03, 0.05, 0.1}, effective_rays
# {4, 12, 30, 91} and motion noise x{0.5, 1, 2} at 100 particles on seed 7 (by tracking
# error); shown as "MCL*" so CGR is compared with MCL at its best, not only at CGR's tuning.
TUNED_MCL = {
    "sigma_m": 0.03,
    "effective_rays": 91.0,
    "rot_per_rad": 0.05,
    "rot_per_m": 0.025,
    "trans_per_m": 0.05,
    "trans_per_rad": 0.025,
}


@dataclass(frozen=True)
class Score:
    mean_error_m: float
    max_error_m: float
    tracking_mean_m: float  # after SETTLE_S, once the initial error is worked off
    tracking_max_m: float
    mean_yaw_error_rad: float
    update_ms_p50: float
    update_ms_p99: float


def run_filter(drive: Drive, config: CGRConfig, seed: int, segments: Segments) -> Score:
    """Run one filter on ``segments`` over the drive; score the estimate after every update."""
    cgr = CGRFilter(segments, BASE_T_LASER, config, np.random.default_rng(seed))
    cgr.reset(drive.truth[0] + START_ERROR, np.diag(START_STD) ** 2)
    errors, yaw_errors, times = [], [], []
    for step, (delta, scan) in enumerate(zip(drive.odometry, drive.scans, strict=True)):
        started = time.perf_counter()
        cgr.predict(delta)
        result = cgr.update(scan, SCAN_ANGLES)
        times.append(time.perf_counter() - started)
        error = relative2(drive.truth[step + 1], result.mean)
        errors.append(float(np.hypot(error[0], error[1])))
        yaw_errors.append(abs(float(error[2])))
    tracking = np.array(errors[round(SETTLE_S / DT_S) :])
    return Score(
        float(np.mean(errors)),
        float(np.max(errors)),
        float(tracking.mean()),
        float(tracking.max()),
        float(np.mean(yaw_errors)),
        1e3 * float(np.percentile(times, 50)),
        1e3 * float(np.percentile(times, 99)),
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seed", type=int, default=7)
    parser.add_argument("--particles", type=int, nargs="+", default=[10, 30, 100])
    parser.add_argument(
        "--odometry-noise", type=float, default=1.0, help="multiply the odometry error model"
    )
    args = parser.parse_args()
    drive = simulate_drive(np.random.default_rng(args.seed), args.odometry_noise)
    travelled = float(np.sum(np.hypot(np.diff(drive.truth[:, 0]), np.diff(drive.truth[:, 1]))))
    print(
        f"map {apartment_map().shape[0]} centre lines, "
        f"{wall_faces(apartment_map(), WALL_THICKNESS_M).shape[0]} wall faces, drive {travelled:.1f} m, "
        f"{len(drive.odometry)} updates, seed {args.seed}, "
        f"odometry noise x{args.odometry_noise:g}; rays on unmodeled obstacles: "
        f"mean {100 * drive.unmodeled.mean():.0f} %, max {100 * drive.unmodeled.max():.0f} %"
    )
    print(
        f"start error {np.hypot(*START_ERROR[:2]):.2f} m, {START_ERROR[2]:.2f} rad; "
        f"tracking = after {SETTLE_S:.0f} s; CGR and MCL use CGRConfig() defaults, "
        f"MCL* overrides {TUNED_MCL}"
    )
    header = ("particles", "mode", "mean_m", "max_m", "trk_mean", "trk_max", "yaw_rad")
    print("  ".join(f"{h:>9}" for h in header) + f"  {'ms_p50':>7}  {'ms_p99':>7}")
    faces = wall_faces(apartment_map(), WALL_THICKNESS_M)
    runs: list[tuple[int, str, dict[str, Any], Segments]]
    runs = [(p, "CGR", {"refine": True}, faces) for p in args.particles]
    runs += [(p, "MCL", {"refine": False}, faces) for p in args.particles]
    largest, middle = max(args.particles), sorted(args.particles)[len(args.particles) // 2]
    runs += [(largest, "MCL*", {"refine": False, **TUNED_MCL}, faces)]
    runs += [(middle, "CGR|lines", {"refine": True}, apartment_map())]
    for particles, mode, overrides, segments in sorted(runs, key=lambda run: run[0]):
        config = replace(CGRConfig(), particles=particles, **overrides)
        score = run_filter(drive, config, args.seed, segments)
        values = (
            score.mean_error_m,
            score.max_error_m,
            score.tracking_mean_m,
            score.tracking_max_m,
            score.mean_yaw_error_rad,
        )
        print(
            f"{particles:>9}  {mode:>9}  "
            + "  ".join(f"{v:9.4f}" for v in values)
            + f"  {score.update_ms_p50:7.2f}  {score.update_ms_p99:7.2f}"
        )
    print(
        "MCL* = plain MCL at its best on this drive; CGR|lines = CGR given the centre lines "
        f"instead of the {WALL_THICKNESS_M} m thick walls' faces"
    )


if __name__ == "__main__":
    main()

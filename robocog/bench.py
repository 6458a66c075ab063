"""Benchmarks that print numbers: ``python -m robocog bench WHAT``.

WHAT is runtime (the real-time factor and per-actor step times of smoke, person_crossing
and apartment_tour at ``--speed max``, or of ``--scenario``; ``--seconds`` caps each run's
sim time), transform, planning, localization, http, http-attacks, soak (``--hours H``:
a tour of H simulated hours with the roadmap, query times, memory and speed printed per half
hour) or scale.

They measure on this machine and judge nothing; timing targets are checked by reading
these numbers, never by timed unit tests (shared machines are noisy). They change nothing
the user owns: every run learns into a temporary data directory (``$XDG_DATA_HOME`` points
there too, for child processes) unless ``--data-dir`` names one.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import os
import sys
import tempfile
import time
import timeit
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from robocog.scenario import bundled_scenarios_dir

DATA_DIR: Path | None = None  # where this benchmark's runs keep roadmaps; set by main()


def bench_transform() -> None:
    from blackboard import Blackboard
    from robocog.innermodel import build_innermodel, load_robot_frames
    from robocog.scenario import load_scenario, resolve_asset

    path = bundled_scenarios_dir() / "smoke.toml"
    scenario = load_scenario(path)
    bb = Blackboard()
    build_innermodel(bb, scenario.knowledge(), load_robot_frames(resolve_asset(path, scenario.robot.urdf)))
    points = np.random.default_rng(0).uniform(-5, 5, size=(1000, 3))
    for target, source in (("world", "laser_link"), ("world", "camera_optical_frame")):
        bb.transform(target, source, points)
        number = 2000
        seconds = timeit.timeit(
            lambda t=target, s=source: bb.transform(t, s, points), number=number
        )
        print(f"transform({target!r}, {source!r}) of 1000 points: {seconds / number * 1e6:7.1f} µs")


RUNTIME_SCENARIOS = ("smoke", "person_crossing", "apartment_tour")
"""What ``bench runtime`` runs without ``--scenario``: a room, people, the whole apartment."""
REALTIME_CHECK_S = 10.0  # sim seconds of the --speed realtime pacing check


def load_average() -> str:
    """The 1, 5 and 15 minute load averages, as /proc/loadavg gives them ("n/a" elsewhere)."""
    try:
        return " / ".join(Path("/proc/loadavg").read_text().split()[:3])
    except OSError:
        return "n/a"


def runtime_table(report: dict[str, Any]) -> list[str]:
    """Per-actor lines of a report: ticks, rate, step p50 / p99 / mean and share of the wall."""
    wall = max(float(report["wall_time_s"]), 1e-9)
    lines = [f"  {'actor':12s} {'ticks':>7s} {'rate_hz':>8s} {'p50_ms':>8s} {'p99_ms':>8s} "
             f"{'mean_ms':>8s} {'wall_%':>7s} {'overruns':>8s}"]
    for name, stats in report["actors"].items():
        mean = float(stats.get("step_ms_mean", 0.0))
        share = 100.0 * stats["ticks"] * mean / 1e3 / wall
        lines.append(f"  {name:12s} {stats['ticks']:7d} {stats['rate_hz']:8.2f} "
                     f"{stats['step_ms_p50']:8.3f} {stats['step_ms_p99']:8.3f} {mean:8.3f} "
                     f"{share:7.1f} {stats['overruns']:8d}")
    return lines


def bench_runtime(scenario_path: Path | None, seconds: float | None) -> None:
    """Real-time factor and per-actor step times at ``--speed max``, scenario by scenario.

    Runs ``scenario_path``, or every one of RUNTIME_SCENARIOS, with all its actors, each for
    its own duration or at most ``seconds`` of sim time; the wall time includes building the
    world and the roadmap (a fresh data directory). Prints the load average before and after
    each run, and the process's CPU time (less sensitive to other jobs than the wall time).
    Then one REALTIME_CHECK_S pacing check at ``--speed realtime`` on the first scenario.
    """
    from robocog.app import RunOptions, run_loaded, run_scenario
    from robocog.scenario import DriveCommand, DriveTask, ExpectSpec, load_scenario

    paths = [scenario_path] if scenario_path else [
        bundled_scenarios_dir() / f"{name}.toml" for name in RUNTIME_SCENARIOS
    ]
    summary: list[str] = []
    for path in paths:
        scenario = load_scenario(path)
        before, cpu = load_average(), time.process_time()
        output = asyncio.run(
            run_scenario(path, RunOptions(speed=None, data_dir=DATA_DIR, duration_s=seconds))
        )
        cpu = time.process_time() - cpu
        report = output.report
        laser = scenario.robot.laser
        beams = round(laser.fov_deg / laser.resolution_deg) + 1
        print(f"scenario {report['scenario']}: --speed max, physics {scenario.sim.physics_hz:g} Hz"
              f", driver {scenario.sim.driver_hz:g} Hz, laser {laser.rate_hz:g} Hz x {beams} "
              f"beams, {len(report['actors'])} actors, success {report['success']}")
        print(f"  sim time {report['sim_time_s']:.1f} s, wall time {report['wall_time_s']:.2f} s "
              f"(CPU {cpu:.2f} s), real-time factor {report['real_time_factor']:.1f}; "
              f"load average {before} before, {load_average()} after")
        setup = sum(float(stats.get("setup_ms", 0.0)) for stats in report["actors"].values()) / 1e3
        loop = max(float(report["wall_time_s"]) - setup, 1e-9)
        print(f"  the actors' set-up (world, roadmap, grids, imports) {setup:.2f} s of the wall "
              f"time; the loop alone {report['sim_time_s'] / loop:.1f} times real time")
        stepping = report.get("sim", {})
        if stepping:
            print(f"  physics: {100.0 * stepping['glided_share']:.1f} % of the sim time in "
                  f"{stepping['glides']} glides, {stepping['physics_steps']} bullet steps")
        for line in runtime_table(report):
            print(line)
        summary.append(f"  {report['scenario']:18s} real-time factor "
                       f"{report['real_time_factor']:6.1f} ({report['sim_time_s']:.1f} s sim in "
                       f"{report['wall_time_s']:.1f} s wall)")
    if len(summary) > 1:
        print("summary (--speed max):")
        for line in summary:
            print(line)
    path = paths[0]
    scenario = load_scenario(path)
    duration = REALTIME_CHECK_S
    hold = DriveTask(kind="drive", commands=[DriveCommand(vx=0.0, duration_s=duration)])
    scenario = scenario.model_copy(
        update={"tasks": [hold], "duration_s": duration + 5.0, "expect": ExpectSpec()}
    )
    output = asyncio.run(run_loaded(scenario, path, RunOptions(speed=1.0, data_dir=DATA_DIR)))
    report = output.report
    drift = (report["wall_time_s"] - report["sim_time_s"]) / max(report["sim_time_s"], 1e-9)
    print(f"scenario {report['scenario']}: --speed realtime for up to {duration:g} s")
    print(f"  sim time {report['sim_time_s']:.2f} s, wall time {report['wall_time_s']:.2f} s, "
          f"wall lags sim by {drift * 100:+.2f} %")


def bench_planning(scenario_path: Path | None) -> None:
    """Roadmap against RRT on the apartment map, then a blocked door run for the replan."""
    import tempfile

    from robocog.app import RunOptions, run_scenario
    from actors.planner import planning_collision
    from robocog.planning_bench import run_planning_benchmark
    from robocog.scenario import load_scenario

    path = scenario_path or bundled_scenarios_dir() / "apartment_tour.toml"
    scenario = load_scenario(path)
    collision = planning_collision(scenario)
    print(f"map of {scenario.name} ({path.name}): {len(collision.segments)} segments, bounds "
          f"{collision.bounds.tolist()} m, robot clearance {collision.clearance:.3f} m")
    result = run_planning_benchmark(collision, nodes=2000, pairs=100, seed=0)
    print(f"roadmap build: {result.nodes} nodes, {result.edges} edges, "
          f"{result.components_built} components, {result.build_s * 1e3:.0f} ms")
    print(f"reference shortest paths (dense grid + line-of-sight pruning): "
          f"{result.reference_s:.1f} s")
    print(f"100 random start/goal pairs; roadmap reused after {result.warmup_rrt_joins} RRT joins "
          f"in 10 warm-up queries ({result.query_used_rrt} timed queries used RRT; "
          f"{result.components_after} components after)")
    print(f"deferred RRT refinements run between queries (untimed): {result.refinements} "
          f"({result.refinements_inserted} inserted a shorter way), {result.refine_s * 1e3:.0f} ms")
    print(f"all-pairs distance table of the roadmap: {result.table_s * 1e3:.0f} ms when idle "
          f"before the queries, {result.prepare_s * 1e3:.0f} ms of rebuilds between them")
    for peer in result.peers:
        print(f"{peer.name}: roadmap of {peer.roadmap_nodes} milestones built in "
              f"{peer.build_s:.1f} s (reused by every PRM query)" if peer.roadmap_nodes
              else f"{peer.name}: a fresh search per pair")
    if not result.peers:
        print("OMPL columns: the optional 'ompl' package (extra 'peers') is not importable")
    for row in result.table():
        print("  " + row)
    print(result.verdict())
    print(f"load average: {open('/proc/loadavg').read().split()[:3]}")

    with tempfile.TemporaryDirectory(prefix="robocog-bench-") as folder:
        blocked = bundled_scenarios_dir() / "blocked_door.toml"
        report = asyncio.run(run_scenario(blocked, RunOptions(data_dir=Path(folder)))).report
    planner, band = report["planner"], report["actors"]["band"]
    print(f"scenario {report['scenario']}: success {report['success']}, "
          f"{planner['replans']} replans after {report['events'].get('path_blocked', 0)} "
          f"path_blocked; replan latency {planner['replan_latency_s_max']} s sim "
          f"({planner['replan_wall_ms_max']} ms wall, incl. RRT detour and save)")
    print(f"  band actor at {band['rate_hz']:.1f} Hz: step p50 {band['step_ms_p50']:.2f} ms, "
          f"p99 {band['step_ms_p99']:.2f} ms (target p99 <= 20 ms)")


LOCALIZATION_START_ERROR = np.array([0.25, -0.2, 0.1])  # initial belief minus truth, m and rad
LOCALIZATION_START_STD = np.array([0.3, 0.3, 0.15])  # the spread the filters are seeded with
LOCALIZATION_SETTLE_S = 2.0  # "tracking" errors are counted after this


def record_drive(
    scenario_path: Path, seconds: float, with_report: bool = False
) -> Any:
    """Run the scenario headless for ``seconds`` of sim time (the whole agent drives its
    route) and record, at every laser scan, the ranges, the odometry and the true pose.

    Returns arrays: ``ranges`` (T, K) m, ``angles`` (K,) rad, ``odometry`` (T, 3) and
    ``truth`` (T, 3) (x, y, yaw), ``base_T_laser`` (3,), ``faces`` (M, 4) the map's wall
    faces, ``stamps`` (T,) s. The recorder reads ground truth: a benchmark may, an actor may not.
    With ``with_report``, returns ``(arrays, report)``: the run's report too.
    """
    from robocog.app import RunOptions, run_scenario
    from actors.runtime import READ_TRUTH, Actor, ActorContext
    from robocog.geometry import matrix_to_pose2

    rows: list[tuple[float, np.ndarray, np.ndarray, np.ndarray]] = []
    meta: dict[str, np.ndarray] = {}

    class Recorder(Actor):
        name = "bench_recorder"
        priority = 5  # right after the driver: scan, odometry and truth of the same instant
        reads = ("truth/pose", "laser/scan", "odom/pose", "attr/map/*", "node/*", "tf/*")

        def __init__(self, rate_hz: float) -> None:
            self.rate_hz = rate_hz
            self._version = 0

        def step(self, ctx: ActorContext) -> None:
            bb = ctx.bb
            version = bb.key_version("laser/scan")
            if version == self._version:
                return
            self._version = version
            scan = bb.get("laser/scan")
            if not meta:
                meta["angles"] = np.array(scan.angles)
                meta["base_T_laser"] = matrix_to_pose2(bb.transform("base_link", "laser_link"))
                meta["faces"] = np.asarray(bb.get("attr/map/faces"), dtype=float)
            rows.append(
                (scan.stamp, np.array(scan.ranges), np.array(bb.get("odom/pose")),
                 np.array(bb.get("truth/pose")))
            )

    from robocog.scenario import load_scenario

    driver_hz = load_scenario(scenario_path).sim.driver_hz
    options = RunOptions(
        duration_s=seconds,
        extra_actors=[Recorder(driver_hz)],
        grants={Recorder.name: {READ_TRUTH}},  # it records the truth for the replay
        data_dir=DATA_DIR,
    )
    output = asyncio.run(run_scenario(scenario_path, options))
    drive = {
        **meta,
        "stamps": np.array([row[0] for row in rows]),
        "ranges": np.vstack([row[1] for row in rows]),
        "odometry": np.vstack([row[2] for row in rows]),
        "truth": np.vstack([row[3] for row in rows]),
    }
    return (drive, output.report) if with_report else drive


def replay_localization(
    drive: dict[str, np.ndarray], particles: int, refine: bool, seed: int
) -> dict[str, float]:
    """Run one CGR filter (refinement on) or plain MCL (off) over a recorded drive.

    Same observation and motion model either way (the localizer's defaults); only the
    particle count and the refinement differ. Errors in metres and radians against the
    recorded truth after every update; CPU time of predict + update in milliseconds.
    """
    from dataclasses import replace

    from robocog.localization.cgr import CGRConfig, CGRFilter
    from robocog.geometry import relative2
    from robocog.scenario import LocalizationSpec

    spec = LocalizationSpec()
    config = replace(
        CGRConfig(),
        particles=particles,
        refine=refine,
        ray_stride=spec.ray_stride,
        refine_iterations=spec.refine_iterations,
    )
    cgr = CGRFilter(drive["faces"], drive["base_T_laser"], config, np.random.default_rng(seed))
    truth, odometry, angles = drive["truth"], drive["odometry"], drive["angles"]
    cgr.reset(truth[0] + LOCALIZATION_START_ERROR, np.diag(LOCALIZATION_START_STD**2))
    errors, yaw_errors, cpu_ms = [], [], []
    for index in range(1, len(truth)):
        started = time.process_time()
        cgr.predict(relative2(odometry[index - 1], odometry[index]))
        result = cgr.update(drive["ranges"][index], angles)
        cpu_ms.append(1e3 * (time.process_time() - started))
        error = relative2(truth[index], result.mean)
        errors.append(float(np.hypot(error[0], error[1])))
        yaw_errors.append(abs(float(error[2])))
    settled = drive["stamps"][1:] - drive["stamps"][0] >= LOCALIZATION_SETTLE_S
    tracking = np.asarray(errors)[settled]
    return {
        "mean_m": float(np.mean(errors)),
        "max_m": float(np.max(errors)),
        "tracking_mean_m": float(tracking.mean()),
        "tracking_max_m": float(tracking.max()),
        "mean_yaw_rad": float(np.mean(yaw_errors)),
        "cpu_ms_p50": float(np.percentile(cpu_ms, 50)),
        "cpu_ms_p99": float(np.percentile(cpu_ms, 99)),
    }


def bench_localization(
    scenario_path: Path | None, seconds: float | None, particle_counts: tuple[int, ...]
) -> None:
    """CGR (refinement on) against plain MCL (off) on one recorded drive, side by side."""
    from robocog.localization.raycast import raycast

    path = scenario_path or bundled_scenarios_dir() / "apartment_tour.toml"
    duration = seconds or 120.0
    drive = record_drive(path, duration)
    truth = drive["truth"]
    travelled = float(np.sum(np.hypot(*np.diff(truth[:, :2], axis=0).T)))
    unmodeled = []
    lx, ly, lyaw = drive["base_T_laser"]
    for pose, ranges in zip(truth[::5], drive["ranges"][::5], strict=True):
        c, s = np.cos(pose[2]), np.sin(pose[2])
        origin = pose[:2] + np.array([c * lx - s * ly, s * lx + c * ly])
        expected = raycast(origin, pose[2] + lyaw + drive["angles"], drive["faces"], 10.0)
        unmodeled.append(float(np.mean(ranges < expected - 0.1)))
    print(f"recorded drive: {path.name}, {duration:g} s of sim time with the whole agent, "
          f"{len(truth)} scans of {drive['ranges'].shape[1]} rays, {travelled:.1f} m; rays on "
          f"people and unmodeled boxes: mean {100 * np.mean(unmodeled):.0f} %, "
          f"max {100 * np.max(unmodeled):.0f} %")
    print(f"filters start {np.hypot(*LOCALIZATION_START_ERROR[:2]):.2f} m and "
          f"{LOCALIZATION_START_ERROR[2]:.2f} rad off, seeded with std "
          f"{LOCALIZATION_START_STD.tolist()}; tracking = after {LOCALIZATION_SETTLE_S:g} s; "
          f"CGR = refinement on, MCL = off, same model otherwise")
    header = ("particles", "mode", "mean_m", "max_m", "trk_mean_m", "trk_max_m", "yaw_rad",
              "cpu_ms_p50", "cpu_ms_p99")
    print("  ".join(f"{h:>10}" for h in header))
    scores: dict[tuple[int, bool], dict[str, float]] = {}
    for particles in particle_counts:
        for refine in (True, False):
            score = replay_localization(drive, particles, refine, seed=0)
            scores[(particles, refine)] = score
            print(f"{particles:>10}  {'CGR' if refine else 'MCL':>10}  " + "  ".join(
                f"{score[k]:10.4f}" for k in ("mean_m", "max_m", "tracking_mean_m",
                                               "tracking_max_m", "mean_yaw_rad",
                                               "cpu_ms_p50", "cpu_ms_p99")))
    few, many = min(particle_counts, key=lambda n: abs(n - 30)), max(particle_counts)
    cgr, mcl = scores[(few, True)], scores[(many, False)]
    verdict = "at least as accurate as" if cgr["tracking_mean_m"] <= mcl["tracking_mean_m"] else (
        "LESS accurate than")
    print(f"CGR with {few} particles is {verdict} plain MCL with {many}: tracking mean "
          f"{cgr['tracking_mean_m']:.4f} m vs {mcl['tracking_mean_m']:.4f} m, max "
          f"{cgr['tracking_max_m']:.4f} vs {mcl['tracking_max_m']:.4f} m, "
          f"at {cgr['cpu_ms_p50']:.2f} vs {mcl['cpu_ms_p50']:.2f} ms CPU per update (p50)")


def bench_http(seconds: float | None) -> int:
    """50 WebSocket clients and 200 status requests/s against a running scenario."""
    import runpy

    script = Path(__file__).resolve().parent.parent / "benchmarks" / "bench_http.py"
    result: int = runpy.run_path(str(script))["main"](["--seconds", str(seconds or 60.0)])
    return result


def bench_http_attacks(seconds: float | None) -> int:
    """Trickled bodies, a slowloris and idle sockets against a run at real time."""
    import runpy

    script = Path(__file__).resolve().parent.parent / "benchmarks" / "bench_http_attacks.py"
    result: int = runpy.run_path(str(script))["main"](["--seconds", str(seconds or 10.0)])
    return result


@contextlib.contextmanager
def data_directory(given: Path | None) -> Iterator[Path]:
    """``given``, or a temporary folder (also as ``$XDG_DATA_HOME``) removed afterwards."""
    if given is not None:
        yield given
        return
    saved = os.environ.get("XDG_DATA_HOME")
    with tempfile.TemporaryDirectory(prefix="robocog-bench-") as folder:
        os.environ["XDG_DATA_HOME"] = folder
        try:
            yield Path(folder) / "robocog"
        finally:
            if saved is None:
                os.environ.pop("XDG_DATA_HOME", None)
            else:
                os.environ["XDG_DATA_HOME"] = saved


def main(args: argparse.Namespace) -> int:
    global DATA_DIR
    with data_directory(getattr(args, "data_dir", None)) as folder:
        DATA_DIR = folder
        print(f"bench: data directory {folder}"
              + ("" if getattr(args, "data_dir", None) else " (temporary)"), file=sys.stderr)
        try:
            return _main(args)
        finally:
            DATA_DIR = None


def _main(args: argparse.Namespace) -> int:
    if args.what == "transform":
        bench_transform()
    elif args.what == "runtime":
        bench_runtime(args.scenario, args.seconds)
    elif args.what == "planning":
        bench_planning(args.scenario)
    elif args.what == "http":
        return bench_http(args.seconds)
    elif args.what == "http-attacks":
        return bench_http_attacks(args.seconds)
    elif args.what == "soak":
        from robocog.soak_bench import run_soak

        path = args.scenario or bundled_scenarios_dir() / "apartment_tour.toml"
        run_soak(path, args.hours, out=lambda line: print(line, flush=True),
                 trace_memory=args.tracemalloc)
    elif args.what == "scale":
        from robocog.scale_bench import bench_scale

        bench_scale(args.seconds)
    elif args.what == "localization":
        bench_localization(args.scenario, args.seconds, (10, 30, 100))
    return 0

"""Benchmarks that print numbers: ``python -m robocog bench runtime|transform``.

They measure on this machine and judge nothing; timing targets are checked by reading
these numbers, never by timed unit tests (shared machines are noisy).
"""

from __future__ import annotations

import argparse
import asyncio
import timeit
from pathlib import Path

import numpy as np

from robocog.scenario import bundled_scenarios_dir


def bench_transform() -> None:
    from blackboard import Blackboard
    from robocog.innermodel import build_innermodel, load_robot_frames
    from robocog.scenario import load_scenario, resolve_asset

    path = bundled_scenarios_dir() / "smoke.toml"
    scenario = load_scenario(path)
    bb = Blackboard()
    build_innermodel(bb, scenario, load_robot_frames(resolve_asset(path, scenario.robot.urdf)))
    points = np.random.default_rng(0).uniform(-5, 5, size=(1000, 3))
    for target, source in (("world", "laser_link"), ("world", "camera_optical_frame")):
        bb.transform(target, source, points)
        number = 2000
        seconds = timeit.timeit(
            lambda t=target, s=source: bb.transform(t, s, points), number=number
        )
        print(f"transform({target!r}, {source!r}) of 1000 points: {seconds / number * 1e6:7.1f} µs")


def bench_runtime(scenario_path: Path | None, seconds: float | None) -> None:
    from actors.app import RunOptions, run_loaded, run_scenario
    from robocog.scenario import DriveCommand, DriveTask, ExpectSpec, load_scenario

    path = scenario_path or bundled_scenarios_dir() / "smoke.toml"
    output = asyncio.run(run_scenario(path, RunOptions(speed=None)))
    report = output.report
    scenario = load_scenario(path)
    laser = scenario.robot.laser
    beams = round(laser.fov_deg / laser.resolution_deg) + 1
    print(f"scenario {report['scenario']}: --speed max, physics {scenario.sim.physics_hz:g} Hz, "
          f"laser {laser.rate_hz:g} Hz x {beams} beams, {len(report['actors'])} actors")
    print(f"  sim time {report['sim_time_s']:.1f} s, wall time {report['wall_time_s']:.2f} s, "
          f"real-time factor {report['real_time_factor']:.1f}")
    print(f"  {'actor':12s} {'ticks':>7s} {'rate_hz':>8s} {'p50_ms':>8s} {'p99_ms':>8s} {'overruns':>8s}")
    for name, stats in report["actors"].items():
        print(f"  {name:12s} {stats['ticks']:7d} {stats['rate_hz']:8.2f} {stats['step_ms_p50']:8.3f}"
              f" {stats['step_ms_p99']:8.3f} {stats['overruns']:8d}")
    duration = seconds or 60.0
    hold = DriveTask(kind="drive", commands=[DriveCommand(vx=0.0, duration_s=duration)])
    scenario = scenario.model_copy(
        update={"tasks": [hold], "duration_s": duration + 5.0, "expect": ExpectSpec()}
    )
    output = asyncio.run(run_loaded(scenario, path, RunOptions(speed=1.0)))
    report = output.report
    drift = (report["wall_time_s"] - report["sim_time_s"]) / max(report["sim_time_s"], 1e-9)
    print(f"scenario {report['scenario']}: --speed realtime for up to {duration:g} s")
    print(f"  sim time {report['sim_time_s']:.2f} s, wall time {report['wall_time_s']:.2f} s, "
          f"wall lags sim by {drift * 100:+.2f} %")


def main(args: argparse.Namespace) -> int:
    if args.what == "transform":
        bench_transform()
    elif args.what == "runtime":
        bench_runtime(args.scenario, args.seconds)
    return 0

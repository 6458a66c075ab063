"""Assemble one run: blackboard, InnerModel, actors, runtime; run it; build the report.

This is what ``python -m robocog run`` calls. It is also the entry point tests use to run
a whole scenario headless (:func:`run_scenario`), so the CLI and the tests share one path.
"""

from __future__ import annotations

import contextlib
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import structlog

from actors.apriltag_loc import AprilLocActor
from actors.arm_tasks import arm_actors, arm_report, with_trials
from actors.bring_eval import bring_recorder, bring_report
from actors.controller import ControllerActor
from actors.evaluator import EvaluatorActor
from actors.localizer import LocalizerActor
from actors.navigation import navigation_actors, navigation_report
from actors.runtime import READ_TRUTH, Actor, Runtime, SimClock
from sim.driver import SimActor
from actors.task import TaskActor
from blackboard import Blackboard
from robocog.innermodel import build_innermodel, load_robot_frames
from robocog.report import build_report, write_json_atomic
from robocog.navigation.roadmap_store import default_data_dir
from robocog.scenario import Scenario, load_scenario, resolve_asset

log = structlog.get_logger("robocog.app")


@dataclass
class RunOptions:
    speed: float | None = None  # None = as fast as possible; 1.0 = real time
    seed: int | None = None  # overrides the scenario's seed
    report_path: Path | None = None
    trace_path: Path | None = None
    gui: bool = False
    duration_s: float | None = None  # overrides the scenario's limit
    progress: Callable[[Runtime], None] | None = None
    extra_actors: list[Actor] = field(default_factory=list)
    http: tuple[str, int] | None = None  # serve the status/control endpoint here
    token: str | None = None  # bearer token for control requests
    data_dir: Path | None = None  # where roadmaps live; None: the user's data directory
    trials: int | None = None  # arm_experiment: trials per level (--trials), for short runs
    grants: dict[str, set[str]] = field(default_factory=dict)  # capabilities of extra actors


@dataclass
class RunHandle:
    """What the web server sees of a live run."""

    scenario: Scenario
    blackboard: Blackboard
    runtime: Runtime
    evaluation: bool = True  # a simulation with ground truth: the page may show it


@dataclass
class RunOutput:
    report: dict[str, Any]
    blackboard: Blackboard
    runtime: Runtime


async def run_scenario(path: str | Path, options: RunOptions | None = None) -> RunOutput:
    """Load, run and report one scenario; raises ScenarioError for a bad file."""
    options = options or RunOptions()
    scenario = load_scenario(path)
    return await run_loaded(scenario, Path(path), options)


async def run_loaded(scenario: Scenario, path: Path, options: RunOptions) -> RunOutput:
    seed = scenario.seed if options.seed is None else options.seed
    if seed != scenario.seed:
        scenario = scenario.model_copy(update={"seed": seed})
    if options.trials is not None:
        scenario = with_trials(scenario, options.trials)
    knowledge, world = scenario.split()
    bb = Blackboard()
    frames = load_robot_frames(resolve_asset(path, scenario.robot.urdf))
    build_innermodel(bb, knowledge, frames)
    async with contextlib.AsyncExitStack() as stack:
        trace: IO[str] | None = None
        if options.trace_path is not None:
            trace = stack.enter_context(open(options.trace_path, "w", encoding="utf-8"))
        # the simulator is given the whole scenario; the evaluator the world it judges by
        sim = SimActor(scenario, path, frames, gui=options.gui)
        stack.callback(sim.close)
        evaluator = EvaluatorActor(knowledge, world, trace)
        # every algorithm actor is built from the knowledge only
        task = TaskActor(knowledge, str(frames.urdf_path))
        localizer = LocalizerActor(knowledge)
        actors: list[Actor] = [
            sim,
            localizer,
            ControllerActor(knowledge),
            task,
            evaluator,
            *options.extra_actors,
        ]
        apriltag: AprilLocActor | None = None
        if knowledge.tags and knowledge.apriltag_loc.enabled:
            apriltag = AprilLocActor(knowledge, align_hz=[localizer.rate_hz])
            actors.append(apriltag)
        planner, band = navigation_actors(
            knowledge, options.data_dir, serve_goals=options.http is not None
        )
        actors.extend(actor for actor in (planner, band) if actor is not None)
        arm = arm_actors(
            knowledge,
            frames.urdf_path,
            options.data_dir or default_data_dir(),
            serve=options.http is not None,
        )
        actors.extend(arm.actors)
        bring = bring_recorder(knowledge, world)  # evaluator side: world set-up, judgement
        if bring is not None:
            actors.append(bring)
        evaluation = [evaluator, *([arm.recorder] if arm.recorder is not None else []),
                      *([bring] if bring is not None else [])]
        runtime = Runtime(
            bb,
            actors,
            SimClock(scenario.sim.physics_hz, options.speed),
            seed=seed,
            progress=options.progress,
            grants={**{a.name: {READ_TRUTH} for a in evaluation}, **options.grants},
        )
        if options.http is not None:
            from web.server import serve

            handle = RunHandle(scenario, bb, runtime)
            await stack.enter_async_context(serve(handle, *options.http, token=options.token))
        log.info("run_started", scenario=scenario.name, seed=seed, speed=options.speed or "max")
        result = await runtime.run(options.duration_s or scenario.duration_s)
    arm_block, arm_checks = arm_report(arm, options.report_path, log)
    bring_block, bring_checks = bring_report(bring)
    report = build_report(
        scenario,
        seed,
        evaluator.metrics,
        run_success=result.success,
        reason=result.reason,
        sim_time_s=result.sim_time_s,
        wall_time_s=result.wall_time_s,
        actors=result.stats,
        tasks=bb.get("task/outcomes", []),
        extra={
            "localizer": localizer.report(),
            **({"apriltag": apriltag.report()} if apriltag is not None else {}),
            **navigation_report(planner, band),
            **arm_block,
            **bring_block,
        },
        extra_checks=arm_checks + bring_checks,
    )
    log.info(
        "run_finished",
        success=report["success"],
        reason=report["reason"],
        sim_time_s=report["sim_time_s"],
        wall_time_s=report["wall_time_s"],
    )
    if options.report_path is not None:
        write_json_atomic(options.report_path, report)
    return RunOutput(report, bb, runtime)


class ProgressLine:
    """Prints one status line about once per wall second: sim time, RTF, task, distance."""

    def __init__(self, stream: IO[str] = sys.stderr):
        self.stream = stream
        self.tty = stream.isatty()
        self._last = (time.perf_counter(), 0.0)  # (wall, sim) of the previous line
        self._printed = False

    def __call__(self, runtime: Runtime) -> None:
        wall, sim = time.perf_counter(), runtime.now
        rtf = (sim - self._last[1]) / max(wall - self._last[0], 1e-9)
        self._last = (wall, sim)
        self._printed = True
        status = runtime.bb.get("task/status", None) or {}
        summary = runtime.bb.get("eval/summary", None) or {}
        task = (
            f"{status.get('kind', '-')} {status.get('index', 0) + 1}/{status.get('count', 0)}"
            f" {status.get('progress', '')}"
        )
        line = (
            f"t={sim:8.1f}s  rtf={rtf:6.1f}  task={task.strip():28s}"
            f"  dist={summary.get('distance_m', 0.0):6.1f}m"
            f"  coll={summary.get('collisions', 0)}"
        )
        if self.tty:
            self.stream.write("\r" + line)
        else:
            self.stream.write(line + "\n")
        self.stream.flush()

    def finish(self) -> None:
        if self.tty and self._printed:
            self.stream.write("\n")
            self.stream.flush()

"""Assemble one run: blackboard, InnerModel, actors, runtime; run it; build the report.

This is what ``python -m robocog run`` calls. It is also the entry point tests use to run
a whole scenario headless (:func:`run_scenario`), so the CLI and the tests share one path.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import signal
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
from actors.tracker import TrackerActor
from blackboard import Blackboard
from robocog.honesty import HonestyProbe, redacted
from robocog.innermodel import build_innermodel, load_robot_frames
from robocog.report import (
    build_report,
    navigation_checks,
    save_failures_outcome,
    write_json_atomic,
)
from robocog.navigation.roadmap_store import default_data_dir
from robocog.scenario import (
    Knowledge,
    Scenario,
    ScenarioError,
    World,
    bundled_scenarios_dir,
    load_scenario,
    resolve_asset,
)

log = structlog.get_logger("robocog.app")


@dataclass
class RunOptions:
    speed: float | None = None  # None = as fast as possible; 1.0 = real time
    seed: int | None = None  # overrides the scenario's seed
    report_path: Path | None = None
    trace_path: Path | None = None
    gui: bool = False
    duration_s: float | None = None  # overrides the scenario's limit
    progress: Callable[[Runtime], None] | None = None  # called about once a wall second
    sim_hook: Callable[[Runtime], None] | None = None  # called after every sim instant
    extra_actors: list[Actor] = field(default_factory=list)
    http: tuple[str, int] | None = None  # serve the status/control endpoint here
    token: str | None = None  # bearer token for control requests
    data_dir: Path | None = None  # where roadmaps live; None: the user's data directory
    trials: int | None = None  # arm_experiment: trials per level (--trials), for short runs
    grants: dict[str, set[str]] = field(default_factory=dict)  # capabilities of extra actors
    record: Path | None = None  # write the Foxglove channels to this MCAP file
    foxglove: tuple[str, int] | None = None  # serve the Foxglove channels live here
    foxglove_public: bool = False  # allow a non-loopback --foxglove address
    stdout: IO[str] | None = None  # where the page/token line goes (default sys.stdout)
    honesty: HonestyProbe | None = None  # record algorithm outputs; poison=True: a lying world
    ray_threads: int | None = None  # a scan's ray threads; None: two on two cores (same hits)


def run_info(scenario: Scenario, path: Path, data_dir: Path, evaluation: bool = True) -> Any:
    """What the web server may know of the run (``web.port.RunInfo``): a simulation with
    ground truth (``evaluation``) may show the people's radii; nothing else of the world."""
    from web.port import RunInfo

    planner = getattr(scenario, "planner", None)
    return RunInfo(
        name=scenario.name,
        seed=scenario.seed,
        duration_s=scenario.duration_s,
        evaluation=evaluation,
        robot_radius_m=float(scenario.robot.radius),
        map_segments=scenario.map.array(),
        # a ROS map's lines are the wall faces themselves: no half wall to add
        wall_thickness_m=0.0 if scenario.map.occupancy is not None
        else float(scenario.map.wall_thickness),
        planner_margin_m=float(getattr(planner, "margin_m", 0.0)),
        people_radius_m=tuple(p.radius for p in scenario.world.people) if evaluation else (),
        tables=tuple(
            {"name": t.name, "center": list(t.center), "size": list(t.size), "yaw": t.yaw,
             "height": t.height}
            for t in scenario.map.tables
        ),
        data_dir=data_dir,
        asset_dirs=(Path(path).resolve().parent, bundled_scenarios_dir()),
    )


@dataclass
class RunOutput:
    report: dict[str, Any]
    blackboard: Blackboard
    runtime: Runtime
    signal: int | None = None  # SIGINT / SIGTERM that ended the run early, if one did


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
        # the simulator is given the whole scenario; the evaluator the world it judges by
        sim = SimActor(scenario, path, frames, gui=options.gui,
                       ray_threads=options.ray_threads)
        stack.callback(sim.close)
        evaluator = EvaluatorActor(knowledge, world)
        bring = bring_recorder(knowledge, world)  # evaluator side: world set-up, judgement
        judged = scenario  # for the report's bounds, after the run
        if options.honesty is not None and options.honesty.poison:
            # the honesty test's second run: from here on the world is a lie (robocog.honesty)
            scenario = redacted(scenario)
            world = scenario.truth()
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
        actors.append(TrackerActor(knowledge))  # people for the controller, band and page
        recorder = _recorder(knowledge, world, frames, options, stack)
        if recorder is not None:
            actors.append(recorder)
        arm = arm_actors(
            knowledge,
            frames.urdf_path,
            options.data_dir or default_data_dir(),
            serve=options.http is not None,
        )
        actors.extend(arm.actors)
        if bring is not None:
            actors.append(bring)
        evaluation = [evaluator, *([arm.recorder] if arm.recorder is not None else []),
                      *([recorder] if recorder is not None else []),
                      *([bring] if bring is not None else [])]
        if options.honesty is not None:
            options.honesty.attach(bb, {sim.name, *(a.name for a in evaluation)})
        bridge = None
        if options.http is not None:
            from web.port import Bridge, WebPort

            # the web server's capability: published snapshots and a bounded control queue,
            # served by the runtime after each instant; the server holds nothing else
            port = WebPort(run_info(scenario, path, options.data_dir or default_data_dir()))
            bridge = Bridge(port, bb, bb.client("web", reads=()))
        hooks: list[Callable[[], None]] = [bridge.step] if bridge is not None else []
        made: list[Runtime] = []
        if options.sim_hook is not None:  # a benchmark's probe, on sim time (not the wall's)
            sim_hook = options.sim_hook
            hooks.append(lambda: sim_hook(made[0]))
        runtime = Runtime(
            bb,
            actors,
            SimClock(scenario.sim.physics_hz, options.speed),
            seed=seed,
            progress=options.progress,
            grants={**{a.name: {READ_TRUTH} for a in evaluation}, **options.grants},
            after_instant=hooks,
        )
        made.append(runtime)
        for index, fault in enumerate(judged.faults):  # the world's, never the redacted one
            if fault.kind == "actor_crash":
                try:
                    runtime.inject_crash(fault.actor, fault.at_s)
                except KeyError as error:
                    raise ScenarioError(f"{path}: faults[{index}].actor: {error.args[0]}") from None
        if options.trace_path is not None:  # opened once the run is known to be sound
            evaluator.trace = stack.enter_context(open(options.trace_path, "w", encoding="utf-8"))
        if bridge is not None and options.http is not None:
            from web.server import serve

            await stack.enter_async_context(
                serve(bridge.port, *options.http, token=options.token,
                      stream=options.stdout or sys.stdout)
            )
            stack.callback(bridge.close)  # before the server stops: refuse control
        log.info("run_started", scenario=scenario.name, seed=seed, speed=options.speed or "max")
        received: list[int] = []
        stack.callback(_catch_signals(runtime, received))
        result = await runtime.run(options.duration_s or scenario.duration_s)
        arm_block, arm_checks = arm_report(arm, options.report_path, log)
        bring_block, bring_checks = bring_report(bring)
        outcomes = bb.get("task/outcomes", [])
        survived = result.success and all(outcome.get("success") for outcome in outcomes)
        fault_block, fault_checks = evaluator.faults.report(survived)
        navigation_block = evaluator.navigation.block(result.sim_time_s)
        report = build_report(
            judged,
            seed,
            evaluator.metrics,
            run_success=result.success,
            reason=result.reason,
            sim_time_s=result.sim_time_s,
            wall_time_s=result.wall_time_s,
            actors=result.stats,
            tasks=bb.get("task/outcomes", []),
            extra={
                "sim": sim.report(),
                "localizer": localizer.report(),
                **({"apriltag": apriltag.report()} if apriltag is not None else {}),
                **navigation_report(planner, band),
                **({"navigation": navigation_block} if navigation_block["goals"] else {}),
                **arm_block,
                **({"faults": fault_block} if fault_block else {}),
                **bring_block,
            },
            extra_checks=arm_checks + fault_checks + bring_checks
            + navigation_checks(judged, navigation_block),
        )
        report = save_failures_outcome(report, _save_failures(scenario, planner, arm.arm))
        log.info(
            "run_finished",
            success=report["success"],
            reason=report["reason"],
            sim_time_s=report["sim_time_s"],
            wall_time_s=report["wall_time_s"],
        )
        if recorder is not None:
            recorder.recorder.report(result.sim_time_s, report)
    if options.report_path is not None:
        write_json_atomic(options.report_path, report)
    return RunOutput(report, bb, runtime, received[0] if received else None)


def _catch_signals(runtime: Runtime, received: list[int]) -> Callable[[], None]:
    """SIGINT / SIGTERM end the run cleanly; returns the function that restores them.

    The first signal asks the runtime to stop after the current instant (``success = false``,
    ``reason = "interrupted"``): actors tear down as at any end, so the planner saves the
    roadmap and the arm its grid, and the report is written. A second signal exits at once
    (files are written atomically, so none is left half-written). Only in the main thread.
    """
    loop = asyncio.get_running_loop()

    def on_signal(signum: int) -> None:
        if received:
            os._exit(128 + signum)
        received.append(signum)
        log.warning("interrupted", signal=signal.Signals(signum).name, sim_time_s=runtime.now)
        runtime.request_stop(False, "interrupted")

    previous: dict[int, Any] = {}
    for signum in (signal.SIGINT, signal.SIGTERM):
        handler = signal.getsignal(signum)
        try:
            loop.add_signal_handler(signum, on_signal, signum)
        except (RuntimeError, ValueError, NotImplementedError):  # not the main thread
            continue
        previous[signum] = handler

    def restore() -> None:
        for signum, handler in previous.items():
            loop.remove_signal_handler(signum)
            signal.signal(signum, handler if handler is not None else signal.SIG_DFL)

    return restore


def _save_failures(scenario: Scenario, planner: Any, arm: Any) -> list[dict[str, Any]]:
    """What the run learned but could not write: ``{what, file, error, optional}``."""
    failures = []
    unsaved = planner.unsaved() if planner is not None else None
    if unsaved is not None:
        failures.append({"what": "roadmap", **unsaved,
                         "optional": scenario.planner.learning_optional})
    if arm is not None and arm.save_failure is not None:
        failures.append({"what": "arm grid", **arm.save_failure,
                         "optional": scenario.arm.learning_optional})
    return failures


def _recorder(
    knowledge: Knowledge, world: World, frames: Any, options: RunOptions,
    stack: contextlib.AsyncExitStack,
) -> Any:
    """The evaluator-side Foxglove recorder when ``--record`` or ``--foxglove`` asks for one."""
    if options.record is None and options.foxglove is None:
        return None
    from actors.recorder import RecorderActor
    from robocog.recording import Recorder

    recorder = Recorder(record=options.record, serve=options.foxglove,
                        public=options.foxglove_public)
    stack.callback(recorder.close)
    if options.foxglove is not None:
        print(f"robocog foxglove: ws://{options.foxglove[0]}:{recorder.port}  "
              "(Foxglove: Open connection -> Foxglove WebSocket)",
              file=options.stdout or sys.stdout, flush=True)
    return RecorderActor(knowledge, world, frames, recorder)


class ProgressLine:
    """Prints one status line about once per wall second: sim time, RTF, task, distance."""

    def __init__(self, stream: IO[str] | None = None, *, json_events: bool = False):
        self.stream = stream or sys.stderr
        self.json_events = json_events  # a structlog ``progress`` event instead of a text line
        self.tty = self.stream.isatty() and not json_events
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
        if self.json_events:
            log.info("progress", sim_time_s=round(sim, 3), rtf=round(rtf, 2), task=task.strip(),
                     distance_m=round(summary.get("distance_m", 0.0), 3),
                     collisions=summary.get("collisions", 0))
            return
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

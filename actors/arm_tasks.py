"""Arm task runners (``reach``, ``arm_experiment``), the experiment's recorder, and the wiring
of the arm actors into a run.

The runners run inside the ``task`` actor and talk to the arm only through events, exactly as
the web page does: they post ``arm_target`` and wait for the ``arm_result`` whose
``target_id`` is that event's id (after ``arm/state`` says ``ready``: the arm loads or builds
its grid in its setup). They also do the experiment's *world set-up*, which a person would do
by hand on a real robot: ``target_marker`` puts the target tag plate where the target is, and
``arm_calibration`` has the simulator inject a level's calibration errors (answered by
``arm_calibrated``). Neither tells the arm anything it could not see for itself.

The recorder is the experiment's evaluator-side half, the only one that reads ground truth:
on each ``arm_measured`` event (posted by the arm as it processes an image, delivered at once)
it reads ``truth/hand`` (rendered with that very image) and ``truth/target`` (where the marker
was put), so every camera measurement has its true error beside it; on each ``arm_trial``
(posted by the experiment runner when a reach ended) it files the trial. :func:`arm_report`
turns the trials into the report's ``arm`` block (``arm.levels``, ``arm.learning``, the grid),
the experiment's checks and one PNG per level.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from actors.arm import ArmActor
from actors.head import HeadActor
from actors.runtime import Actor, ActorContext
from robocog.keys import EVALUATION
from blackboard import Event
from robocog.arm.experiment import (
    TrialRecord,
    event_to_pose,
    experiment_checks,
    learning_statistics,
    level_statistics,
    plot_levels,
    pose_to_event,
    sample_targets,
    true_error,
)
from robocog.geometry import Mat4
from robocog.scenario import (
    ArmExperimentTask,
    Knowledge,
    ReachTask,
    Scenario,
)

Result = tuple[bool, str, dict[str, Any]] | None


def arm_ready(ctx: ActorContext) -> bool:
    state = ctx.bb.get("arm/state", None)
    return bool(state) and bool(state.get("ready"))


class _ArmClient:
    """One arm target at a time: post it, then match the arm's answer by target id."""

    def __init__(self) -> None:
        self.event: Event | None = None
        self._queue: Any = None

    def open(self, ctx: ActorContext) -> None:
        self.close()
        self._queue = ctx.bb.queue(["arm_result", "arm_calibrated"])
        self.event = None

    def close(self) -> None:
        if self._queue is not None:
            self._queue.close()
            self._queue = None

    def post(self, ctx: ActorContext, kind: str, data: dict[str, Any]) -> Event:
        self.event = ctx.bb.post(kind, data)
        return self.event

    def answer(self) -> Event | None:
        """The answer to the current request, if it came (other answers are dropped)."""
        if self._queue is None or self.event is None:
            return None
        found = None
        for event in self._queue.drain():
            if event.data.get("target_id") == self.event.id or event.parent_id == self.event.id:
                found = event
        if found is not None:
            self.event = None
        return found


def _target_event(target: Mat4, **options: Any) -> dict[str, Any]:
    return {**pose_to_event(target), **options}


class ReachRunner:
    """Reach each target of a ``reach`` task in turn; fail on the first one missed."""

    kind = "reach"

    def __init__(self, task: ReachTask):
        self.task = task
        self.targets = [event_to_pose(t.model_dump()) for t in task.targets]
        self.client = _ArmClient()
        self._index = 0
        self._results: list[dict[str, Any]] = []

    def start(self, ctx: ActorContext) -> None:
        self.client.open(ctx)
        self._index = 0
        self._results = []

    def step(self, ctx: ActorContext) -> Result:
        if self.client.event is None:
            if not arm_ready(ctx):
                return None
            self._post(ctx)
            return None
        answer = self.client.answer()
        if answer is None:
            return None
        self._results.append(dict(answer.data))
        ctx.bb.post(
            "arm_trial", {"phase": "reach", "level": -1, "trial": self._index, **answer.data},
            parent=answer,
        )
        if not answer.data.get("success"):
            return self._end(False, f"target {self._index + 1}: {answer.data.get('reason')}")
        self._index += 1
        if self._index >= len(self.targets):
            return self._end(True, f"all {len(self.targets)} targets reached")
        self._post(ctx)
        return None

    def progress(self) -> str:
        return f"target {min(self._index + 1, len(self.targets))}/{len(self.targets)}"

    def _post(self, ctx: ActorContext) -> None:
        target = self.targets[self._index]
        marker = pose_to_event(target) if self.task.marker else {"hide": True}
        ctx.bb.post("target_marker", marker)
        options: dict[str, Any] = {"servo": self.task.servo}
        if self.task.timeout_s is not None:
            options["timeout_s"] = self.task.timeout_s
        event = self.client.post(ctx, "arm_target", _target_event(target, **options))
        ctx.bb.post(
            "arm_trial_started",
            {"phase": "reach", "level": -1, "trial": self._index, "target_id": event.id},
        )

    def _end(self, success: bool, reason: str) -> Result:
        self.client.close()
        for index, row in enumerate(self._results):
            row["trial"] = index
        return success, reason, {"targets": len(self.targets), "results": self._results}


@dataclass(frozen=True)
class _Trial:
    phase: str  # main, learn_first, learn_second
    level: int
    index: int  # into the targets


class ArmExperimentRunner:
    """The paper's six-level experiment (see :class:`robocog.scenario.ArmExperimentTask`)."""

    kind = "arm_experiment"

    def __init__(self, task: ArmExperimentTask, scenario: Knowledge):
        self.task = task
        self.targets = sample_targets(
            max(task.trials, task.learning_targets),
            task.box_lower,
            task.box_upper,
            task.orientation,
            task.tilt_rad,
            scenario.seed,
        )
        plan = [_Trial("main", level, i) for level in task.levels for i in range(task.trials)]
        learning_level = task.learning_level if task.learning_level is not None else task.levels[-1]
        for phase in ("learn_first", "learn_second"):
            plan += [_Trial(phase, learning_level, i) for i in range(task.learning_targets)]
        self.plan = plan
        self.client = _ArmClient()
        self._position = 0
        self._level: int | None = None
        self._forgotten = False
        self._waiting: str | None = None  # "calibration", "reach"
        self._counts = {"trials": 0, "servo_successes": 0}

    def start(self, ctx: ActorContext) -> None:
        self.client.open(ctx)
        self._position = 0
        self._level = None
        self._forgotten = False
        self._waiting = None

    def step(self, ctx: ActorContext) -> Result:
        if self._waiting is None:
            if not arm_ready(ctx):
                return None
            return self._next(ctx)
        answer = self.client.answer()
        if answer is None:
            return None
        if self._waiting == "calibration":
            self._waiting = None
            return self._next(ctx)
        trial = self.plan[self._position]
        data = dict(answer.data)
        self._counts["trials"] += 1
        self._counts["servo_successes"] += bool(data.get("success"))
        ctx.bb.post(
            "arm_trial",
            {"phase": trial.phase, "level": trial.level, "trial": trial.index, **data},
            parent=answer,
        )
        self._position += 1
        self._waiting = None
        return self._next(ctx)

    def progress(self) -> str:
        if self._position >= len(self.plan):
            return "done"
        trial = self.plan[self._position]
        count = self.task.trials if trial.phase == "main" else self.task.learning_targets
        phase = "" if trial.phase == "main" else f" {trial.phase}"
        return f"L{trial.level}{phase} {trial.index + 1}/{count}"

    def _next(self, ctx: ActorContext) -> Result:
        if self._position >= len(self.plan):
            self.client.close()
            ctx.bb.post("target_marker", {"hide": True})
            return True, f"{self._counts['trials']} reaches done", {
                "levels": list(self.task.levels),
                "trials_per_level": self.task.trials,
                "learning_targets": self.task.learning_targets,
                **self._counts,
            }
        trial = self.plan[self._position]
        if trial.level != self._level:
            self._level = trial.level
            self._waiting = "calibration"
            self.client.post(ctx, "arm_calibration", {"level": trial.level})
            return None
        learning = trial.phase != "main"
        if learning and not self._forgotten:
            ctx.bb.post("arm_forget", {})  # the learning phase starts from an empty memory
            self._forgotten = True
        target = self.targets[trial.index]
        ctx.bb.post("target_marker", pose_to_event(target))
        event = self.client.post(
            ctx, "arm_target", _target_event(target, servo=True, learn=learning,
                                             use_correction=learning)
        )
        ctx.bb.post(
            "arm_trial_started",
            {"phase": trial.phase, "level": trial.level, "trial": trial.index,
             "target_id": event.id},
        )
        self._waiting = "reach"
        return None


def make_arm_runner(task: Any, scenario: Knowledge) -> ReachRunner | ArmExperimentRunner | None:
    """The runner for a ``reach`` or ``arm_experiment`` task; None for other kinds."""
    if isinstance(task, ReachTask):
        return ReachRunner(task)
    if isinstance(task, ArmExperimentTask):
        return ArmExperimentRunner(task, scenario)
    return None


def needs_arm(scenario: Knowledge | Scenario) -> bool:
    from robocog.scenario import BringTask

    return any(isinstance(task, (ReachTask, ArmExperimentTask, BringTask)) for task in scenario.tasks)


def with_trials(scenario: Scenario, trials: int) -> Scenario:
    """The scenario with every ``arm_experiment`` task cut to ``trials`` per level (and at most
    that many learning targets), and every ``bring`` task to ``trials`` trials: ``--trials N``
    for short runs."""
    from robocog.scenario import BringTask

    tasks = [
        task.model_copy(
            update={"trials": trials, "learning_targets": min(task.learning_targets, trials)}
        )
        if isinstance(task, ArmExperimentTask)
        else task.model_copy(update={"trials": trials}) if isinstance(task, BringTask)
        else task
        for task in scenario.tasks
    ]
    return scenario.model_copy(update={"tasks": tasks})


# --- the recorder (evaluator side) ----------------------------------------------------------


@dataclass
class _Pending:
    phase: str
    level: int
    trial: int
    measurements: list[dict[str, float]] = field(default_factory=list)


class ArmRecorderActor(Actor):
    """Files every arm trial with its true errors (see the module docstring)."""

    name = "arm_recorder"
    stage = EVALUATION
    rate_hz = 1.0
    reads = ("truth/hand", "truth/target")
    writes = ("arm_eval/*",)

    def __init__(self) -> None:
        self.records: list[TrialRecord] = []
        self._pending: dict[str, _Pending] = {}
        self._unsubscribe: Callable[[], None] | None = None
        self._client: Any = None

    def setup(self, ctx: ActorContext) -> None:
        if self._unsubscribe is None:
            self._client = ctx.bb
            self._unsubscribe = ctx.bb.subscribe(
                ("arm_trial_started", "arm_measured", "arm_trial"), self._on_event
            )

    def step(self, ctx: ActorContext) -> None:
        if self.records:
            ctx.bb.set("arm_eval/summary", {"trials": len(self.records)})

    def teardown(self, ctx: ActorContext) -> None:
        if self._unsubscribe is not None:
            self._unsubscribe()
            self._unsubscribe = None

    def _on_event(self, event: Event) -> None:
        data = event.data
        if event.type == "arm_trial_started":
            self._pending[data["target_id"]] = _Pending(data["phase"], data["level"], data["trial"])
            return
        pending = self._pending.get(data.get("target_id", ""))
        if pending is None:
            return
        if event.type == "arm_measured":
            row = {"iteration": data["iteration"], "seen_m": data["seen_m"],
                   "seen_rad": data["seen_rad"], "stamp": data["stamp"],
                   "peek": bool(data.get("peek"))}
            hand = self._client.get("truth/hand", None)
            target = self._client.get("truth/target", None)
            if hand is not None and target is not None:
                row["true_m"], row["true_rad"] = true_error(hand, target)
            pending.measurements.append(row)
            return
        self._pending.pop(data["target_id"], None)
        self.records.append(self._record(pending, data))

    def _record(self, pending: _Pending, data: Any) -> TrialRecord:
        rows = pending.measurements
        last = rows[-1] if rows else {}
        # the open-loop baseline is the first measurement, unless it was taken with the hand
        # turned to the camera (a peek) rather than at the target
        first = rows[0] if rows and not rows[0].get("peek") else {}
        return TrialRecord(
            phase=pending.phase,
            level=pending.level,
            trial=pending.trial,
            reach_id=str(data["target_id"]),
            servo_success=bool(data.get("success")),
            reason="" if data.get("success") else str(data.get("reason", "")),
            iterations=int(data.get("iterations", 0)),
            time_s=float(data.get("time_s", 0.0)),
            seen_m=data.get("seen_m"),
            seen_rad=data.get("seen_rad"),
            true_m=last.get("true_m"),
            true_rad=last.get("true_rad"),
            open_true_m=first.get("true_m"),
            open_true_rad=first.get("true_rad"),
            open_seen_m=data.get("open_seen_m"),
            open_seen_rad=data.get("open_seen_rad"),
            target_markers=int(data.get("target_markers", 0)),
            measurements=rows,
        )


# --- wiring and the report ------------------------------------------------------------------


@dataclass
class ArmActors:
    """The arm's actors in a run (all None when the run does not use the arm)."""

    arm: ArmActor | None = None
    head: HeadActor | None = None
    recorder: ArmRecorderActor | None = None
    experiment: ArmExperimentTask | None = None

    @property
    def actors(self) -> list[Actor]:
        return [a for a in (self.arm, self.head, self.recorder) if a is not None]


def arm_actors(
    scenario: Knowledge, urdf_path: Path, data_dir: Path, *, serve: bool = False
) -> ArmActors:
    """The arm, head and recorder actors, when the run needs them.

    They run when ``arm.enabled`` says so, or (``enabled`` unset) when a task uses the arm or
    the web page may post arm targets (``serve``). data_dir: where the arm grid lives.
    """
    enabled = scenario.arm.enabled
    if enabled is False or (enabled is None and not (needs_arm(scenario) or serve)):
        return ArmActors()
    experiment = next((t for t in scenario.tasks if isinstance(t, ArmExperimentTask)), None)
    # only the web page may ask: load a stored grid, but do not hold the start to build one
    build_missing = enabled is True or needs_arm(scenario)
    return ArmActors(
        ArmActor(scenario, urdf_path, data_dir, build_missing=build_missing),
        HeadActor(urdf_path, scenario.arm.head_rate_hz),
        ArmRecorderActor(),
        experiment,
    )


def arm_report(
    parts: ArmActors, report_path: Path | None, log: Any = None
) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """The report's ``arm`` block and the experiment's checks (both empty without an arm).

    Writes one PNG per level next to ``report_path`` (``<stem>-arm-level<L>.png``) when the
    experiment asks for plots and matplotlib is installed.
    """
    if parts.arm is None:
        return {}, []
    block: dict[str, Any] = parts.arm.report()
    timing = {key: block.pop(key) for key in ("plan_ms_p50", "detect_ms_p50", "grid_load_s")}
    timing["grid_origin"] = block["grid"].pop("origin")
    block["timing"] = timing
    records = parts.recorder.records if parts.recorder is not None else []
    checks: list[dict[str, Any]] = []
    task = parts.experiment
    if task is None:
        block["reaches"] = [r.as_dict() for r in records]
        return {"arm": block}, checks
    levels = [level_statistics(records, lv, task.success_m, task.success_rad) for lv in task.levels]
    learning = learning_statistics(records)
    block["levels"] = levels
    block["learning"] = learning
    block["success_bounds"] = {"translation_m": task.success_m, "rotation_rad": task.success_rad}
    block["trials"] = [r.as_dict() for r in records]
    checks = experiment_checks(
        levels,
        learning if task.learning_targets else None,
        [task.success_rate_for(i) for i in range(len(task.levels))],
        task.max_median_iterations,
        task.max_learning_ratio if task.learning_targets else None,
    )
    if task.plots and report_path is not None:
        stem = report_path.with_suffix("")
        written, why = plot_levels(
            records,
            task.levels,
            lambda level: f"{stem}-arm-level{level}.png",
            task.success_m,
            task.success_rad,
        )
        block["plots"] = [str(p) for p in written]
        if why is not None:
            block["plots_skipped"] = why
            if log is not None:
                log.warning("arm_plots_skipped", reason=why)
    return {"arm": block}, checks


"""The `task` actor: runs the scenario's task list in order and ends the run.

Each task kind has a small runner with ``start`` and ``step``; ``step`` returns None while
the task is running and a :class:`TaskOutcome` when it has ended. The actor writes
``task/status`` (what runs now, for the progress line and the web page) and
``task/outcomes``; when the last task ends it asks the runtime to stop, successful only if
every task succeeded.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any, Protocol

import numpy as np

from actors.arm_tasks import make_arm_runner
from actors.controller import RouteRequest
from actors.navigation import make_navigation_runner
from actors.runtime import Actor, ActorContext
from robocog.keys import MISSION
from robocog.messages import Twist, frozen_array
from robocog.scenario import BringTask, DriveTask, IdleTask, Knowledge, RouteTask


@dataclass(frozen=True)
class TaskOutcome:
    kind: str
    success: bool
    reason: str
    started_s: float
    ended_s: float
    details: dict[str, Any] = field(default_factory=dict)


class TaskRunner(Protocol):
    kind: str

    def start(self, ctx: ActorContext) -> None: ...

    def step(self, ctx: ActorContext) -> tuple[bool, str, dict[str, Any]] | None: ...

    def progress(self) -> str: ...


class IdleRunner:
    """Hold still for a duration: the base is left to goals from HTTP (the live page)."""

    kind = "idle"

    def __init__(self, task: IdleTask):
        self.task = task
        self._end = 0.0

    def start(self, ctx: ActorContext) -> None:
        self._end = ctx.now + self.task.duration_s

    def step(self, ctx: ActorContext) -> tuple[bool, str, dict[str, Any]] | None:
        if ctx.now >= self._end - 1e-9:
            return True, f"idled {self.task.duration_s:g} s", {}
        return None

    def progress(self) -> str:
        return f"until t={self._end:.0f} s"


class DriveRunner:
    """Hold each base velocity command for its duration (open loop, no planning)."""

    kind = "drive"

    def __init__(self, task: DriveTask):
        self.task = task
        self._ends: list[float] = []
        self._index = 0

    def start(self, ctx: ActorContext) -> None:
        elapsed = ctx.now
        self._ends = []
        for command in self.task.commands:
            elapsed += command.duration_s
            self._ends.append(elapsed)
        self._index = 0

    def step(self, ctx: ActorContext) -> tuple[bool, str, dict[str, Any]] | None:
        while self._index < len(self._ends) and ctx.now >= self._ends[self._index] - 1e-9:
            self._index += 1
        if self._index >= len(self._ends):
            ctx.bb.set("task/teleop", None)
            return True, "all drive commands sent", {"commands": len(self._ends)}
        command = self.task.commands[self._index]
        ctx.bb.set("task/teleop", Twist(command.vx, command.vy, command.wz))
        return None

    def progress(self) -> str:
        return f"cmd {min(self._index + 1, len(self._ends))}/{len(self._ends)}"


class RouteRunner:
    """Hand a route to the controller (``task/route``) and wait until it reports arrival.

    The controller follows the route with eq. 1 on the belief; the task succeeds when the
    controller's status says this route's goal is reached, and fails at ``timeout_s``.
    """

    kind = "route"

    def __init__(self, task: RouteTask, route_id: int, max_speed: float, default_timeout_s: float):
        self.task = task
        self.route_id = route_id
        self.max_speed = task.speed or max_speed
        self.timeout_s = task.timeout_s or default_timeout_s
        self._request: RouteRequest | None = None
        self._deadline = 0.0
        self._progress = 0.0

    def start(self, ctx: ActorContext) -> None:
        self._request = RouteRequest(
            id=self.route_id,
            waypoints=frozen_array(np.asarray(self.task.waypoints, dtype=float)),
            max_speed=self.max_speed,
            goal_tolerance=self.task.goal_tolerance_m,
        )
        self._deadline = ctx.now + self.timeout_s
        self._progress = 0.0
        ctx.bb.set("task/route", self._request)

    def step(self, ctx: ActorContext) -> tuple[bool, str, dict[str, Any]] | None:
        assert self._request is not None
        status = ctx.bb.get("controller/status", None) or {}
        mine = status.get("route_id") == self._request.id
        if mine:
            self._progress = float(status.get("progress_m", self._progress))
        details = {"length_m": round(self.task.length_m(), 3), "progress_m": self._progress}
        if mine and status.get("goal_reached"):
            ctx.bb.set("task/route", None)
            return True, "route completed", details
        if ctx.now >= self._deadline - 1e-9:
            ctx.bb.set("task/route", None)
            return False, f"route not completed within {self.timeout_s:g} s", details
        return None

    def progress(self) -> str:
        return f"{self._progress:.1f}/{self.task.length_m():.1f} m"


def make_runner(task: Any, scenario: Knowledge, index: int = 0,
                urdf_path: str | None = None) -> TaskRunner:
    if isinstance(task, BringTask):
        from actors.bring import BringRunner
        from robocog.scenario import resolve_asset

        return BringRunner(task, scenario, urdf_path or resolve_asset(".", scenario.robot.urdf))
    if isinstance(task, DriveTask):
        return DriveRunner(task)
    if isinstance(task, IdleTask):
        return IdleRunner(task)
    if isinstance(task, RouteTask):
        return RouteRunner(task, index + 1, scenario.robot.max_speed, scenario.duration_s)
    navigation = make_navigation_runner(task)  # navigate, tour (actors/navigation.py)
    if navigation is not None:
        return navigation
    arm = make_arm_runner(task, scenario)  # reach, arm_experiment (actors/arm_tasks.py)
    if arm is not None:
        return arm
    raise ValueError(f"no runner for task kind {getattr(task, 'kind', task)!r}")


class TaskActor(Actor):
    name = "task"
    stage = MISSION
    rate_hz = 20.0
    writes = ("task/status", "task/outcomes", "task/teleop", "task/route", "task/look_at",
              "cmd/joints/gripper", "bring/*")
    reads = (
        "controller/status",
        "planner/status",
        "planner/obstacles",
        "people/tracks",
        "belief/pose",
        "arm/state",
        "attr/freespace_base/*",
        "attr/map/*",
        # the bring task: the fingers' and head's joints, the head, the camera, the arm grid
        "joints/state",
        "head/status",
        "camera/image",
        "attr/freespace_arm/*",
        "node/*",
        "tf/*",
    )

    def __init__(self, scenario: Knowledge, urdf_path: str | None = None):
        self.runners = [
            make_runner(task, scenario, index, urdf_path) for index, task in enumerate(scenario.tasks)
        ]
        self.outcomes: list[TaskOutcome] = []
        self._index = -1
        self._started = 0.0

    def setup(self, ctx: ActorContext) -> None:
        if self._index < 0:
            self._begin(ctx, 0)

    def step(self, ctx: ActorContext) -> None:
        if self._index >= len(self.runners):
            return
        runner = self.runners[self._index]
        result = runner.step(ctx)
        if result is None:
            self._write_status(ctx, "running")
            return
        success, reason, details = result
        outcome = TaskOutcome(runner.kind, success, reason, self._started, ctx.now, details)
        self.outcomes.append(outcome)
        ctx.log.info("task_ended", index=self._index, **asdict(outcome))
        ctx.bb.set("task/outcomes", [asdict(o) for o in self.outcomes])
        ctx.bb.post("task_ended", {"index": self._index, **asdict(outcome)})
        if not success:
            self._index = len(self.runners)
            self._write_status(ctx, "failed")
            ctx.request_stop(False, f"task {len(self.outcomes)} ({runner.kind}) failed: {reason}")
            return
        self._begin(ctx, self._index + 1)

    def teardown(self, ctx: ActorContext) -> None:
        ctx.bb.update({"task/teleop": None, "task/route": None})

    def _begin(self, ctx: ActorContext, index: int) -> None:
        self._index = index
        if index >= len(self.runners):
            self._write_status(ctx, "done")
            ctx.request_stop(True, f"all {len(self.runners)} tasks succeeded")
            return
        self._started = ctx.now
        self.runners[index].start(ctx)
        self._write_status(ctx, "running")

    def _write_status(self, ctx: ActorContext, state: str) -> None:
        index = min(self._index, len(self.runners) - 1)
        runner = self.runners[index]
        ctx.bb.set(
            "task/status",
            {
                "index": index,
                "count": len(self.runners),
                "kind": runner.kind,
                "state": state,
                "progress": runner.progress(),
            },
        )

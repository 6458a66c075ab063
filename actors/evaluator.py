"""The `evaluator` actor: the only reader of ground truth; it judges, it never steers.

At its rate it compares the belief and the raw odometry with the true pose (and counts the
time the localizer said ``tracking`` while more than 0.5 m off: ``confident_wrong_s``),
integrates the true distance travelled, and keeps the collision count and the minimum clearance. When
AprilLoc has an estimate of this very instant (``apriltag/estimate``, stamped with its
image's time, which AprilLoc puts on this actor's grid) it also scores AprilLoc against
the truth and the belief against AprilLoc: the paper's evaluation without ground truth.
Goals, their answers and replans (events) and the controller's mode feed the report's
``navigation`` block (:class:`robocog.nav_metrics.NavigationMetrics`), measured on the truth.
The numbers accumulate in :class:`robocog.report.RunMetrics`; ``eval/summary`` carries a
running summary for the web page. With a trace file it writes one JSON line per tick (with the localizer's state and the faults
active at that instant). It also keeps the record of injected faults
(:class:`robocog.fault_report.FaultRecorder`).
"""

from __future__ import annotations

import json
from typing import IO, Any

import numpy as np

from actors.runtime import Actor, ActorContext
from robocog.fault_report import FaultRecorder
from robocog.keys import EVALUATION
from robocog.geometry import compose2
from robocog.messages import Twist
from robocog.nav_metrics import NavigationMetrics
from robocog.report import RunMetrics
from robocog.scenario import Knowledge, World


class EvaluatorActor(Actor):
    name = "evaluator"
    stage = EVALUATION
    reads = (
        "truth/*",
        "belief/pose",
        "belief/status",
        "odom/pose",
        "apriltag/estimate",
        "cmd/base",
        "band/length",
        "controller/state",
    )
    writes = ("eval/summary",)

    def __init__(self, knowledge: Knowledge, world: World, trace: IO[str] | None = None):
        self.rate_hz = knowledge.sim.evaluator_hz
        self.start = np.asarray(world.start, dtype=float)
        self.metrics = RunMetrics()
        self.faults = FaultRecorder(world.faults, world.expect, knowledge.robot.laser.rate_hz)
        self._fault_specs = list(world.faults)
        lines, surface = knowledge.map.obstacles()  # walls, tables and a ROS map's outlines
        self.navigation = NavigationMetrics(
            lines, knowledge.robot.radius + surface, knowledge.robot.max_speed
        )
        self._last_tick: float | None = None
        self.trace = trace
        self._events: Any = None
        self._last_summary = -np.inf
        self._apriltag_version = 0

    def setup(self, ctx: ActorContext) -> None:
        self._events = ctx.bb.queue(None)

    def step(self, ctx: ActorContext) -> None:
        bb = ctx.bb
        truth = bb.get("truth/pose", None)
        if truth is None:
            return
        belief = bb.get("belief/pose", None)
        odom = bb.get("odom/pose", None)
        odom_world = compose2(self.start, odom) if odom is not None else None
        status = bb.get("belief/status", None) or {}
        self.metrics.add(
            truth=np.asarray(truth),
            belief=belief.pose if belief is not None else None,
            odometry=odom_world,
            collisions=int(bb.get("truth/collisions", 0)),
            clearance=bb.get("truth/clearance", None),
            time=ctx.now,
            tracking=status.get("state") == "tracking",
            collisions_at_fault=int(bb.get("truth/collisions_at_fault", 0)),
        )
        self._score_apriltag(ctx, np.asarray(truth), belief)
        events = self._events.drain()
        self.metrics.count_events(event.type for event in events)
        self.faults.observe(
            ctx.now,
            np.asarray(truth, dtype=float),
            None if belief is None else np.asarray(belief.pose, dtype=float),
            status.get("state") == "tracking",
            events,
        )
        truth_xy = np.asarray(truth, dtype=float)[:2]
        dt = 0.0 if self._last_tick is None else ctx.now - self._last_tick
        self._last_tick = ctx.now
        self.navigation.tick(truth_xy, dt, bb.get("controller/state", None))
        for event in events:
            self.navigation.on_event(event.type, event.id, event.data, ctx.now, truth_xy)
        if ctx.now - self._last_summary >= 0.5:
            self._last_summary = ctx.now
            bb.set("eval/summary", self.metrics.summary())
        if self.trace is not None:
            self._write_trace(ctx, truth, belief, events)

    def _score_apriltag(self, ctx: ActorContext, truth: np.ndarray, belief: Any) -> None:
        version = ctx.bb.key_version("apriltag/estimate")
        if version == self._apriltag_version:
            return
        self._apriltag_version = version
        estimate = ctx.bb.get("apriltag/estimate")
        if abs(estimate.stamp - ctx.now) > 1e-9:
            self.metrics.apriltag_unaligned += 1
            return
        same_instant = belief is not None and abs(belief.stamp - ctx.now) <= 1e-9
        self.metrics.add_apriltag(
            truth, np.asarray(estimate.pose), np.asarray(belief.pose) if same_instant else None
        )

    def teardown(self, ctx: ActorContext) -> None:
        if self._events is not None:
            # Events of the last instants (after this actor's last step) count too.
            self.metrics.count_events(event.type for event in self._events.drain())
            self._events.close()

    def _write_trace(self, ctx: ActorContext, truth: Any, belief: Any, events: list[Any]) -> None:
        assert self.trace is not None
        command = ctx.bb.get("cmd/base", Twist())
        line = {
            "t": round(ctx.now, 6),
            "truth": [float(v) for v in truth],
            "belief": None if belief is None else [float(v) for v in belief.pose],
            "belief_cov": None if belief is None else np.asarray(belief.cov).tolist(),
            "cmd": [command.vx, command.vy, command.wz],
            "band_length": ctx.bb.get("band/length", None),
            "events": [event.type for event in events],
            "state": (ctx.bb.get("belief/status", None) or {}).get("state"),
            "faults": [
                fault.kind
                for fault in self._fault_specs
                if fault.at_s - 1e-9 <= ctx.now < fault.at_s + getattr(fault, "duration_s", 0.1)
            ],
        }
        self.trace.write(json.dumps(line) + "\n")

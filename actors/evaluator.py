"""The `evaluator` actor: the only reader of ground truth; it judges, it never steers.

At its rate it compares the belief and the raw odometry with the true pose, integrates the
true distance travelled, and keeps the collision count and the minimum clearance. When
AprilLoc has an estimate of this very instant (``apriltag/estimate``, stamped with its
image's time, which AprilLoc puts on this actor's grid) it also scores AprilLoc against
the truth and the belief against AprilLoc: the paper's evaluation without ground truth.
The numbers accumulate in :class:`robocog.report.RunMetrics`; ``eval/summary`` carries a
running summary for the web page. With a trace file it writes one JSON line per tick.
"""

from __future__ import annotations

import json
from typing import IO, Any

import numpy as np

from actors.runtime import Actor, ActorContext
from robocog.geometry import compose2
from robocog.messages import Twist
from robocog.report import RunMetrics
from robocog.scenario import Knowledge, World


class EvaluatorActor(Actor):
    name = "evaluator"
    priority = 90
    reads = ("truth/*", "belief/pose", "odom/pose", "apriltag/estimate", "cmd/base", "band/length")
    writes = ("eval/summary",)

    def __init__(self, knowledge: Knowledge, world: World, trace: IO[str] | None = None):
        self.rate_hz = knowledge.sim.evaluator_hz
        self.start = np.asarray(world.start, dtype=float)
        self.metrics = RunMetrics()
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
        self.metrics.add(
            truth=np.asarray(truth),
            belief=belief.pose if belief is not None else None,
            odometry=odom_world,
            collisions=int(bb.get("truth/collisions", 0)),
            clearance=bb.get("truth/clearance", None),
            time=ctx.now,
        )
        self._score_apriltag(ctx, np.asarray(truth), belief)
        events = self._events.drain()
        self.metrics.count_events(event.type for event in events)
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
        }
        self.trace.write(json.dumps(line) + "\n")

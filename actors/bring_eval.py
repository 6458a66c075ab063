"""The evaluator side of the ``bring`` task (issue #10): world set-up and the judgement.

The only part of the task that reads the world. On ``bring_trial_started`` of a trial after
the first it re-places the object (``object_place``: a seeded random spot within
``jitter_m`` of its scenario position, on its table), as a person setting the test up would;
on ``bring_trial_ended`` it judges the trial on the truth: the object stands upright (tilt
below ``max_tilt_rad``) on the ``to`` table within ``place_tolerance_m`` of ``place``, is not
in the hand (touches no robot link), the base touched nothing during the trial, and the
trial took at most ``timeout_s``. :func:`bring_report` builds the report's ``bring`` block.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

from actors.runtime import Actor, ActorContext
from blackboard import Event
from robocog.keys import EVALUATION
from robocog.scenario import BringTask, Knowledge, World


def jitter_position(knowledge: Knowledge, world: World, task: BringTask,
                    rng: np.random.Generator) -> tuple[float, float]:
    """A spot within ``jitter_m`` of the object's scenario position, on its table (world)."""
    item = _object(world, task.object)
    table = knowledge.map.table(item.on)
    assert table is not None
    for _ in range(100):
        radius = task.jitter_m * math.sqrt(rng.uniform())
        angle = rng.uniform(-math.pi, math.pi)
        spot = (item.position[0] + radius * math.cos(angle), item.position[1] + radius * math.sin(angle))
        if table.contains(spot, item.radius + 0.01):
            return float(spot[0]), float(spot[1])
    return float(item.position[0]), float(item.position[1])


def tilt_of(world_T_object: np.ndarray) -> float:
    """Angle (rad) between the object's axis and the vertical."""
    return float(math.acos(float(np.clip(np.asarray(world_T_object)[2, 2], -1.0, 1.0))))


class BringRecorderActor(Actor):
    """World set-up and truth judgement of bring trials (see the module docstring)."""

    name = "bring_recorder"
    stage = EVALUATION
    rate_hz = 1.0
    reads = ("truth/*",)
    writes = ("bring_eval/*",)

    def __init__(self, knowledge: Knowledge, world: World, task: BringTask):
        self.knowledge = knowledge
        self.world = world
        self.task = task
        self.records: list[dict[str, Any]] = []
        self._rng = np.random.default_rng([knowledge.seed, 10])
        self._unsubscribe: Callable[[], None] | None = None
        self._client: Any = None
        self._base_collisions_at_start = 0
        self._placed: tuple[float, float] | None = None
        self._log: Any = None

    def setup(self, ctx: ActorContext) -> None:
        self._log = ctx.log
        if self._unsubscribe is None:
            self._client = ctx.bb
            self._unsubscribe = ctx.bb.subscribe(
                ("bring_trial_started", "bring_trial_ended"), self._on_event
            )

    def step(self, ctx: ActorContext) -> None:
        if self.records:
            ctx.bb.set("bring_eval/summary", {
                "trials": len(self.records),
                "successes": sum(r["success"] for r in self.records),
            })

    def teardown(self, ctx: ActorContext) -> None:
        if self._unsubscribe is not None:
            self._unsubscribe()
            self._unsubscribe = None

    def _on_event(self, event: Event) -> None:
        bb = self._client
        if event.type == "bring_trial_started":
            self._base_collisions_at_start = int(bb.get("truth/base_collisions", 0) or 0)
            if int(event.data.get("trial", 0)) > 0:
                spot = jitter_position(self.knowledge, self.world, self.task, self._rng)
                self._placed = spot
                bb.post("object_place", {"name": self.task.object, "x": spot[0], "y": spot[1]})
            else:
                self._placed = tuple(_object(self.world, self.task.object).position)
            return
        record = self._judge(event.data)
        self.records.append(record)
        if self._log is not None:
            self._log.info("bring_trial_judged", trial=record["trial"], success=record["success"],
                           reason=record["reason"], place_error_m=record["place_error_m"],
                           time_s=record["time_s"], phases=record["phases"])

    def _judge(self, data: Any) -> dict[str, Any]:
        bb = self._client
        truth = (bb.get("truth/objects", None) or {}).get(self.task.object)
        to = self.knowledge.map.table(self.task.to)
        assert to is not None
        record: dict[str, Any] = {
            "trial": int(data.get("trial", len(self.records))),
            "start_position": None if self._placed is None else [round(v, 4) for v in self._placed],
            "robot_says": bool(data.get("success")),
            "robot_reason": str(data.get("reason", "")),
            "grasp_attempts": int(data.get("grasp_attempts", 0)),
            "servo_iterations": int(data.get("servo_iterations", 0)),
            "replaces": int(data.get("replaces", 0)),
            "time_s": float(data.get("time_s", 0.0)),
            "phases": dict(data.get("phases", {})),
        }
        base_collisions = int(bb.get("truth/base_collisions", 0) or 0) - self._base_collisions_at_start
        if truth is None:
            record.update(success=False, reason="no truth of the object", place_error_m=None,
                          tilt_rad=None, dropped=None, base_collisions=base_collisions)
            return record
        pose = np.asarray(truth["pose"])
        error = float(math.hypot(pose[0, 3] - self.task.place[0], pose[1, 3] - self.task.place[1]))
        tilt = tilt_of(pose)
        item = _object(self.world, self.task.object)
        on_table = to.contains(pose[:2, 3]) and abs(pose[2, 3] - (to.height + 0.5 * item.height)) < 0.02
        in_hand = bool(truth["touches_robot"])
        # dropped: the object is neither on the from table where it was nor on the to table
        source = self.knowledge.map.table(self.task.from_)
        on_source = source is not None and source.contains(pose[:2, 3]) and abs(
            pose[2, 3] - (source.height + 0.5 * item.height)) < 0.02
        dropped = not (on_table or on_source or in_hand)
        reasons = []
        if error > self.task.place_tolerance_m:
            reasons.append(f"{error:.3f} m from the place")
        if tilt >= self.task.max_tilt_rad:
            reasons.append(f"tilted {tilt:.2f} rad")
        if not on_table:
            reasons.append("not on the to table")
        if in_hand:
            reasons.append("still in the hand")
        if base_collisions:
            reasons.append(f"{base_collisions} base collisions")
        if record["time_s"] > self.task.timeout_s:
            reasons.append(f"took {record['time_s']:.0f} s")
        record.update(
            success=not reasons,
            reason="; ".join(reasons) if reasons else "placed",
            place_error_m=round(error, 4),
            tilt_rad=round(tilt, 4),
            dropped=dropped,
            base_collisions=base_collisions,
        )
        return record


PHASES = ("approach_s", "search_s", "grasp_s", "carry_s", "place_s")


def bring_report(recorder: BringRecorderActor | None) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """The report's ``bring`` block and its check (``min_success_rate``), empty without one."""
    if recorder is None:
        return {}, []
    records = recorder.records
    successes = sum(r["success"] for r in records)
    times = [r["time_s"] for r in records]
    phase_means = {
        phase: round(float(np.mean([r["phases"].get(phase, 0.0) for r in records])), 3) if records else None
        for phase in PHASES
    }
    first = records[0]["phases"] if records else {}
    later = records[1:]
    first_sg = first.get("search_s", 0.0) + first.get("grasp_s", 0.0) if records else None
    later_sg = (float(np.mean([r["phases"].get("search_s", 0.0) + r["phases"].get("grasp_s", 0.0)
                               for r in later])) if later else None)
    block = {
        "trials": len(records),
        "successes": successes,
        "success_rate": round(successes / len(records), 4) if records else 0.0,
        "median_time_s": round(float(np.median(times)), 3) if times else None,
        "phases_mean_s": phase_means,
        "learning": {
            "first_search_grasp_s": None if first_sg is None else round(first_sg, 3),
            "later_search_grasp_mean_s": None if later_sg is None else round(later_sg, 3),
            "reduction": (round(1.0 - later_sg / first_sg, 4)
                          if first_sg and later_sg is not None else None),
        },
        "per_trial": records,
    }
    checks: list[dict[str, Any]] = []
    task = recorder.task
    if task.min_success_rate is not None:
        checks.append({"name": "bring.success_rate", "value": block["success_rate"],
                       "min": task.min_success_rate,
                       "ok": bool(records) and block["success_rate"] >= task.min_success_rate})
    return {"bring": block}, checks


def bring_recorder(knowledge: Knowledge, world: World) -> BringRecorderActor | None:
    """The recorder of the scenario's (first) bring task, None without one."""
    task = next((t for t in knowledge.tasks if isinstance(t, BringTask)), None)
    return None if task is None else BringRecorderActor(knowledge, world, task)


def _object(world: World, name: str) -> Any:
    item = next((o for o in world.objects if o.name == name), None)
    if item is None:
        raise KeyError(f"no object named {name!r} in the world")
    return item

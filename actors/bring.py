"""The ``bring`` task (issue #10): find the cup on a table, grasp it, carry it, put it down.

The runner runs inside the ``task`` actor and drives everything through events and keys,
as a person at the web page could: ``goal {x, y, yaw}`` to the planner (the controller docks
to the heading), ``arm_target`` to the arm (grid path and visual servo; ``direct`` moves for
the last centimetres), ``cmd/joints/gripper`` for the fingers, ``task/look_at`` for the
head, ``camera_request`` for an RGBD image, and the markerless detector
(:func:`robocog.perception.objects.detect_object`) on it. It is built from knowledge only:
the map's tables, the object's name, shape, size and colour, the task; never where the
object stands (that is world truth, for the simulator and the evaluator).

One trial, written as a generator so that each phase reads in order (``yield`` = wait for
the next tick):

1. *approach*: go to the ``from`` table: the first time to a viewing pose square to the
   table's middle, where the arm hangs out of the camera's view; once a fetch has succeeded,
   to the approach pose for where the cup usually stands (the mean of the spots it was
   grasped at), the hand raised to the ready pose 0.35 m before it (the table out of reach);
2. *search*: look (where the cup was last seen first, then along the table) and detect it;
   from the learned approach pose one look with the arm raised, and if the cup is in the
   grasp band there, that is all. Otherwise re-place the base
   (:func:`robocog.arm.fetch.approach_pose`) and go there with the arm raised;
3. *grasp*: open, pre-grasp above the cup through G_A with the visual servo (hand tag seen,
   target from the markerless estimate; its open-loop move ends PREGRASP_APPROACH_UP_M
   higher, clear of the cup's top), straight down around it with the servo's
   correction, close, lift, check from the robot's senses (finger gap, the cup seen in the
   hand and off the table); a miss is retried from above after looking again; a pre-grasp
   the arm cannot reach from where the base stands (the cup at the edge of the grasp band),
   or a descent the arm reports ``blocked`` (a finger on the rim: not closed there, the hand
   raised again) sends the base back to look again with the arm hanging and re-place, once
   (``MAX_REPLACES`` rounds of search and grasp);
4. *carry*: back away, draw the hand back and turn it in (the carrying pose, by the joint
   motion that leans the object least) and stow the arm: the hand
   along a straight line, the cup upright, the arm pulled inside the base's footprint
   (:mod:`robocog.arm.stow`; the carrying pose alone sticks the elbow 0.46 m out, where it
   touched door jambs); go to the ``to`` table's approach pose for ``place``, the arm back
   along the same line before it goes out; the finger gap is watched all the way (a drop is
   noticed);
5. *place*: above the place point with the servo, down to the table, open, the open fingers
   centred on the object (held off their middle it still touched one), up, and look: seen
   standing at the place point, tuck; risen with the fingers, down again, close on it, let
   go and rise again (``PLACE_ATTEMPTS``); lying, or not seen, the trial has failed.

Learning (paper §2.5): the runner remembers where the cup was seen and where it stood when
grasped (world); the arm remembers the servo's corrections per grid cell. A later fetch goes
straight to the approach pose, looks once, and starts the servo from the learned correction.
``replaces`` counts the trials' base re-placements after a look.

Events posted: ``bring_trial_started {trial}`` and ``bring_trial_ended {trial, success,
reason, grasp_attempts, servo_iterations, phases, time_s}`` (the robot's own account; the
evaluator-side recorder judges it on the truth).

Long: the trial is one generator over the runner's state (memory, the current trial's
phases and counters), read in the order the robot acts; the algorithms it drives are in
``robocog/arm/fetch.py`` and ``robocog/perception/objects.py``.
"""

from __future__ import annotations

import math
import os
from collections.abc import Generator
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from actors.arm import BLOCKED
from actors.arm_tasks import arm_ready
from actors.navigation import GOAL_ANSWERS, planner_ready
from actors.planner import planning_collision
from actors.runtime import ActorContext
from robocog.arm.experiment import pose_to_event
from robocog.arm.fetch import (
    PINCH_SHORT_M,
    PREGRASP_UP_M,
    Table,
    approach_pose,
    check_grasp,
    finger_gap,
    grasp_poses,
    holding,
    in_reach,
    to_base,
    to_world,
    carry_pose,
    retract_pose,
    stowed_pose,
    tuck_pose,
)
from robocog.geometry import Mat4, invert_transform
from robocog.perception.objects import ObjectEstimate, detect_object
from robocog.scenario import BringTask, Knowledge, ObjectModel
from robocog.urdf import parse_urdf

FINGERS = ("finger_left_joint", "finger_right_joint")
OPEN_M, CLOSED_M = 0.05, 0.0
CAMERA = {"width": 640, "height": 480, "fov_deg": 60.0}
MAX_GRASP_ATTEMPTS = 3
MAX_REPLACES = 2  # search-and-grasp rounds a trial tries, the base re-placed between them
MIN_CONFIDENCE = 0.3
IN_HAND_CONFIDENCE = 0.0
GRASP_FRACTION = 0.45  # the pinch at this fraction of the object's height
PREGRASP_APPROACH_UP_M = 0.06  # the pre-grasp's open-loop move ends this far above it: its
# 4-7 cm of error at level 3 put the open fingers on the cup's top (0.065 m below the pinch),
# which held the arm short, and nudged or tipped the cup before the servo had measured anything
DESCENT_APPROACH_UP_M = 0.03  # the descent's move on the pre-grasp's correction ends this far
# above the grasp: 1-3 cm off, it put the hand's lower edge (2 cm over the counter) on it
PLACE_LIFT_M = 0.06  # the place pose is first reached this far above the table
PLACE_APPROACH_UP_M = 0.08  # ... and its open-loop move ends this much higher: 6-10 cm off at
# level 3 with the cup in the hand, it put a finger on the table (draw 13)
PLACE_GAP_M = 0.004  # the object is let go this far above the table top
CENTRE_MIN_M = 0.003  # held farther than this off the fingers' middle, they centre before rising
TABLE_MARGIN_M = 0.01  # the arm keeps this far above a table top on the short, servoed moves
DIRECT_DROP_M = 0.12
ELBOW_ROOM_M = 0.12
OPEN_LOOP_MARGIN_M = 0.08  # ... and this far on the long ones, whose open-loop error is large
CUP_MARGIN_M = 0.03  # a swing onto another IK branch keeps this far from the object's cylinder
SWING_SPEED = 0.6  # joint motions with the object held go at this fraction of the joint speed
INSIDE_M = 0.24  # the stow pulls the arm inside this radius of the base's axis, m
FOOTPRINT_M = 0.28  # ... and a stowed arm reaches no farther out (the base's radius), m
STOW_SPEED = 0.7  # the stow's line moves with the object in the hand go at this fraction of
# the arm's joint speed (empty-handed at full speed)
LOOK_BACK_M = 0.35  # the base looks from this far behind the approach pose (the arm hangs)
SEARCH_OFFSETS_M = (0.0, -0.6, 0.6, -1.2, 1.2)  # looks along the table, m from the middle
PLACE_ATTEMPTS = 2  # let go and look this many times before a place is given up
PLACE_SEEN_M = 0.1  # after letting go, the object counts as at the place within this, m
PLACE_LIFTED_M = 0.025  # ... and as risen with the fingers when its top is this much higher
STANDING, IN_HAND, FALLEN, NOT_SEEN = (
    "standing", "still in the hand", "lying on the table", "not seen at the place")

Wait = Generator[None, None, Any]
_DEBUG_DIR = os.environ.get("ROBOCOG_BRING_DEBUG_DIR")  # dump the images looked at (debugging)


@dataclass
class _Trial:
    index: int
    started_s: float
    phases: dict[str, float] = field(default_factory=dict)
    grasp_attempts: int = 0
    servo_iterations: int = 0
    replaces: int = 0
    reason: str = ""
    look_again: bool = False  # the grasp failed where a fresh look from backed off may help
    branch_taken: bool = False  # from this base pose the pre-grasp was tried on the other IK branch


class BringRunner:
    """Runs a ``bring`` task's trials (see the module docstring)."""

    kind = "bring"

    def __init__(self, task: BringTask, scenario: Knowledge, urdf_path: str | Path):
        self.task = task
        # knowledge: the object's name, shape, size and colour (checked by the scenario)
        self.model: ObjectModel = next(o for o in scenario.objects if o.name == task.object)
        tables = {t.name: t for t in scenario.map.tables}
        self.tables = {name: Table(tuple(t.center), tuple(t.size), t.yaw, t.height)
                       for name, t in tables.items()}
        self.source, self.target = self.tables[task.from_], self.tables[task.to]
        self.collision = planning_collision(scenario)
        # the base centre's least distance from a table edge: the planner's clearance plus
        # room for the elbow, which hangs below the hand
        self.standoff = scenario.robot.radius + scenario.planner.margin_m + ELBOW_ROOM_M
        urdf = parse_urdf(urdf_path)
        grasp_T_pinch = invert_transform(urdf.link_pose("grasp_frame")) @ urdf.link_pose("pinch_frame")
        self.pinch_T_grasp = invert_transform(grasp_T_pinch)
        self.trials: list[dict[str, Any]] = []
        self.last_seen: np.ndarray | None = None  # where the object was last seen, world (2,)
        self.seen_at_grasp: list[np.ndarray] = []  # where the object stood when grasped, world
        self._ctx: ActorContext | None = None
        self._job: Wait | None = None
        self._queue: Any = None
        self._trial: _Trial | None = None
        self._phase = "idle"
        self._result: tuple[bool, str, dict[str, Any]] | None = None
        self._stowed = False  # the arm is in the stowed pose (the way out is a line move)
        self._closed = False  # the fingers were last commanded closed (the object may be held)
        self._stowed_by_line = False  # ... along the line from the carrying pose
        # the held object's axis is PINCH_SHORT_M ahead of the pinch point (the grasp is taken
        # short of it): the place puts the object, not the pinch point, on ``place``
        self._in_hand = np.array([PINCH_SHORT_M, 0.0])

    # --- the TaskRunner protocol -------------------------------------------------------------

    def start(self, ctx: ActorContext) -> None:
        self._queue = ctx.bb.queue(["arm_result", *GOAL_ANSWERS])
        self._ctx = ctx
        self._job = self._run()

    def step(self, ctx: ActorContext) -> tuple[bool, str, dict[str, Any]] | None:
        self._ctx = ctx
        assert self._job is not None
        try:
            next(self._job)
        except StopIteration:
            if self._queue is not None:
                self._queue.close()
                self._queue = None
            ctx.bb.update({"task/look_at": None})
            return self._result
        return None

    def progress(self) -> str:
        index = 0 if self._trial is None else self._trial.index
        return f"trial {index + 1}/{self.task.trials} {self._phase}"

    # --- the trials --------------------------------------------------------------------------

    def _run(self) -> Wait:
        ctx = self._ctx
        assert ctx is not None
        while not (planner_ready(self._ctx) and arm_ready(self._ctx)):
            yield
        for index in range(self.task.trials):
            trial = _Trial(index, self._ctx.now)
            self._trial = trial
            self._ctx.bb.post("bring_trial_started", {"trial": index})
            yield  # the world set-up (the recorder re-places the object) happens meanwhile
            deadline = trial.started_s + self.task.timeout_s
            job = self._fetch(trial)
            success = False
            while True:
                if self._ctx.now > deadline:
                    trial.reason = trial.reason or f"not done within {self.task.timeout_s:g} s"
                    break
                try:
                    next(job)
                except StopIteration as stop:
                    success = bool(stop.value)
                    break
                yield
            if not success:
                yield from self._recover()
            record = {
                "trial": index, "success": success,
                "reason": "placed" if success else trial.reason or "not placed",
                "grasp_attempts": trial.grasp_attempts, "servo_iterations": trial.servo_iterations,
                "replaces": trial.replaces,
                "phases": {k: round(v, 3) for k, v in trial.phases.items()},
                "time_s": round(self._ctx.now - trial.started_s, 3),
            }
            self.trials.append(record)
            self._ctx.bb.post("bring_trial_ended", record)
        done = sum(t["success"] for t in self.trials)
        self._result = (True, f"{done}/{len(self.trials)} trials placed (by the robot's account)",
                        {"trials": len(self.trials), "placed": done})

    def _timed(self, trial: _Trial, phase: str, job: Wait) -> Wait:
        self._phase = phase
        began = self._ctx.now
        try:
            return (yield from job)
        finally:
            trial.phases[f"{phase}_s"] = trial.phases.get(f"{phase}_s", 0.0) + self._ctx.now - began

    def _fetch(self, trial: _Trial) -> Wait:
        seen = yield from self._timed(trial, "approach", self._approach(trial))
        for attempt in range(MAX_REPLACES):
            estimate = yield from self._timed(trial, "search", self._search(trial, seen))
            if estimate is None:
                return False
            trial.branch_taken = False  # one swing onto another IK branch per base pose
            held = yield from self._timed(trial, "grasp", self._grasp(trial, estimate))
            if held:
                break
            if not trial.look_again or attempt + 1 == MAX_REPLACES:
                return False
            # the arm found no way to the pre-grasp from here (the cup near the edge of the
            # grasp band, the joints at their limits), or came down on the cup's rim: back
            # away, look with the arm hanging (over the cup, the hand hides it), and stand
            # where the cup, seen afresh, is in reach
            trial.look_again = False
            self._ctx.log.info("bring_replace", reason=trial.reason)
            yield from self._goto(self._backed_off(self._belief()))
            yield from self._home()
            seen = "viewing"
        carried = yield from self._timed(trial, "carry", self._carry(trial))
        if not carried:
            return False
        return (yield from self._timed(trial, "place", self._place(trial)))

    # --- approach and search -------------------------------------------------------------------

    def _approach(self, trial: _Trial) -> Wait:
        """Go next to the ``from`` table. Learned (a fetch has succeeded): LOOK_BACK_M behind
        the approach pose for where the object usually stands (the mean of where it was
        seen), raise the hand to the ready pose there (the table beyond its reach) and dock
        at that pose; the look is then taken from there, the arm raised (``"learned"``).
        Else square to the table's middle, a little farther out, where the arm hangs (out of
        the camera's view) for a first look (``"viewing"``). None when the table was not
        reached."""
        yield from self._gripper(OPEN_M * 0.6, 0.0)
        learned = self._learned_approach()
        if learned is not None:
            if (yield from self._goto(self._backed_off(learned))):
                result = yield from self._ready()
                if result.get("success") and (yield from self._goto(learned)):
                    return "learned"
            self._ctx.log.info("bring_learned_approach_failed", pose=learned.round(3).tolist())
        reached = yield from self._goto(self._viewing_pose(self.source))
        if not reached:
            trial.reason = "the from table was not reached"
            return None
        yield from self._home()  # out of the camera's view, the table out of its reach
        return "viewing"

    def _learned_approach(self) -> np.ndarray | None:
        """The approach pose (x, y, yaw) world for the mean of the spots the object was seen
        at when it was grasped, None before the first grasp (or when none fits)."""
        if not self.seen_at_grasp:
            return None
        usual = np.mean(self.seen_at_grasp, axis=0)
        choice = approach_pose(self.source, usual, self.standoff, self._base_free,
                               self._arm_covered, self._belief()[:2],
                               self.source.height + 0.5 * self.model.height)
        return None if choice is None else choice.pose

    def _backed_off(self, pose: np.ndarray) -> np.ndarray:
        back = pose.copy()
        back[:2] -= LOOK_BACK_M * np.array([math.cos(pose[2]), math.sin(pose[2])])
        return back if self._base_free(back[:2]) else pose.copy()

    def _viewing_pose(self, table: Table) -> np.ndarray:
        """Square to the middle of the table's nearest free long side, a little farther out
        than an approach pose, facing the table: the whole top in a few looks."""
        c, s = math.cos(table.yaw), math.sin(table.yaw)
        across = np.array([-s, c]) if table.size[0] >= table.size[1] else np.array([c, s])
        half = 0.5 * min(table.size)
        here = self._belief()[:2]
        options = []
        for normal in (across, -across):
            position = np.asarray(table.center) + normal * (half + self.standoff + LOOK_BACK_M)
            if self._base_free(position):
                options.append((float(np.linalg.norm(position - here)), position, normal))
        if not options:
            return np.array([*table.center, 0.0])
        _, position, normal = min(options, key=lambda option: option[0])
        return np.array([position[0], position[1], math.atan2(-normal[1], -normal[0])])

    def _search(self, trial: _Trial, arrived: str | None) -> Wait:
        """Find the object and stand where it is in reach. From the learned approach pose:
        one look where it was last seen, the arm raised; in reach, done. Otherwise (or from
        the viewing pose) look along the table, choose the approach pose that puts the object
        in the grasp band (:func:`robocog.arm.fetch.approach_pose`), raise the arm where the
        table is out of its reach and go there. The estimate in base_link at the approach
        pose, or None when the object is not found or no pose reaches it."""
        if arrived is None:
            return None
        if arrived == "learned":
            estimate = yield from self._look_for_object(self.source, learned=True)
            if estimate is not None:
                self.last_seen = to_world(self._belief(), estimate.position[:2])
                if self._graspable(estimate.position):
                    return estimate
            # out of reach, or not seen with the arm raised: from behind, as the first time,
            # and look again there with the arm hanging (the raised hand may hide part of the
            # cup from close by: two grasps planned on such a look missed in the 20-trial run)
            yield from self._goto(self._backed_off(self._belief()))
            yield from self._home()
            estimate = yield from self._look_for_object(self.source)
        else:
            estimate = yield from self._look_for_object(self.source)
        if estimate is None:
            trial.reason = "the object was not seen on the table"
            return None
        world = to_world(self._belief(), estimate.position[:2])
        self.last_seen = world
        choice = approach_pose(self.source, world, self.standoff, self._base_free,
                               self._arm_covered, self._belief()[:2],
                               self.source.height + 0.5 * self.model.height)
        if choice is None:
            trial.reason = "no base pose puts the object in reach"
            return None
        trial.replaces += 1
        yield from self._tuck(from_home=True)  # here the table is beyond the arm's reach
        if not (yield from self._goto(choice.pose)):
            trial.reason = "the approach pose was not reached"
            return None
        local = to_base(self._belief(), world)
        position = np.array([local[0], local[1], estimate.position[2]])
        return replace(estimate, position=position)

    def _graspable(self, position: np.ndarray) -> bool:
        """Whether an object at ``position`` (3,) base_link is in the grasp band with the
        grasp and pre-grasp in covered cells of G_A."""
        grasp = np.array([position[0], position[1], self.source.height + 0.5 * self.model.height])
        return (in_reach(position[:2]) and self._arm_covered(grasp)
                and self._arm_covered(grasp + [0.0, 0.0, PREGRASP_UP_M]))

    def _look_for_object(self, table: Table, *, learned: bool = False) -> Wait:
        """Look where the object was last seen, then (unless ``learned``: that one look only)
        along the table; the first estimate, in base_link, or None."""
        points = []
        if self.last_seen is not None:
            points.append(np.asarray(self.last_seen))
        c, s = math.cos(table.yaw), math.sin(table.yaw)
        for offset in () if learned else SEARCH_OFFSETS_M:
            if abs(offset) <= 0.5 * table.size[0]:
                points.append(np.asarray(table.center) + offset * np.array([c, s]))
        for point in points:
            local = to_base(self._belief(), point)
            look = np.array([local[0], local[1], table.height])
            estimate = yield from self._detect(look, table.height)
            if estimate is not None:
                return estimate
        return None

    def _detect(self, look_at: np.ndarray, table_height: float,
                near: np.ndarray | None = None, near_radius: float = 0.5,
                min_confidence: float = MIN_CONFIDENCE) -> Wait:
        image = yield from self._image(look_at)
        if image is None:
            return None
        camera, base_T_camera = image
        if _DEBUG_DIR:
            import cv2

            cv2.imwrite(f"{_DEBUG_DIR}/img_{self._ctx.now:07.2f}.png", camera.rgb[:, :, ::-1])
            np.savez(f"{_DEBUG_DIR}/img_{self._ctx.now:07.2f}.npz", rgb=camera.rgb,
                     depth=camera.depth_m, K=np.asarray(camera.K), T=base_T_camera,
                     near=np.zeros(3) if near is None else near, table=table_height)
        estimate = detect_object(
            camera.rgb, camera.depth_m, np.asarray(camera.K), base_T_camera,
            radius=self.model.radius, height=self.model.height, color=self.model.color,
            table_height=table_height, near=near, near_radius_m=near_radius,
        )
        if estimate is not None:
            self._ctx.bb.set("bring/seen", {"stamp": camera.stamp, **estimate.as_dict(),
                                            "world": to_world(self._belief(), estimate.position[:2]).round(4).tolist()})
        if estimate is None or estimate.confidence < min_confidence:
            return None
        return estimate

    def _image(self, look_at: np.ndarray) -> Wait:
        """Point the head at ``look_at`` (base_link), wait for it to settle, render; the image
        and the camera's pose in base_link (InnerModel, at that moment) or None."""
        bb = self._ctx.bb
        point = [round(float(v), 6) for v in look_at]
        bb.set("task/look_at", point)
        began = self._ctx.now
        while True:
            yield
            status = bb.get("head/status", None)
            joints = bb.get("joints/state", {})
            if status is not None and [round(v, 6) for v in status["look_at"]] == point and (
                abs(joints.get("head_pan_joint", 0.0) - status["pan"]) < 0.003
                and abs(joints.get("head_tilt_joint", 0.0) - status["tilt"]) < 0.003
            ):
                break
            if self._ctx.now - began > 3.0:
                break
        requested = self._ctx.now
        bb.post("camera_request", dict(CAMERA))
        while True:
            yield
            image = bb.get("camera/image", None)
            if image is not None and image.stamp > requested - 1e-9 and image.rgb.shape[1] == CAMERA["width"]:
                return image, np.asarray(bb.transform("base_link", "camera_optical_frame"))
            if self._ctx.now - requested > 1.0:
                return None

    # --- grasp -------------------------------------------------------------------------------------

    def _grasp(self, trial: _Trial, estimate: ObjectEstimate) -> Wait:
        for attempt in range(MAX_GRASP_ATTEMPTS):
            trial.grasp_attempts += 1
            table_z = estimate.plane_z
            poses = grasp_poses(estimate.position[:2], table_z + GRASP_FRACTION * self.model.height)
            yield from self._gripper(OPEN_M, 0.5)
            result = yield from self._arm(poses["pregrasp"], self.source, direct=True,
                                          servo=True, learn=True, use_correction=True,
                                          approach_up_m=PREGRASP_APPROACH_UP_M)
            trial.servo_iterations += int(result.get("iterations", 0))
            if not result.get("success") and result.get("branch_q") is not None and not trial.branch_taken:
                result = yield from self._other_branch(trial, poses["pregrasp"], estimate, result)
            if not result.get("success"):
                trial.reason = f"pre-grasp: {result.get('reason')}"
                trial.look_again = True
                yield from self._tuck(table=self.source)
                return False
            result = yield from self._arm(poses["grasp"], self.source, direct=True, keep_correction=True,
                                          servo=True, learn=False, approach_up_m=DESCENT_APPROACH_UP_M)
            trial.servo_iterations += int(result.get("iterations", 0))
            if not str(result.get("reason", "")).startswith(BLOCKED):
                check = yield from self._close_and_check(poses, table_z)
                self._ctx.bb.set("bring/grasp", {"attempt": attempt + 1, "ok": check.ok,
                                                 "reason": check.reason, "gap_m": round(check.gap_m, 4)})
                if check.ok:
                    if self.last_seen is not None:  # learned: where it usually stands
                        self.seen_at_grasp.append(np.asarray(self.last_seen, dtype=float))
                    return True
                trial.reason = f"grasp {attempt + 1}: {check.reason}"
            else:
                # the fingers came down on the object's rim, or on the table, and the arm was
                # held short of its command: closing there tips the object or grips nothing
                # (pushing on, the servo pressed a finger on the rim for 30 s); rise, look again
                trial.reason = f"grasp {attempt + 1}: descent: {result.get('reason')}"
                self._ctx.bb.set("bring/grasp", {"attempt": attempt + 1, "ok": False,
                                                 "reason": trial.reason, "gap_m": round(self._gap(), 4)})
                self._ctx.log.info("bring_descent_failed", attempt=attempt + 1,
                                   reason=result.get("reason"))
                yield from self._arm(poses["pregrasp"], self.source, direct=True,
                                     keep_correction=True, servo=False, measure=False)
                trial.look_again = True
                break
            yield from self._gripper(OPEN_M, 0.6)
            yield from self._arm(poses["pregrasp"], self.source, direct=True, keep_correction=True, servo=False,
                                 measure=False)
            estimate = yield from self._detect(poses["grasp"][:3, 3], table_z,
                                               near=poses["grasp"][:3, 3], near_radius=0.15)
            if estimate is None or not in_reach(estimate.position[:2]):
                break
        yield from self._tuck(table=self.source)
        return False

    def _other_branch(self, trial: _Trial, pregrasp: Mat4, estimate: ObjectEstimate,
                      failed: dict[str, Any]) -> Wait:
        """The pre-grasp on the IK branch the arm's answer offered (``branch_q``): on the
        branch the arm stands on, the estimated arm stops short of it (a joint at its limit:
        0.9-2.3 cm short on draw 3 of level 3, at both base poses). Swinging there straight,
        beside the cup, knocked it over; so the hand first goes up to the ready pose, and the
        swing is checked clear of the table (OPEN_LOOP_MARGIN_M above it) and of the cup
        (CUP_MARGIN_M round it). Once per base pose; the answer of the new reach."""
        trial.branch_taken = True
        self._ctx.log.info("bring_other_branch", reason=failed.get("reason"))
        yield from self._tuck(table=self.source)
        x, y = (float(v) for v in estimate.position[:2])
        radius, height = self.model.radius + CUP_MARGIN_M, self.model.height + 2 * CUP_MARGIN_M
        cup = [x, y, estimate.plane_z + 0.5 * self.model.height, 2 * radius, 2 * radius, height]
        obstacles = [self._table_box(self.source, OPEN_LOOP_MARGIN_M), cup]
        result = yield from self._arm(pregrasp, None, direct=True, servo=True, learn=True,
                                      use_correction=False, seed_q=failed["branch_q"],
                                      obstacles=obstacles, speed_scale=SWING_SPEED,
                                      approach_up_m=PREGRASP_APPROACH_UP_M)
        trial.servo_iterations += int(result.get("iterations", 0))
        return result

    def _close_and_check(self, poses: dict[str, Mat4], table_z: float) -> Wait:
        """Close on the object, lift it and look: a :class:`GraspCheck`."""
        yield from self._gripper(CLOSED_M, 1.2)
        yield from self._arm(poses["lift"], self.source, direct=True, keep_correction=True, servo=False,
                             measure=False)
        gap = self._gap()
        # in the hand the fingers hide part of it: any cluster of its colour and size
        seen = yield from self._detect(poses["lift"][:3, 3], table_z,
                                       near=poses["lift"][:3, 3], near_radius=0.1,
                                       min_confidence=IN_HAND_CONFIDENCE)
        offset = None if seen is None else float(np.linalg.norm(seen.position[:2] - poses["lift"][:2, 3]))
        # lifted: its top, which the camera sees above the fingers, is higher than a
        # standing object's (its lower part is hidden by the hand)
        lifted = None if seen is None else seen.height_m - self.model.height
        return check_grasp(gap, self.model.radius, offset, lifted)

    # --- carry and place ---------------------------------------------------------------------------

    def _carry(self, trial: _Trial) -> Wait:
        """Back away from the table with the object lifted, turn the hand in (the carrying
        pose, inside the footprint: nothing sticks out while driving), drive to LOOK_BACK_M
        behind the ``to`` table's approach pose, raise the hand to the ready pose there (the
        table beyond its reach) and dock. The finger gap is watched all the way."""
        yield from self._goto(self._backed_off(self._belief()), watch_grip=True)
        result = yield from self._stow()
        if not result.get("success"):
            trial.reason = f"carrying pose: {result.get('reason')}"
            return False
        choice = approach_pose(self.target, self.task.place, self.standoff, self._base_free,
                               self._arm_covered, self._belief()[:2],
                               self.target.height + 0.5 * self.model.height)
        if choice is None:
            trial.reason = "no base pose puts the place point in reach"
            return False
        reached = yield from self._goto(self._backed_off(choice.pose), watch_grip=True)
        if reached:
            result = yield from self._ready()
            reached = bool(result.get("success")) and (
                yield from self._goto(choice.pose, watch_grip=True))
        if not holding(self._gap(), self.model.radius):
            trial.reason = "dropped while carrying (the fingers closed)"
            return False
        if not reached:
            trial.reason = "the to table was not reached"
        return reached

    def _stow(self) -> Wait:
        """With the object: drawn back along a line (:func:`robocog.arm.fetch.retract_pose`),
        turned to the carrying pose by the straight joint motion that leans it least
        (``upright``, at SWING_SPEED: straight from the lift every answer leant it 58-83 deg
        and one arm draw lost the cup there), then along a straight line to the stowed pose
        with the arm pulled inside the base's footprint (the elbow of the carrying pose
        sticks out 0.46 m). A failed line leaves the arm in the carrying pose (logged). Empty-handed (after the place), nothing has to stay upright:
        one straight joint motion to an answer of the stowed pose pulled inside the same
        footprint (about 1 rad of travel after a place instead of 3.5 rad plus the line),
        else as with the object. The way out is then a joint motion too (:meth:`_unstow`)."""
        if not self._closed:
            result = yield from self._arm(stowed_pose(), direct=True, anywhere=True,
                                          inside_m=INSIDE_M, max_footprint_m=FOOTPRINT_M,
                                          servo=False, measure=False)
            if result.get("success"):
                self._stowed, self._stowed_by_line = True, False
                return result
        if self._closed:
            # the object upright: drawn back along a line first, then the least-leaning turn
            drawn = yield from self._arm(retract_pose(), line=True, servo=False, measure=False,
                                         speed_scale=STOW_SPEED)
            if not drawn.get("success"):
                self._ctx.log.warning("bring_retract_failed", reason=drawn.get("reason"))
        result = yield from self._arm(carry_pose(), direct=True, anywhere=True, servo=False,
                                      measure=False, upright=self._closed,
                                      speed_scale=SWING_SPEED if self._closed else 1.0)
        self._ctx.log.info("bring_grip", after="carrying pose", gap_m=round(self._gap(), 4))
        if not result.get("success"):
            return result
        stowed = yield from self._arm(stowed_pose(), line=True, inside_m=INSIDE_M, servo=False,
                                      measure=False, speed_scale=self._line_speed())
        self._ctx.log.info("bring_grip", after="stow line", gap_m=round(self._gap(), 4))
        self._stowed = bool(stowed.get("success"))
        self._stowed_by_line = True
        if not self._stowed:
            self._ctx.log.warning("bring_stow_failed", reason=stowed.get("reason"))
        return result

    def _unstow(self) -> Wait:
        """From the stowed pose back to the carrying pose along the same line (any other
        move from there could swing the held object through the torso); an empty hand
        stowed by a joint motion goes there by one (checked free). Every later move then
        starts from the carrying pose's configuration: the ready pose straight from the
        stowed one took another IK branch, and the grasp from there missed (its learned
        corrections were made on the usual one)."""
        if not self._stowed:
            return
        if not self._closed and not self._stowed_by_line:
            self._stowed = False
            yield from self._arm(carry_pose(), direct=True, anywhere=True, servo=False,
                                 measure=False)
            return
        result = yield from self._arm(carry_pose(), line=True, servo=False, measure=False,
                                      speed_scale=self._line_speed())
        self._stowed = False
        if not result.get("success"):
            self._ctx.log.warning("bring_unstow_failed", reason=result.get("reason"))

    def _line_speed(self) -> float:
        """STOW_SPEED while the fingers are closed (on the object), else full speed."""
        return STOW_SPEED if self._closed else 1.0

    def _ready(self) -> Wait:
        """To the ready pose from the carrying (or stowed) pose; with the object by the
        answer whose motion leans it least (34 deg instead of 67), at SWING_SPEED."""
        yield from self._unstow()
        return (yield from self._arm(tuck_pose(), direct=True, anywhere=True, servo=False,
                                     measure=False, upright=self._closed,
                                     speed_scale=SWING_SPEED if self._closed else 1.0))

    def _place(self, trial: _Trial) -> Wait:
        """Above the place point with the servo, down, let go, the open fingers centred on
        the object, up; then look (:meth:`_placed`). Still in the hand (it rose with the
        fingers): down again, close on it (which centres it), let go and rise again, up to
        PLACE_ATTEMPTS times. True when it is seen standing at the place."""
        place = to_base(self._belief(), self.task.place)
        local = place - self._in_hand
        z = self.target.height + GRASP_FRACTION * self.model.height + PLACE_GAP_M
        poses = grasp_poses(local + [PINCH_SHORT_M, 0.0], z)  # grasp_poses steps short again
        above = poses["grasp"].copy()
        above[2, 3] += PLACE_LIFT_M
        result = yield from self._arm(above, self.target, direct=True, servo=True, learn=True,
                                      use_correction=True, approach_up_m=PLACE_APPROACH_UP_M)
        trial.servo_iterations += int(result.get("iterations", 0))
        if not result.get("success"):
            trial.reason = f"above the place: {result.get('reason')}"
        release = poses["grasp"].copy()
        yield from self._arm(release, self.target, direct=True, keep_correction=True, servo=False,
                             measure=False)
        off = self._off_centre()
        verdict = ""
        for attempt in range(PLACE_ATTEMPTS):
            yield from self._gripper(OPEN_M, 0.8)
            if abs(off) > CENTRE_MIN_M:
                # held off the fingers' middle, the object still touches one finger once they
                # are open: rising from there dragged the cup up that finger and tipped it
                # over. First centre the open fingers on it, then rise
                release = release.copy()
                release[:3, 3] += off * release[:3, 1]
                yield from self._arm(release, self.target, direct=True, keep_correction=True,
                                     servo=False, measure=False)
            up = release.copy()
            up[2, 3] += PREGRASP_UP_M
            yield from self._arm(up, self.target, direct=True, keep_correction=True, servo=False,
                                 measure=False)
            verdict = yield from self._placed(place)
            self._ctx.bb.set("bring/place", {"attempt": attempt + 1, "verdict": verdict})
            self._ctx.log.info("bring_place_check", attempt=attempt + 1, verdict=verdict)
            if verdict != IN_HAND or attempt + 1 == PLACE_ATTEMPTS:
                break
            # it rose with the fingers: back down (it stands on the table again), close on it,
            # which centres it between them, and let go again
            yield from self._arm(release, self.target, direct=True, keep_correction=True,
                                 servo=False, measure=False)
            yield from self._gripper(CLOSED_M, 1.2)
            off = self._off_centre()
        # away from the table with the hand held above the object (a big arm motion here
        # could sweep through it), then the hand in, for driving
        yield from self._goto(self._backed_off(self._belief()))
        if verdict == NOT_SEEN:  # the raised hand can hide it: look again from back here
            verdict = yield from self._placed(to_base(self._belief(), self.task.place))
            self._ctx.log.info("bring_place_check", attempt="backed off", verdict=verdict)
        if verdict != STANDING:
            trial.reason = f"after the place: {verdict}"
            return False
        yield from self._gripper(OPEN_M * 0.6, 0.0)
        yield from self._stow()
        return True

    def _placed(self, place: np.ndarray) -> Wait:
        """Look at the place point (``place`` (2,) base_link) after letting go: STANDING (the
        object seen within PLACE_SEEN_M of it, no higher than it stands), IN_HAND (seen at
        least PLACE_LIFTED_M higher: it rose with the fingers), FALLEN (seen, its top nearer
        the height of a lying one, its diameter, than of a standing one) or NOT_SEEN."""
        look = np.array([place[0], place[1], self.target.height])
        seen = yield from self._detect(look, self.target.height, near=look,
                                       near_radius=PLACE_SEEN_M, min_confidence=IN_HAND_CONFIDENCE)
        if seen is None:
            return NOT_SEEN
        lifted = seen.height_m - self.model.height  # the hand hides its lower part
        if lifted >= PLACE_LIFTED_M:
            return IN_HAND
        lying = min(2.0 * self.model.radius, self.model.height)
        if seen.height_m < 0.5 * (lying + self.model.height):
            return FALLEN
        return STANDING

    def _recover(self) -> Wait:
        """After a failed trial: let go and tuck the arm, so the next one starts clean. A
        stowed arm lets go where it is and stays stowed: the base may stand anywhere (a
        trial that ran out of time wedged between a box, the sofa and a person), and the
        swing out to the ready pose there hit the person and the sofa."""
        self._phase = "recover"
        self._ctx.bb.post("goal_cancel", {})
        if self._stowed:
            yield from self._gripper(OPEN_M, 0.6)
            return
        yield from self._gripper(OPEN_M, 0.6)
        yield from self._tuck()
        yield from self._goto(self._backed_off(self._belief()))
        yield from self._stow()

    # --- helpers: arm, gripper, base -----------------------------------------------------------------

    def _table_box(self, table: Table, margin: float = TABLE_MARGIN_M) -> list[float]:
        """The table as an axis-aligned box in base_link (from the belief): [cx, cy, cz, sx,
        sy, sz], its top TABLE_MARGIN_M above the real one."""
        c, s = math.cos(table.yaw), math.sin(table.yaw)
        half = 0.5 * np.asarray(table.size)
        corners = [np.asarray(table.center) + a * half[0] * np.array([c, s]) + b * half[1] * np.array([-s, c])
                   for a in (-1, 1) for b in (-1, 1)]
        local = np.array([to_base(self._belief(), corner) for corner in corners])
        low, high = local.min(axis=0), local.max(axis=0)
        top = table.height + margin
        return [*(0.5 * (low + high)).tolist(), 0.5 * top, *(high - low).tolist(), top]

    def _arm(self, base_T_pinch: Mat4, table: Table | None = None, **options: Any) -> Wait:
        """Send the hand's pinch point to a pose (base_link), keeping clear of ``table``
        (by OPEN_LOOP_MARGIN_M on moves through the grid, TABLE_MARGIN_M on direct ones);
        the arm's answer (a dict)."""
        if table is not None:
            # moves through the grid keep well clear of the table. A direct move's commanded
            # pose carries the servo's correction, so the model's hand is some centimetres
            # from the real one: the table is then checked with its top DIRECT_DROP_M lower
            # (the elbow and forearm still keep off its front; the hand, servoed, is trusted)
            margin = -DIRECT_DROP_M if options.get("direct") else OPEN_LOOP_MARGIN_M
            options["obstacles"] = [self._table_box(table, margin)]
        target = base_T_pinch @ self.pinch_T_grasp
        event = self._ctx.bb.post("arm_target", {**pose_to_event(target), "timeout_s": 30.0, **options})
        while True:
            yield
            for answer in self._queue.drain():
                if answer.type == "arm_result" and answer.data.get("target_id") == event.id:
                    self._ctx.log.info("bring_arm", phase=self._phase, success=answer.data.get("success"),
                                       at_s=round(self._ctx.now, 2),
                                       took_s=round(self._ctx.now - event.stamp, 2),
                                       reason=answer.data.get("reason"),
                                       iterations=answer.data.get("iterations"),
                                       seen_m=answer.data.get("seen_m"),
                                       target=[round(float(v), 3) for v in base_T_pinch[:3, 3]])
                    return dict(answer.data)

    def _home(self) -> Wait:
        yield from self._unstow()
        event = self._ctx.bb.post("arm_home", {})
        while True:
            yield
            for answer in self._queue.drain():
                if answer.type == "arm_result" and answer.data.get("target_id") == event.id:
                    return dict(answer.data)

    def _tuck(self, *, from_home: bool = False, table: Table | None = None) -> Wait:
        """To the carrying pose: from the hanging arm any IK solution with a free straight
        motion, else a short direct move (the hand is already in the grasp orientation).
        ``table``: the one the hand is over, which the motion keeps clear of."""
        yield from self._unstow()
        result = yield from self._arm(tuck_pose(), table, direct=True, anywhere=from_home,
                                      servo=False, measure=False, use_correction=not from_home,
                                      keep_correction=not from_home)
        if result.get("success") or from_home:
            return result
        # no IK solution near this configuration: any solution with a free straight motion
        # (clear of the table: from a failed pre-grasp, one swept the forearm along the counter
        # and knocked the cup over)
        return (yield from self._arm(tuck_pose(), table, direct=True, anywhere=True, servo=False,
                                     measure=False))

    def _gripper(self, opening_m: float, wait_s: float) -> Wait:
        self._ctx.bb.set("cmd/joints/gripper", {name: float(opening_m) for name in FINGERS})
        self._closed = opening_m <= CLOSED_M
        until = self._ctx.now + wait_s
        while self._ctx.now < until - 1e-9:
            yield

    def _off_centre(self) -> float:
        """How far (m) the held object's axis sits from the middle between the fingers, along
        the hand's y (toward the left finger), from the finger encoders: each finger stops on
        it, so the middle of the two faces is its axis."""
        joints = self._ctx.bb.get("joints/state", {}) or {}
        return 0.5 * (joints.get(FINGERS[0], 0.0) - joints.get(FINGERS[1], 0.0))

    def _gap(self) -> float:
        joints = self._ctx.bb.get("joints/state", {}) or {}
        return finger_gap(joints.get(FINGERS[0], 0.0), joints.get(FINGERS[1], 0.0))

    def _goto(self, pose: np.ndarray, *, watch_grip: bool = False) -> Wait:
        """Drive to a base pose (x, y, yaw) world; True when the planner says reached."""
        self._queue.drain()
        event = self._ctx.bb.post("goal", {"x": float(pose[0]), "y": float(pose[1]), "yaw": float(pose[2])})
        while True:
            yield
            if watch_grip and not holding(self._gap(), self.model.radius):
                self._ctx.bb.post("goal_cancel", {"goal_id": event.id})
                return False
            for answer in self._queue.drain():
                if answer.type in GOAL_ANSWERS and answer.data.get("goal_id") == event.id:
                    return answer.type == "goal_reached"

    def _belief(self) -> np.ndarray:
        estimate = self._ctx.bb.get("belief/pose", None)
        return np.zeros(3) if estimate is None else np.asarray(estimate.pose, dtype=float)

    def _base_free(self, xy: np.ndarray) -> bool:
        point = np.atleast_2d(np.asarray(xy, dtype=float))
        return bool(self.collision.inside(point)[0] and self.collision.points_free(point)[0])

    def _arm_covered(self, point: np.ndarray) -> bool:
        bb = self._ctx.bb
        if not bb.has("attr/freespace_arm/nodes"):
            return True
        nodes = np.asarray(bb.get("attr/freespace_arm/nodes"), dtype=float)
        resolution = float(bb.get("attr/freespace_arm/resolution"))
        return bool(len(nodes)) and float(np.min(np.linalg.norm(nodes - point, axis=1))) <= 0.75 * resolution

"""The `arm` actor: grid path on joint feedback, then the visual servo (paper 2.4-2.6).

It adapts the arm algorithms of :mod:`robocog` (kinematics, the grid G_A, the servo) to the
blackboard, and is the only writer of ``cmd/joints/arm`` and ``arm/*``. It never reads
ground truth: what it knows of the hand comes from the joint encoders and the head camera.

- **Setup** loads the grid of this arm and layout from the data directory, or builds and
  saves one (:class:`robocog.arm.grid_store.ArmGridStore`, the same as ``python -m robocog
  armgrid build``); a corrupt or mismatched file stops the run as failed, naming the file.
  Without ``build_missing`` (a run that only serves the web page, which should start at
  once) a missing grid is not built: targets are refused with a message saying how to build
  it.
  The grid is published as the InnerModel's second FreeSpace node, ``freespace_arm``
  (under ``base_link``; attributes ``nodes`` (N, 3) metres, the centres of the cells holding
  a configuration, ``edges`` (E, 2) pairs of rows of ``nodes`` whose configurations are
  joined, and the grid's numbers). ``arm/state["ready"]`` then says the arm takes targets.
- **Targets** arrive as ``arm_target`` events ``{x, y, z, roll, pitch, yaw, frame}`` (metres,
  rad, ``base_link``; from task runners and the web page), with optional ``servo`` (default
  true), ``learn`` and ``use_correction`` (default ``arm.learn``) and ``timeout_s``; for the
  short moves of a grasp (issue #10) ``direct`` (a straight joint motion to an IK solution
  near the current configuration instead of a grid path; its servo's corrections are
  straight motions too, and one that is not free ends the reach), ``keep_correction`` (start from
  the correction the last successful servoed reach ended with), ``anywhere`` (with
  ``direct``: any exact IK solution with a free straight motion, for poses the grid does not
  hold; the answer a pose got is kept for this run and taken again whenever its motion is
  free, so the ready pose is on one branch every time; with ``upright``, for a held object,
  the answer whose straight motion leans the hand least), ``measure`` (false: the reach ends once the joints have settled, no image),
  ``approach_up_m`` (a servoed reach's first, open-loop move ends this far above the target,
  base_link z: its centimetres of error then fall short of what stands below it, the servo
  brings the hand down), ``seed_q`` (with ``direct``: 7 joint angles, rad, on another IK
  branch, or a list of such; the move goes to the IK answer nearest the first whose straight
  joint motion is free of ``obstacles``: how a caller takes up the ``branch_q`` of a reach
  that ended out of reach) and
  ``obstacles`` (axis-aligned boxes ``[cx, cy, cz, sx, sy, sz]`` in base_link, metres, that the
  paths and IK solutions of this reach keep clear of: the table the object stands on); for
  the carrying pose's way in and out ``line`` (the hand along a straight line, its back up,
  in short IK steps that never change branch; with ``inside_m`` the arm is pulled inside
  that radius of the base's axis on the way, :mod:`robocog.arm.stow`; with ``anywhere``
  instead, for an empty hand, one straight joint motion to an IK answer pulled inside it,
  whose footprint is within ``max_footprint_m``) and ``speed_scale``
  (a fraction of ``max_joint_speed``, for moves with a held object). A new
  target replaces the current one. ``arm_home`` sends the arm back to its hanging pose,
  ``arm_cancel`` stops, ``arm_forget`` clears the learned corrections.
- **Step 1, the move**: a path through G_A (nearest cell to the hand, nearest to the target,
  Dijkstra, a final collision-free IK step), timed so that the fastest joint moves at
  ``arm.max_joint_speed`` and sampled at this actor's rate into ``cmd/joints/arm``. Meanwhile
  ``arm/state["look_at"]`` tells the head actor where to look: midway between the hand (by
  joint feedback) and the target, whose markers lie either side of it.
- **Step 2, the servo**: once the joints and the head have settled, a ``camera_request``;
  on the image (checked by stamp) the hand tag (tag36h11 586) and, when present, the target's
  markers (584, 585) are detected and their poses solved (:func:`robocog.perception.tags.detect_tags`),
  refined with the depth image (:func:`robocog.perception.tag_depth.refine_with_depth`) and mapped into
  ``base_link`` through the InnerModel (``transform("base_link", "camera_optical_frame")``,
  from the head's joint feedback). Hand and target are both seen by the camera, so the loop
  closes in camera space; without markers the given target is used.
  :class:`robocog.arm.servo.VisualServo` decides: done, or the next IK target, which is solved
  near the current configuration (collision-free, never a jump to another IK branch) and
  sent; ``commanded`` is the FK of what was sent, so an IK miss is not read as arm error, and
  a hand that stopped short of it (held by a contact, still creeping at the settle timeout)
  is measured at the encoders' reading when the image was asked for. A joint standing still
  more than ``BLOCKED_RAD`` short of its command at ``BLOCKED_SETTLES`` settle timeouts in a
  row ends the reach, ``blocked: ...``: the arm is pressing on something. A ``direct``
  reach's calibrating servo keeps every joint within ``BRANCH_SWITCH_MAX_RAD`` of where it
  stands, and a target its estimated arm cannot reach so, after ``SHORT_MEASUREMENTS``
  measurements in a row, ends the reach ("out of reach on this IK branch"), its answer's
  ``branch_q`` up to ``BRANCH_OFFERS`` commands on other branches that the estimated arm
  reaches it from, nearest first (None if none was found). A
  hand tag missing from the image is looked for once more with the hand turned to face the
  camera (:meth:`ArmActor._peek`). A blank (black) image, a camera blacked out, is not a
  miss: the arm posts ``arm_camera_blind`` once, waits ``BLIND_RETRY_S`` and asks again,
  until the image comes back (``arm_camera_restored``) or the reach's time is up.
- **Learning**: a successful reach remembers its correction for the target's grid cell
  (:meth:`robocog.arm.grid.ArmGrid.remember_correction`), and for this run the configuration
  it ended on; the next reach near it starts from both. The grid, with its corrections, is
  saved at teardown when they changed.

Answers: ``arm_measured`` per camera measurement ``{target_id, iteration, seen_m, seen_rad,
stamp}`` and, when a reach ends, ``arm_result`` (also ``arm/result``) ``{target_id, success,
reason, iterations, seen_m, seen_rad, open_seen_m, open_seen_rad, time_s, target_markers, ...}``,
``target_id`` being the id of the ``arm_target`` event, which is also each answer's parent.

Long: the reach state machine (move, settle, measure, servo, peek) is one
sequence over shared state; the algorithms it drives are in ``robocog/arm/``
(grid, servo, calibration, IK policy, trajectory timing) and ``robocog/perception/``.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from actors.runtime import Actor, ActorContext
from robocog.keys import CONTROL
from blackboard import Event
from blackboard.innermodel import NodeType
from robocog.arm.experiment import (
    TARGET_PLATE_M,
    TARGET_TAG_IDS,
    event_to_pose,
    grasp_T_hand_tag,
    hand_tag_size,
    target_from_markers,
    target_T_markers,
)
from robocog.arm.grid import ArmGrid, ArmGridMissing, ArmPlanningError
from robocog.arm.grid_store import ArmGridRefused, ArmGridStore, LoadedArmGrid, grid_config
from robocog.geometry import Array, Mat4, invert_transform, make_transform, rot_axis
from robocog.arm.kinematics import ARM_JOINTS, ArmKinematics, IKResult, pose_error
from robocog.arm.motion import JointTrajectory, short_only_at_limits
from robocog.report import os_error_text
from robocog.scenario import Knowledge
from robocog.arm.calibration import CalibratingServo, CalibrationEstimate
from robocog.arm.ik_policy import ik_near
from robocog.arm.servo import ServoConfig, VisualServo
from robocog.arm.stow import compact_answer, compact_path, swing_tilt
from robocog.perception.roi import points_window, square_corners
from robocog.perception.tag_depth import refine_with_depth
from robocog.perception.tags import BLACK_FRACTION, HAND_TAG_ID, detect_tags

FREESPACE_NODE = "freespace_arm"
ARM_EVENTS = ("arm_target", "arm_home", "arm_cancel", "arm_forget")
CAMERA_FRAME = "camera_optical_frame"
BASE_FRAME = "base_link"
HEAD_JOINTS = ("head_pan_joint", "head_tilt_joint")
IMAGE_WAIT_S = 0.5  # re-request a camera image not delivered within this (sim seconds)
BLIND_RETRY_S = 0.5  # a blank (black) image: wait this long, then ask again
BLIND_LEVEL = 8  # an image whose brightest pixel is below this is blank (camera blacked out)
BRANCH_SWITCH_MAX_RAD = 0.5  # a repeated reach ends on its learned branch only this near
LIMIT_MARGIN_RAD = 0.15  # an ``anywhere`` answer keeps this far from the joint limits if it can
STALL_S = 0.3  # joints still this long short of a goal near their limit count as settled
BLOCKED_RAD = 0.03  # a joint standing still this far short of its command at the settle timeout
BLOCKED_SETTLES = 2  # ... at this many settles in a row ends the reach: it is pressing on something
BRANCH_OFFERS = 3  # configurations on other IK branches an out-of-reach answer offers
SHORT_MEASUREMENTS = 2  # a direct reach the estimated arm stops short of, this many times in a
# row, ends "out of reach on this IK branch": after the first the hand is still where the
# open-loop move left it (``approach_up_m`` above); the second measures it where the estimate
# says it stops, so the caller is told how far off the hand really stands
BLOCKED = "blocked"  # how the reason of a reach ended so begins


@dataclass
class _Reach:
    """One reach in progress (see the module docstring for its phases)."""

    event: Event
    target: Mat4  # base_T_target as asked
    servo_on: bool
    learn: bool
    started_s: float
    deadline_s: float
    phase: str = "moving"  # moving -> settling -> measuring -> (moving ...) -> ended
    trajectory: JointTrajectory | None = None
    motion_start_s: float = 0.0
    goal_q: Array | None = None  # encoder targets of the current motion's end
    ik_q: Array | None = None  # the IK solution last sent
    correction: Mat4 | None = None
    servo: VisualServo | CalibratingServo | None = None
    target_markers: int = 0  # target markers the servo's target was seen with
    request_s: float | None = None
    request_q: Array | None = None  # the encoders when the last image was asked for
    settle_start_s: float = 0.0
    still_steps: int = 0
    stalled_steps: int = 0  # steps without joint motion (arrived or not)
    blocked: int = 0  # settles in a row that timed out with a joint held short (BLOCKED_RAD)
    short: int = 0  # measurements in a row after which the estimated arm stopped short
    k: Mat4 | None = None  # the IK target last sent (base_link)
    peeking: bool = False  # the motion under way turns the hand tag to the camera
    blind: bool = False  # the last image was blank: waiting to ask again
    retry_s: float | None = None  # when to ask again after a blank image
    iterations: int = 0
    first_seen: tuple[float, float] | None = None
    last_seen: tuple[float, float] | None = None
    look_at: list[float] = field(default_factory=list)
    home: bool = False  # an arm_home: no servo, no measurement
    direct: bool = False  # a ``direct`` reach: its servo steps never detour through the grid
    measure: bool = True  # False: the reach ends when the joints have settled

    @property
    def id(self) -> str:
        return self.event.id


def freespace_attributes(grid: ArmGrid, path: Path) -> dict[str, Any]:
    """The ``freespace_arm`` node's attributes: covered cell centres and the cell graph."""
    cells = grid.covered_cells
    row = np.full(len(grid.centers), -1, dtype=np.int64)
    row[cells] = np.arange(len(cells))
    pairs = row[grid.config_cell[grid.edges]] if len(grid.edges) else np.zeros((0, 2), np.int64)
    pairs = np.sort(pairs.reshape(-1, 2), axis=1)
    pairs = np.unique(pairs[pairs[:, 0] != pairs[:, 1]], axis=0)
    stats = grid.stats()
    return {
        "nodes": grid.centers[cells],
        "edges": pairs.astype(np.int64),
        "resolution": grid.config.resolution,
        "coverage": round(float(stats["coverage"]), 4),
        "cells": int(stats["cells"]),
        "configurations": int(stats["configurations"]),
        "corrections": len(grid.corrections),
        "build_time_s": round(float(stats["build_time_s"]), 3),
        "file": str(path),
    }


class ArmActor(Actor):
    name = "arm"
    stage = CONTROL
    writes = ("cmd/joints/arm", "arm/*", "attr/freespace_arm/*")
    reads = ("joints/state", "head/status", "camera/image", "node/*", "tf/*")

    def __init__(
        self,
        scenario: Knowledge,
        urdf_path: str | Path,
        data_dir: str | Path,
        *,
        build_missing: bool = True,
    ):
        self.spec = scenario.arm
        self.build_missing = build_missing
        self.missing: str | None = None  # why there is no grid, when none was built
        self.rate_hz = self.spec.rate_hz
        self.urdf_path = Path(urdf_path)
        self.kin = ArmKinematics(self.urdf_path)
        self.store = ArmGridStore(self.kin, grid_config(self.spec.grid), data_dir)
        self.servo_config = ServoConfig(
            tol_m=self.spec.servo.tol_m,
            tol_rad=self.spec.servo.tol_rad,
            max_iterations=self.spec.servo.max_iterations,
            gain=self.spec.servo.gain,
            update=self.spec.servo.update,
        )
        self._calibration: CalibrationEstimate | None = None  # learned, when learning is on
        self.grasp_T_tag = grasp_T_hand_tag(self.urdf_path)
        self.tag_T_grasp = invert_transform(self.grasp_T_tag)
        self.target_T_markers = target_T_markers(self.urdf_path)
        self.tag_sizes = {
            HAND_TAG_ID: hand_tag_size(self.urdf_path),
            **{tag: TARGET_PLATE_M * BLACK_FRACTION for tag in TARGET_TAG_IDS},
        }
        self.grid: ArmGrid | None = None
        self.grid_origin: str | None = None
        self.grid_load_s = 0.0
        self.refused: str | None = None
        self.save_failure: dict[str, str] | None = None  # the grid could not be saved at the end
        self.counters = {"reaches": 0, "succeeded": 0, "failed": 0, "ik_misses": 0,
                         "hand_not_seen": 0, "target_not_seen": 0, "images": 0,
                         "depth_refusals": 0, "peeks": 0, "blind_images": 0,
                         "window_images": 0, "window_misses": 0, "blocked": 0}
        self.detect_ms: list[float] = []
        self.plan_ms: list[float] = []
        self._reach: _Reach | None = None
        self._events: Any = None
        self._dirty = False
        self._last_q: Array | None = None
        self._learned_q: dict[int, Array] = {}  # grid cell -> where its correction ended
        self._anywhere_q: dict[tuple[float, ...], Array] = {}  # pose -> its ``anywhere`` answer
        self._last_correction: Mat4 | None = None  # of the last successful servoed reach
        self._obstacles: list[tuple[Array, Array]] | None = None  # of the current reach
        # the image window (perception/roi.py): the hand tag as last seen minus where the
        # commanded configuration's nominal FK put it (base_link, m), and the camera's K
        self._hand_offset = np.zeros(3)
        self._camera_K: Array | None = None

    # --- hooks ------------------------------------------------------------------------------

    def setup(self, ctx: ActorContext) -> None:
        self._events = ctx.bb.queue(ARM_EVENTS)
        if self.grid is None and self.refused is None:
            self._load_grid(ctx)
        if self.grid is not None:
            self._publish_grid(ctx)
        self._publish_state(ctx, None)

    def step(self, ctx: ActorContext) -> None:
        for event in self._events.drain():
            self._on_event(ctx, event)
        reach = self._reach
        if reach is None or self.grid is None:
            return
        joints = ctx.bb.get("joints/state", None)
        if joints is None:
            return
        q = np.array([joints[name] for name in ARM_JOINTS])
        if ctx.now > reach.deadline_s:
            self._finish(ctx, False, f"not reached within {reach.deadline_s - reach.started_s:g} s")
        elif reach.phase == "moving":
            self._move(ctx, reach, q)
        elif reach.phase == "settling":
            self._settle(ctx, reach, q, joints)
        elif reach.phase == "measuring":
            self._measure(ctx, reach, q)
        self._last_q = q

    def teardown(self, ctx: ActorContext) -> None:
        if self._events is not None:
            self._events.close()
        if self._dirty and self.grid is not None:
            try:
                self.store.save(self.grid)
                self._dirty = False
            except OSError as error:
                self.save_failure = {"file": str(self.store.path), "error": os_error_text(error)}
                ctx.log.error("arm_grid_save_failed", **self.save_failure)

    # --- the grid ---------------------------------------------------------------------------

    def _load_grid(self, ctx: ActorContext) -> None:
        began = time.perf_counter()
        last = [-1]

        def progress(stage: str, done: int, total: int) -> None:
            tenth = 10 * done // max(total, 1)
            if tenth != last[0]:
                last[0] = tenth
                ctx.log.info("arm_grid_building", stage=stage, done=done, total=total)

        try:
            if self.build_missing:
                loaded = self.store.load_or_build(progress)
            else:
                loaded = LoadedArmGrid(self.store.load(), self.store.path, "loaded", "")
        except ArmGridMissing:
            self.missing = (
                f"no arm grid at {self.store.path}: arm targets are refused; build it with "
                f"'python -m robocog armgrid build' (or run a scenario with an arm task)"
            )
            ctx.log.warning("arm_grid_missing", message=self.missing)
            return
        except ArmGridRefused as error:
            self._refuse(ctx, error)
            return
        self.grid = loaded.grid
        self.grid_origin = loaded.origin
        self.grid_load_s = time.perf_counter() - began
        ctx.log.info("arm_grid_" + loaded.origin, message=loaded.message or str(self.store.path))

    def _refuse(self, ctx: ActorContext, error: ArmGridRefused) -> None:
        self.refused = str(error)
        ctx.log.error("arm_grid_refused", file=str(self.store.path), error=self.refused)
        ctx.bb.set("arm/state", {"ready": False, "phase": "refused", "message": self.refused})
        ctx.request_stop(False, self.refused)

    def _publish_grid(self, ctx: ActorContext) -> None:
        assert self.grid is not None
        attributes = freespace_attributes(self.grid, self.store.path)
        if ctx.bb.has(f"node/{FREESPACE_NODE}"):
            ctx.bb.set_attributes(FREESPACE_NODE, attributes)
        else:
            ctx.bb.add_node(FREESPACE_NODE, NodeType.FREESPACE, BASE_FRAME, None, attributes)

    # --- events -----------------------------------------------------------------------------

    def _on_event(self, ctx: ActorContext, event: Event) -> None:
        if event.type == "arm_forget":
            self._learned_q.clear()
            self._calibration = None
            if self.grid is not None and self.grid.corrections:
                self.grid.corrections.clear()
                self._dirty = True
                ctx.bb.set_attribute(FREESPACE_NODE, "corrections", 0)
            return
        if self._reach is not None and event.type in ("arm_target", "arm_home", "arm_cancel"):
            self._finish(ctx, False, f"replaced by {event.type} {event.id}")
        if event.type == "arm_cancel":
            return
        if self.grid is None:
            reason = self.missing or self.refused or "the arm has no grid"
            self._answer(ctx, event, {"success": False, "reason": reason})
            return
        if event.type == "arm_home":
            self._start_home(ctx, event)
            return
        try:
            if event.data.get("frame", BASE_FRAME) != BASE_FRAME:
                raise ValueError(f"frame must be {BASE_FRAME!r}, got {event.data.get('frame')!r}")
            target = event_to_pose(event.data)
        except ValueError as error:
            self._answer(ctx, event, {"success": False, "reason": f"bad arm_target: {error}"})
            return
        self._start_reach(ctx, event, target)

    def _start_reach(self, ctx: ActorContext, event: Event, target: Mat4) -> None:
        data = event.data
        learn = bool(data.get("learn", self.spec.learn)) and self.spec.learn
        use_correction = bool(data.get("use_correction", learn)) and self.spec.learn
        timeout = float(data.get("timeout_s", self.spec.servo.timeout_s))
        reach = _Reach(
            event=event,
            target=target,
            servo_on=bool(data.get("servo", True)),
            learn=learn,
            started_s=ctx.now,
            deadline_s=ctx.now + timeout,
        )
        self._reach = reach
        self.counters["reaches"] += 1
        assert self.grid is not None
        reach.measure = bool(data.get("measure", True))
        reach.direct = bool(data.get("direct"))
        self._obstacles = _boxes(data.get("obstacles"))
        if data.get("keep_correction") and self._last_correction is not None:
            reach.correction = self._last_correction.copy()
        else:
            reach.correction = self.grid.correction_for(target) if use_correction else None
        first_k = target if reach.correction is None else target @ reach.correction
        rise = float(data.get("approach_up_m", 0.0) or 0.0)
        if rise > 0.0 and reach.servo_on and reach.measure:
            # the open-loop move ends this far above (base_link z): its error, centimetres
            # before the first measurement, is then not spent on what stands below the target
            first_k = first_k.copy()
            first_k[2, 3] += rise
        q_now = self._joint_reading(ctx)
        began = time.perf_counter()
        if data.get("line"):
            path = self._line(q_now, first_k, data.get("inside_m"))
        elif data.get("direct"):
            seeds = _configurations(data.get("seed_q"))
            if data.get("seed_q") is not None and seeds is None:
                self._finish(ctx, False, f"seed_q must be {len(ARM_JOINTS)} finite joint angles "
                             "(rad), or a list of such")
                return
            if seeds is not None:
                path = self._branch_move(q_now, first_k, seeds)
            elif data.get("anywhere") and data.get("inside_m") is not None:
                path = self._compact(q_now, first_k, float(data["inside_m"]),
                                     float(data.get("max_footprint_m", data["inside_m"])))
            else:
                path = self._direct(q_now, first_k, anywhere=bool(data.get("anywhere")),
                                upright=bool(data.get("upright")))
        else:
            path = self._plan(q_now, first_k)
        self.plan_ms.append((time.perf_counter() - began) * 1e3)
        if path is None:
            self._finish(ctx, False, "no collision-free path to the target")
            return
        configs, final = path
        if reach.correction is not None:
            configs, final = self._repeat_branch(target, first_k, configs, final)
        if not final.success:
            self.counters["ik_misses"] += 1
        reach.ik_q = final.q
        reach.k = first_k
        self._start_motion(ctx, reach, configs, float(data.get("speed_scale", 1.0) or 1.0))

    def _repeat_branch(
        self, target: Mat4, first_k: Mat4, configs: Array, final: IKResult
    ) -> tuple[Array, IKResult]:
        """End a repeated reach on the IK branch its correction was learned on.

        The arm is redundant: the grid's last IK step may put the elbow elsewhere than last
        time, and there the arm's error, hence the right correction, is another. When the
        configuration a remembered correction ended on is known (this run only), the last
        IK step starts from it instead, if that is a free motion from the grid path (clear of
        the reach's obstacles) and no joint travels farther than BRANCH_SWITCH_MAX_RAD.
        """
        assert self.grid is not None
        cell = self.grid.nearest_cell(target[:3, 3])
        seed = self._learned_q.get(cell) if cell is not None else None
        if seed is None:
            return configs, final
        again = self.kin.ik(first_k, q_init=seed, random_restarts=0, collision_free=True)
        start = configs[-2] if len(configs) > 1 else configs[-1]
        if again.success and _other_branch(again.q, final.q):
            # another branch altogether (the place, reached with the object on the branch of
            # the least-leaning turn, taught this cell a configuration 4 rad away): swinging
            # there swept the fingers across the counter and knocked the cup over
            return configs, final
        if not again.success or not self.kin.motion_free(
            start, again.q, self.store.config.check_step_rad, self._obstacles
        ):  # the way to that branch keeps clear of the reach's table too
            return configs, final
        return np.vstack([configs[:-1], again.q]), again

    def _start_home(self, ctx: ActorContext, event: Event) -> None:
        reach = _Reach(event, self.kin.fk(self.kin.home), False, False, ctx.now, ctx.now + 30.0)
        reach.home = True
        self._reach = reach
        q_now = self._joint_reading(ctx)
        reach.ik_q = self.kin.home.copy()
        self._start_motion(ctx, reach, np.vstack([q_now, self.kin.home]))

    # --- phases -----------------------------------------------------------------------------

    def _start_motion(self, ctx: ActorContext, reach: _Reach, configs: Array,
                      speed_scale: float = 1.0) -> None:
        scale = min(1.0, max(0.1, speed_scale))
        reach.trajectory = JointTrajectory.through(configs, self.spec.max_joint_speed * scale)
        reach.motion_start_s = ctx.now
        reach.goal_q = np.asarray(configs[-1], dtype=float).copy()
        reach.phase = "moving"
        self._move(ctx, reach, configs[0])

    def _move(self, ctx: ActorContext, reach: _Reach, q: Array) -> None:
        assert reach.trajectory is not None
        elapsed = ctx.now - reach.motion_start_s
        command = reach.trajectory.at(elapsed)
        self._command(ctx, command)
        if elapsed >= reach.trajectory.duration_s:
            reach.phase = "settling"
            reach.settle_start_s = ctx.now
            reach.still_steps = 0
            reach.stalled_steps = 0
        self._publish_state(ctx, reach, q)

    def _settle(self, ctx: ActorContext, reach: _Reach, q: Array, joints: dict[str, float]) -> None:
        assert reach.goal_q is not None
        spec = self.spec
        arrived = np.max(np.abs(q - reach.goal_q)) <= spec.settle_rad
        moving = self._last_q is not None and (
            np.max(np.abs(q - self._last_q)) > spec.settle_velocity * ctx.dt
        )
        reach.still_steps = reach.still_steps + 1 if arrived and not moving else 0
        reach.stalled_steps = reach.stalled_steps + 1 if not moving else 0
        settled = reach.still_steps >= 2 and (reach.home or self._head_settled(ctx, reach, joints))
        if not settled and self._stalled_at_limit(ctx, reach, q) and (
            reach.home or self._head_settled(ctx, reach, joints)
        ):
            # as near as the real arm gets: waiting out the timeout would change nothing
            ctx.log.info("arm_settled_at_limit", target_id=reach.id,
                         error_rad=round(float(np.max(np.abs(q - reach.goal_q))), 5))
            settled = True
        if not settled and ctx.now - reach.settle_start_s < spec.settle_timeout_s:
            return
        short = np.abs(q - reach.goal_q)
        held = bool(not settled and reach.stalled_steps * ctx.dt >= STALL_S and short.max() > BLOCKED_RAD)
        reach.blocked = reach.blocked + 1 if held else 0
        if not settled:
            ctx.log.warning("arm_settle_timeout", target_id=reach.id,
                            error_rad=round(float(short.max()), 5), held=held)
        if reach.blocked >= BLOCKED_SETTLES and not reach.home:
            # a contact holds the arm (a finger on the object's rim, the hand on the table):
            # the servo has no model of it, and pushing on for the rest of the reach's time
            # tipped the object or pressed on the counter; the caller backs off instead
            self.counters["blocked"] += 1
            joint = ARM_JOINTS[int(np.argmax(short))]
            self._finish(ctx, False, f"{BLOCKED}: {joint} held {short.max():.2f} rad short of "
                         f"its command at {reach.blocked} settles in a row (a contact)")
            return
        if reach.home:
            self._finish(ctx, True, "at home")
            return
        if not reach.measure:
            self._finish(ctx, True, "moved (not measured)")
            return
        self._request_image(ctx, reach)

    def _stalled_at_limit(self, ctx: ActorContext, reach: _Reach, q: Array) -> bool:
        """Whether the joints have stood still for STALL_S short of their goal only where the
        goal is within LIMIT_MARGIN_RAD of a joint limit: an encoder off toward that limit
        puts the goal beyond the real joint's stop, which it never reaches (every other
        shortfall is waited out, up to the settle timeout)."""
        assert reach.goal_q is not None
        return reach.stalled_steps * ctx.dt >= STALL_S and short_only_at_limits(
            q, reach.goal_q, self.kin.lower, self.kin.upper, self.spec.settle_rad,
            LIMIT_MARGIN_RAD)

    def _head_settled(self, ctx: ActorContext, reach: _Reach, joints: dict[str, float]) -> bool:
        """The head has taken up this reach's look-at point and stands still on it."""
        status = ctx.bb.get("head/status", None)
        if status is None:
            return True  # no head actor: nothing to wait for
        if [round(v, 6) for v in status["look_at"]] != [round(v, 6) for v in reach.look_at]:
            return False
        return (
            abs(joints["head_pan_joint"] - status["pan"]) <= self.spec.settle_rad
            and abs(joints["head_tilt_joint"] - status["tilt"]) <= self.spec.settle_rad
        )

    def _request_image(self, ctx: ActorContext, reach: _Reach, whole: bool = False) -> None:
        spec = self.spec
        request: dict[str, Any] = {
            "width": spec.camera_width, "height": spec.camera_height, "fov_deg": spec.camera_fov_deg
        }
        window = None if whole else self._window(ctx, reach)
        if window is not None:
            request["roi"] = list(window)
            self.counters["window_images"] += 1
        ctx.bb.post("camera_request", request, parent=reach.event)
        reach.request_s = ctx.now
        reach.request_q = self._joint_reading(ctx, clip=False)
        reach.phase = "measuring"
        self._publish_state(ctx, reach)

    def _measure(self, ctx: ActorContext, reach: _Reach, q: Array) -> None:
        assert reach.request_s is not None
        if reach.retry_s is not None:  # after a blank image: wait, then ask again
            if ctx.now < reach.retry_s - 1e-9:
                return
            reach.retry_s = None
            self._request_image(ctx, reach)
            return
        image = ctx.bb.get("camera/image", None)
        spec = self.spec
        fresh = (
            image is not None
            and image.stamp > reach.request_s
            and image.rgb.shape[:2] == (spec.camera_height, spec.camera_width)
        )
        if not fresh:
            if ctx.now - reach.request_s > IMAGE_WAIT_S:
                self._request_image(ctx, reach)
            return
        if int(image.rgb.max()) < BLIND_LEVEL:  # a blacked-out camera: wait and retry
            self.counters["blind_images"] += 1
            if not reach.blind:
                ctx.log.warning("arm_camera_blind", target_id=reach.id)
                ctx.bb.post("arm_camera_blind", {"target_id": reach.id}, parent=reach.event)
            reach.blind = True
            reach.retry_s = ctx.now + BLIND_RETRY_S
            return
        if reach.blind:
            reach.blind = False
            ctx.log.info("arm_camera_restored", target_id=reach.id)
            ctx.bb.post("arm_camera_restored", {"target_id": reach.id}, parent=reach.event)
        self.counters["images"] += 1
        began = time.perf_counter()
        found = self._see(image)
        self.detect_ms.append((time.perf_counter() - began) * 1e3)
        base_T_camera = ctx.bb.transform(BASE_FRAME, CAMERA_FRAME)
        hand = found.get(HAND_TAG_ID)
        if hand is None and image.roi is not None:  # not where expected: look at it all
            self.counters["window_misses"] += 1
            self._request_image(ctx, reach, whole=True)
            return
        if hand is None:
            self.counters["hand_not_seen"] += 1
            if not reach.peeking and self._peek(ctx, reach, q, base_T_camera):
                return
            self._finish(ctx, False, "hand tag not seen")
            return
        peeked, reach.peeking = reach.peeking, False
        seen_hand = base_T_camera @ hand @ self.tag_T_grasp
        if reach.ik_q is not None:
            self._camera_K = np.asarray(image.K, dtype=float)
            self._hand_offset = (base_T_camera @ hand)[:3, 3] - (
                self.kin.fk(reach.ik_q) @ self.grasp_T_tag)[:3, 3]
        markers = {i: base_T_camera @ found[i] for i in TARGET_TAG_IDS if i in found}
        if reach.servo is None or len(markers) > reach.target_markers:
            self._start_servo(reach, markers)
        assert reach.servo is not None and reach.ik_q is not None
        # the hand was seen where the encoders were, which is where it was sent unless it
        # stopped short (held by a contact, or still creeping at the settle timeout)
        stopped_short = reach.request_q is not None and (
            float(np.max(np.abs(reach.request_q - reach.ik_q))) > self.spec.settle_rad
        )
        q_seen = reach.request_q if stopped_short else None
        commanded = self.kin.fk(reach.ik_q if q_seen is None else q_seen)
        if not reach.servo_on:
            errors = pose_error(reach.servo.target, seen_hand)
            reach.iterations = 1
            reach.first_seen = reach.last_seen = errors
            self._post_measured(ctx, reach, errors, image.stamp, peeked)
            within = errors[0] <= self.servo_config.tol_m and errors[1] <= self.servo_config.tol_rad
            self._finish(ctx, within, "open loop" if within else "open loop: not within tolerance")
            return
        if isinstance(reach.servo, CalibratingServo):
            result = reach.servo.update(seen_hand, reach.ik_q, q_seen)
        else:
            result = reach.servo.update(seen_hand, commanded=commanded)
        reach.iterations += 1
        reach.last_seen = (result.trans_err, result.rot_err)
        if reach.iterations == 1 and not peeked:
            reach.first_seen = reach.last_seen  # the open-loop result of the grid move
        self._post_measured(ctx, reach, reach.last_seen, image.stamp, peeked)
        if result.done:
            self._finish(ctx, result.success, "reached" if result.success else
                         f"servo gave up after {reach.iterations} measurements")
            return
        short = getattr(reach.servo, "short", None)
        if short is not None and (short[0] > self.servo_config.tol_m or short[1] > self.servo_config.tol_rad):
            reach.short += 1
        else:
            reach.short = 0
        if reach.short >= SHORT_MEASUREMENTS:
            # a direct reach stays on its IK branch, and on it the estimated arm stops short
            # (a joint at its limit): sending it there anyway left the hand 8 cm off, measured
            # again and again; the caller stands elsewhere, or takes the other branch
            assert short is not None and isinstance(reach.servo, CalibratingServo)
            if reach.learn:  # it predicted the seen hand to millimetres: worth keeping
                self._calibration = reach.servo.estimate
            others = reach.servo.other_branches(q)[:BRANCH_OFFERS]
            self._finish(ctx, False, f"out of reach on this IK branch: the estimated hand stops "
                         f"{short[0] * 100:.1f} cm / {short[1]:.2f} rad from the target",
                         branch_q=[[round(float(v), 6) for v in other] for other in others] or None)
            return
        assert result.next_k is not None
        self._servo_motion(ctx, reach, q, result.next_k)

    def _window(self, ctx: ActorContext, reach: _Reach) -> tuple[int, int, int, int] | None:
        """Where in the image the hand tag (the commanded configuration's nominal FK, moved
        by the last measurement's offset) and the target's marker plates are expected,
        ``camera_roi_margin_m`` around them; None (the whole image) before the first
        measurement gave the camera's K, or when the margin is 0."""
        spec = self.spec
        if spec.camera_roi_margin_m <= 0.0 or self._camera_K is None or reach.ik_q is None:
            return None
        tag = self.kin.fk(reach.ik_q) @ self.grasp_T_tag
        tag[:3, 3] += self._hand_offset
        half_plate = 0.5 * self.tag_sizes[HAND_TAG_ID] / BLACK_FRACTION
        corners = [square_corners(tag, half_plate)]
        corners += [square_corners(reach.target @ marker, 0.5 * TARGET_PLATE_M)
                    for marker in self.target_T_markers.values()]
        camera_T_base = invert_transform(ctx.bb.transform(BASE_FRAME, CAMERA_FRAME))
        points = np.vstack(corners)
        camera_points = points @ camera_T_base[:3, :3].T + camera_T_base[:3, 3]
        return points_window(camera_points, self._camera_K, spec.camera_width,
                             spec.camera_height, spec.camera_roi_margin_m)

    def _see(self, image: Any) -> dict[int, Mat4]:
        """camera_T_tag of each tag found: corners by ``detect_tags`` (solvePnP), range and
        plane from the depth image (:func:`robocog.perception.tag_depth.refine_with_depth`) when it
        agrees, else the PnP pose. An image read out in a window is searched there only
        (its pixels, with K's principal point moved by the window's corner: the same rays)."""
        poses: dict[int, Mat4] = {}
        rgb, depth, K = image.rgb, image.depth_m, np.asarray(image.K, dtype=float)
        if image.roi is not None:
            u0, v0, u1, v1 = image.roi
            rgb = np.ascontiguousarray(rgb[v0:v1, u0:u1])
            depth = np.ascontiguousarray(depth[v0:v1, u0:u1])
            K = K.copy()
            K[0, 2] -= u0
            K[1, 2] -= v0
        for detection in detect_tags(rgb, K, None, self.tag_sizes):
            refined = refine_with_depth(detection.corners, depth, K, detection.camera_T_tag)
            if refined is None:
                self.counters["depth_refusals"] += 1
            poses[detection.id] = detection.camera_T_tag if refined is None else refined
        return poses

    def _start_servo(self, reach: _Reach, markers: dict[int, Mat4]) -> None:
        """(Re)start the servo on the target as seen: from its markers when they are in view
        (both: their midpoint and baseline; one: its pose), else the target as given (mapped
        through the InnerModel, like the hand).

        More markers seen after the first measurement (the hand, still far off, covered one)
        restart the servo on the better estimate, keeping the correction reached so far and
        the measurements left; with gain 1 that is the same loop continued on the new target.
        """
        target = target_from_markers(markers, self.target_T_markers)
        reach.target_markers = len(markers)
        if target is None:
            self.counters["target_not_seen"] += 1
            target = reach.target
        if self.servo_config.update == "model":
            # the calibration estimate carries over: only the target changes
            if isinstance(reach.servo, CalibratingServo):
                reach.servo.retarget(target)
                return
            prior = self._calibration if reach.correction is not None or reach.learn else None
            reach.servo = CalibratingServo(self.kin, self.servo_config, prior,
                                           BRANCH_SWITCH_MAX_RAD if reach.direct else None)
            assert reach.ik_q is not None and self.grid is not None
            cell = self.grid.nearest_cell(target[:3, 3])
            seeds = list(self.grid.cell_configs(cell)) if cell is not None else []
            reach.servo.start(target, reach.ik_q, seeds)
            return
        correction = reach.correction if reach.servo is None else reach.servo.correction
        left = max(1, self.servo_config.max_iterations - reach.iterations)
        reach.servo = VisualServo(replace(self.servo_config, max_iterations=left))
        reach.servo.start(target, correction)

    def _peek(self, ctx: ActorContext, reach: _Reach, q: Array, base_T_camera: Mat4) -> bool:
        """The hand tag is not in the image (turned away, or hidden): turn the hand, about
        its grasp point, so that the IK target's tag faces the camera, and measure there.

        Any pose the arm was sent to serves the servo, which measures the error against what
        was commanded; the next correction then heads for the target again. False when no
        collision-free motion there exists.
        """
        assert reach.k is not None and reach.ik_q is not None and reach.goal_q is not None
        tag = reach.k @ self.grasp_T_tag
        to_camera = base_T_camera[:3, 3] - tag[:3, 3]
        to_camera /= np.linalg.norm(to_camera)
        axis = np.cross(tag[:3, 2], to_camera)
        sine = float(np.linalg.norm(axis))
        if sine < 1e-6:
            return False
        turn = rot_axis(axis / sine, math.atan2(sine, float(tag[:3, 2] @ to_camera)))
        k = make_transform(turn @ reach.k[:3, :3], reach.k[:3, 3])
        solution = self._ik_near(k, reach.ik_q)
        if solution is None or not self.kin.motion_free(
            q, solution.q, self.store.config.check_step_rad
        ):
            return False
        self.counters["peeks"] += 1
        reach.peeking = True
        reach.ik_q = solution.q
        self._start_motion(ctx, reach, np.vstack([reach.goal_q, solution.q]))
        return True

    def _servo_motion(self, ctx: ActorContext, reach: _Reach, q: Array, k: Mat4) -> None:
        """Send the servo's next IK target: solved near the current configuration."""
        assert reach.ik_q is not None and reach.goal_q is not None
        seed = reach.ik_q
        if isinstance(reach.servo, CalibratingServo) and reach.servo.next_q is not None:
            seed = reach.servo.next_q  # k is its nominal FK: IK from there returns it
        solution = self._ik_near(k, seed)
        if reach.direct and solution is not None and _other_branch(solution.q, q):
            # a grasp's servo step is centimetres: one that swings a joint round (3.7 rad,
            # the servo's seed on another branch) dipped the fingers 20 cm onto the counter,
            # below the table the check lowers for the last centimetres; the nearest branch
            # to where the arm stands, or none
            solution = self._ik_near(k, q)
            if solution is not None and _other_branch(solution.q, q):
                solution = None
        if solution is None:
            self._finish(ctx, False, "no collision-free IK solution for the corrected target")
            return
        if not solution.success:
            self.counters["ik_misses"] += 1
        configs = np.vstack([reach.goal_q, solution.q])
        if not self.kin.motion_free(q, solution.q, self.store.config.check_step_rad, self._obstacles):
            if reach.direct:
                # a grasp's short servoed move: a detour through the grid (checked against
                # the table lowered by the caller's margin) swept the fingers along the
                # counter and knocked the cup over; the caller re-places the base instead
                self._finish(ctx, False, "the corrected target is blocked")
                return
            path = self._plan(q, k)
            if path is None:
                self._finish(ctx, False, "the corrected target is blocked")
                return
            configs, solution = path
        reach.ik_q = solution.q
        reach.k = k
        self._start_motion(ctx, reach, configs)

    # --- planning helpers ---------------------------------------------------------------------

    def _plan(self, q: Array, target: Mat4) -> tuple[Array, IKResult] | None:
        """Configurations from ``q`` to ``target`` through the grid, or by a straight motion
        to an IK solution near ``q`` when the grid has none; None when neither exists."""
        assert self.grid is not None
        try:
            path = self.grid.plan(q, target, self._obstacles)
            return path.configs, path.final
        except ArmPlanningError:
            pass
        solution = self._ik_near(target, q, anywhere=True)
        if solution is None or not self.kin.motion_free(
            q, solution.q, self.store.config.check_step_rad
        ):
            return None
        return np.vstack([q, solution.q]), solution

    def _direct(self, q: Array, target: Mat4, *, anywhere: bool = False,
                upright: bool = False) -> tuple[Array, IKResult] | None:
        """A straight joint motion from ``q`` to an IK solution of ``target`` near ``q`` (the
        short moves of a grasp: no detour through the grid, no change of IK branch), or with
        ``anywhere`` to any exact solution whose straight motion is free (a pose the grid
        does not hold, such as the carrying pose)."""
        if anywhere and upright:
            return self._upright(q, target)
        if anywhere:
            key = _pose_key(target)
            known = self._anywhere_q.get(key)
            if known is not None and self.kin.motion_free(
                q, known, self.store.config.check_step_rad, self._obstacles
            ):
                # the answer this pose got last time: the same branch every time (a grasp
                # started from another branch of the ready pose met other arm errors than the
                # learned corrections were made for)
                error = pose_error(self.kin.fk(known), target)
                return np.vstack([q, known]), IKResult(known.copy(), True, error[0], error[1], 0)
            fallback = None
            for seed in range(6):
                # not seeded from q: the same pose gets the same configuration every time
                solution = self.kin.ik(target, random_restarts=15, collision_free=True,
                                       rng=np.random.default_rng(seed),
                                       extra_obstacles=self._obstacles)
                if solution.success and self.kin.motion_free(
                    q, solution.q, self.store.config.check_step_rad, self._obstacles
                ):
                    # an answer at a joint limit is out of the real arm's reach when its
                    # encoder is off toward the limit: it never settles (a 2 s timeout)
                    margin = float(np.min(np.minimum(solution.q - self.kin.lower,
                                                     self.kin.upper - solution.q)))
                    if margin >= LIMIT_MARGIN_RAD:
                        self._anywhere_q[key] = solution.q.copy()
                        return np.vstack([q, solution.q]), solution
                    fallback = fallback or (np.vstack([q, solution.q]), solution)
            if fallback is not None:
                self._anywhere_q[key] = fallback[1].q.copy()
            return fallback
        solution = self._ik_near(target, q)
        if solution is None or not self.kin.motion_free(
            q, solution.q, self.store.config.check_step_rad
        ):
            return None
        return np.vstack([q, solution.q]), solution

    def _branch_move(self, q: Array, target: Mat4, seeds: Array) -> tuple[Array, IKResult] | None:
        """A direct reach's ``seed_q``: a straight joint motion from ``q`` to the IK answer of
        ``target`` nearest one of ``seeds`` (N, 7) (other IK branches, which the servo found
        for the estimated arm), the first whose motion is free of the reach's obstacles all
        the way; None when none is."""
        for seed in seeds:
            solution = self.kin.ik(target, q_init=self.kin.clip(seed), random_restarts=0,
                                   collision_free=True, extra_obstacles=self._obstacles)
            if solution.success and self.kin.motion_free(
                q, solution.q, self.store.config.check_step_rad, self._obstacles
            ):
                return np.vstack([q, solution.q]), solution
        return None

    def _upright(self, q: Array, target: Mat4) -> tuple[Array, IKResult] | None:
        """``anywhere`` with a held object: of the answers (the remembered one and 6 seeded
        restarts) with a free straight motion from ``q``, the one that leans the hand least
        on the way (:func:`robocog.arm.stow.swing_tilt`), preferring those away from the
        joint limits; remembered for the pose."""
        key = _pose_key(target)
        step = self.store.config.check_step_rad
        candidates = [] if key not in self._anywhere_q else [self._anywhere_q[key]]
        for seed in range(6):
            solution = self.kin.ik(target, random_restarts=15, collision_free=True,
                                   rng=np.random.default_rng(seed),
                                   extra_obstacles=self._obstacles)
            if solution.success:
                candidates.append(solution.q)
        best: tuple[tuple[bool, float], Array] | None = None
        for answer in candidates:
            if not self.kin.motion_free(q, answer, step, self._obstacles):
                continue
            margin = float(np.min(np.minimum(answer - self.kin.lower, self.kin.upper - answer)))
            rank = (margin < LIMIT_MARGIN_RAD, swing_tilt(self.kin, q, answer))
            if best is None or rank < best[0]:
                best = (rank, answer)
        if best is None:
            return None
        self._anywhere_q[key] = best[1].copy()
        error = pose_error(self.kin.fk(best[1]), target)
        return np.vstack([q, best[1]]), IKResult(best[1].copy(), True, error[0], error[1], 0)

    def _compact(self, q: Array, target: Mat4, inside_m: float,
                 max_footprint_m: float) -> tuple[Array, IKResult] | None:
        """A straight joint motion to an IK answer of ``target`` pulled inside ``inside_m``
        (:func:`robocog.arm.stow.compact_answer`); for an empty hand. None when none."""
        end = compact_answer(self.kin, q, target, inside_m, max_footprint_m, LIMIT_MARGIN_RAD,
                             self._obstacles, self.store.config.check_step_rad)
        if end is None:
            return None
        error = pose_error(self.kin.fk(end), target)
        return np.vstack([q, end]), IKResult(end, True, error[0], error[1], 0)

    def _line(self, q: Array, target: Mat4, inside_m: Any) -> tuple[Array, IKResult] | None:
        """The hand along a straight line to ``target``, its back up, in short IK steps from
        ``q``, the arm pulled inside ``inside_m`` of the base's axis (None: not pulled;
        :func:`robocog.arm.stow.compact_path`), every step a free motion; None when none."""
        radius = None if inside_m is None else float(inside_m)
        configs = compact_path(self.kin, q, [target], radius, self._obstacles)
        if configs is None or not all(
            self.kin.motion_free(a, b, self.store.config.check_step_rad, self._obstacles)
            for a, b in zip(configs[:-1], configs[1:])
        ):
            return None
        error = pose_error(self.kin.fk(configs[-1]), target)
        return configs, IKResult(configs[-1], True, error[0], error[1], 0)

    def _ik_near(self, target: Mat4, q_seed: Array, *, anywhere: bool = False) -> IKResult | None:
        """Collision-free IK for ``target`` near ``q_seed`` (:func:`robocog.arm.ik_policy.ik_near`),
        also clear of the current reach's ``obstacles``."""
        return ik_near(self.kin, target, q_seed, anywhere=anywhere, obstacles=self._obstacles)

    # --- output -----------------------------------------------------------------------------

    def _joint_reading(self, ctx: ActorContext, clip: bool = True) -> Array:
        joints = ctx.bb.get("joints/state", None) or {}
        q = np.array([joints.get(name, 0.0) for name in ARM_JOINTS])
        return self.kin.clip(q) if clip else q

    def _command(self, ctx: ActorContext, q: Array) -> None:
        ctx.bb.set("cmd/joints/arm", {name: float(v) for name, v in zip(ARM_JOINTS, q, strict=True)})

    def _look_at(self, reach: _Reach, hand: Array) -> list[float]:
        """Midway between the hand and the target, whose markers lie either side of it."""
        point = 0.5 * (hand + reach.target[:3, 3])  # the markers are either side of the target
        return [round(float(v), 6) for v in point]

    def _publish_state(self, ctx: ActorContext, reach: _Reach | None, q: Array | None = None) -> None:
        if reach is None:
            state: dict[str, Any] = {"ready": self.grid is not None, "phase": "idle",
                                     "target_id": None, "look_at": None}
            if self.missing is not None:
                state.update(phase="no_grid", message=self.missing)
            ctx.bb.set("arm/state", state)
            return
        if reach.phase == "moving" and q is not None and not reach.home:
            reach.look_at = self._look_at(reach, self.kin.fk(q)[:3, 3])
        elif not reach.look_at or reach.phase != "moving":
            reach.look_at = self._look_at(reach, reach.target[:3, 3])
        ctx.bb.set(
            "arm/state",
            {
                "ready": True,
                "phase": reach.phase,
                "target_id": reach.id,
                "look_at": None if reach.home else reach.look_at,
                "target": [round(float(v), 6) for v in reach.target[:3, 3]],
                "iterations": reach.iterations,
            },
        )

    def _post_measured(
        self,
        ctx: ActorContext,
        reach: _Reach,
        errors: tuple[float, float],
        stamp: float,
        peek: bool,
    ) -> None:
        ctx.bb.post(
            "arm_measured",
            {"target_id": reach.id, "iteration": reach.iterations, "seen_m": errors[0],
             "seen_rad": errors[1], "stamp": stamp, "peek": peek},
            parent=reach.event,
        )

    def _finish(self, ctx: ActorContext, success: bool, reason: str, **extra: Any) -> None:
        reach = self._reach
        assert reach is not None
        self._reach = None
        self.counters["succeeded" if success else "failed"] += 1
        learned = False
        if success and reach.servo is not None and reach.servo_on:
            self._last_correction = np.asarray(reach.servo.correction, dtype=float).copy()
        if success and reach.learn and reach.servo is not None and self.grid is not None:
            cell = self.grid.nearest_cell(reach.target[:3, 3])
            if isinstance(reach.servo, CalibratingServo):
                self._calibration = reach.servo.estimate
            if cell is not None:
                self.grid.remember_correction(cell, reach.servo.correction)
                if reach.ik_q is not None:
                    self._learned_q[cell] = reach.ik_q.copy()
                self._dirty = learned = True
                ctx.bb.set_attribute(FREESPACE_NODE, "corrections", len(self.grid.corrections))
        result = {
            "success": success,
            "reason": reason,
            "iterations": reach.iterations,
            "seen_m": None if reach.last_seen is None else reach.last_seen[0],
            "seen_rad": None if reach.last_seen is None else reach.last_seen[1],
            "open_seen_m": None if reach.first_seen is None else reach.first_seen[0],
            "open_seen_rad": None if reach.first_seen is None else reach.first_seen[1],
            "time_s": round(ctx.now - reach.started_s, 6),
            "target_markers": reach.target_markers,
            "correction_used": reach.correction is not None,
            "learned": learned,
            **extra,
        }
        self._answer(ctx, reach.event, result)
        self._publish_state(ctx, None)

    def _answer(self, ctx: ActorContext, event: Event, result: dict[str, Any]) -> None:
        answer = {"target_id": event.id, **result}
        ctx.bb.set("arm/result", answer)
        ctx.bb.post("arm_result", answer, parent=event)

    # --- the report ---------------------------------------------------------------------------

    def report(self) -> dict[str, Any]:
        """The report's ``arm`` block, actor side: the grid and the arm's counters."""
        grid: dict[str, Any] = {"file": str(self.store.path), "origin": self.grid_origin,
                                "refused": self.refused, "unsaved": self.save_failure}
        if self.grid is not None:
            stats = self.grid.stats()
            grid.update(
                {
                    "resolution_m": self.grid.config.resolution,
                    "cells": int(stats["cells"]),
                    "covered_cells": int(stats["covered_cells"]),
                    "coverage": round(float(stats["coverage"]), 4),
                    "configurations": int(stats["configurations"]),
                    "edges": int(stats["edges"]),
                    "components": int(stats["components"]),
                    "build_time_s": round(float(stats["build_time_s"]), 3),
                    "corrections": len(self.grid.corrections),
                }
            )
        plan = np.asarray(self.plan_ms) if self.plan_ms else None
        return {
            "grid": grid,
            **self.counters,
            "plan_ms_p50": None if plan is None else round(float(np.percentile(plan, 50)), 3),
            "detect_ms_p50": (
                round(float(np.percentile(self.detect_ms, 50)), 3) if self.detect_ms else None
            ),
            "grid_load_s": round(self.grid_load_s, 3),
        }


def _pose_key(target: Mat4) -> tuple[float, ...]:
    """A pose (4x4) as a hashable key, to the millimetre and milliradian."""
    return tuple(np.round(np.asarray(target)[:3, :4], 3).ravel().tolist())


def _other_branch(q: Array, other: Array) -> bool:
    """Whether some joint travels farther than BRANCH_SWITCH_MAX_RAD between two
    configurations: the arm swings round onto another IK branch, not a small step."""
    return float(np.abs(q - other).max()) > BRANCH_SWITCH_MAX_RAD


def _configurations(data: Any) -> Array | None:
    """``seed_q`` of an ``arm_target``: 7 finite joint angles (rad) or a list of such, as
    (N, 7); else None."""
    if data is None:
        return None
    try:
        q = np.atleast_2d(np.asarray(data, dtype=float))
    except (TypeError, ValueError):
        return None
    ok = q.ndim == 2 and q.shape[0] >= 1 and q.shape[1] == len(ARM_JOINTS) and np.all(np.isfinite(q))
    return q if ok else None


def _boxes(data: Any) -> list[tuple[Array, Array]] | None:
    """``obstacles`` of an ``arm_target``: [[cx, cy, cz, sx, sy, sz], ...] axis-aligned boxes in
    base_link (m), e.g. the table under the object; None when absent or malformed."""
    if not data:
        return None
    try:
        boxes = [(np.asarray(b[:3], dtype=float), np.asarray(b[3:6], dtype=float)) for b in data]
    except (TypeError, ValueError, IndexError):
        return None
    return [b for b in boxes if b[0].shape == (3,) and b[1].shape == (3,) and np.all(b[1] > 0)] or None


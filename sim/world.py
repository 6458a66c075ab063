"""The simulated world in pybullet (the ``sim/`` package is the only one that imports it).

:class:`SimWorld` builds the world a :class:`~robocog.scenario.Scenario` describes (floor,
map walls, unmodeled boxes, walking people, wall AprilTags and the robot from its URDF) and
offers what a robot driver offers: a base velocity command, joint position targets,
odometry, a 2D laser scan, a head camera image and joint states. Separately, and only for
the evaluator, it tells the ground truth. It knows nothing of the blackboard or of asyncio:
the ``sim`` actor wraps it, so it can be tested and timed on its own.

Shaped by three choices:

* Lockstep. Nothing happens between calls: :meth:`SimWorld.step` advances physics by whole
  steps of ``1 / sim.physics_hz`` seconds and everything time-driven (base velocity ramp,
  people, contact bookkeeping) runs inside those steps, so a run is deterministic for a seed.
* A physical base driven kinematically. Each physics step the base's velocity is *reset* to
  a set point that ramps toward the command (robot frame -> world frame), roll and pitch
  rates zeroed. The base has zero friction with the floor, so nothing but obstacles opposes
  it; it is a real body, so contacts are real: the solver stops it at a wall, and the set
  point loses its component into whatever it touches, as a stalled drive would. It cannot
  tip.
* One client per world. Every pybullet call names ``physicsClientId``, so several worlds
  (tests, batch runs) live in one process without seeing each other.

The class is assembled from parts, one module each, so none grows past a screenful of
concerns: :mod:`sim.people` (walking people), :mod:`sim.sensors` (odometry, laser,
camera), :mod:`sim.arm_errors` (the arm's injected calibration errors, the target
markers), :mod:`sim.truth` (contacts, true poses, clearance); constants and small helpers
are in :mod:`sim.scene`. This module builds the world and steps it.

Frames: world is x, y on the floor, z up; the robot frame is ``base_link`` (origin on the
floor at the base centre, x forward, y left). Units are SI: metres, radians, seconds.
"""

from __future__ import annotations

import math
import tempfile
from pathlib import Path
from types import TracebackType
from typing import Self

import numpy as np
import pybullet as pb
from numpy.typing import NDArray

from robocog.arm.experiment import ArmCalibration
from robocog.geometry import (
    Mat4,
    invert_transform,
    make_transform,
    rot_z,
)
from robocog.scenario import Scenario, resolve_asset
from robocog.perception.tags import BLACK_FRACTION, HAND_TAG_ID, write_tag_texture
from sim.arm_errors import ArmErrorsMixin
from sim.people import PeopleMixin
from sim.scene import (
    BASE_LINK,
    BOX_COLOUR,
    CAMERA_OPTICAL_FRAME,
    Colour,
    FLOOR,
    FLOOR_COLOUR,
    GRASP_FRAME,
    GRAVITY,
    HAND_TAG_LINK,
    JOINT_POSITION_GAIN,
    LASER_LINK,
    ROBOT_GROUP,
    TAG_QUAD,
    WALL_COLOUR,
    WORLD_GROUP,
    _ContactTracker,
    _Person,
    _matrix_to_quaternion,
    _pose_matrix,
    _quaternion_yaw,
    camera_intrinsics,
    wall_tag_pose,
)
from sim.sensors import SensorsMixin
from sim.truth import TruthMixin

Array = NDArray[np.float64]
__all__ = ["SimWorld", "camera_intrinsics", "wall_tag_pose"]  # the simulator's entry points
class SimWorld(PeopleMixin, SensorsMixin, ArmErrorsMixin, TruthMixin):
    """A pybullet world built from a scenario, stepped explicitly.

    scenario: the validated scenario; scenario_path: its file (assets such as the URDF are
    resolved relative to it, else to the bundled ``scenarios/`` folder). gui: open the
    pybullet GUI instead of DIRECT (one GUI per process). rng: the seeded generator all
    sensor noise draws from. asset_dir: where generated textures go (a private temporary
    folder, removed on :meth:`close`, when None).

    Use as a context manager, or call :meth:`close`.
    """

    def __init__(
        self,
        scenario: Scenario,
        scenario_path: str | Path,
        *,
        gui: bool = False,
        rng: np.random.Generator,
        asset_dir: Path | None = None,
    ) -> None:
        self.scenario = scenario
        self.robot_spec = scenario.robot
        self.rng = rng
        self.physics_dt = 1.0 / scenario.sim.physics_hz
        self._temporary: tempfile.TemporaryDirectory[str] | None = None
        if asset_dir is None:
            self._temporary = tempfile.TemporaryDirectory(prefix="robocog-sim-")
            asset_dir = Path(self._temporary.name)
        self.asset_dir = Path(asset_dir)
        self._client = pb.connect(pb.GUI if gui else pb.DIRECT)
        if self._client < 0:
            raise RuntimeError("could not connect to pybullet")
        self._steps = 0
        self._body_names: dict[int, str] = {}
        self._obstacles: list[int] = []  # bodies the robot may collide with (not the floor)
        self._people: list[_Person] = []
        self._command = np.zeros(3)  # (vx, vy, wz) requested, robot frame
        self._applied = np.zeros(3)  # (vx, vy, wz) applied after the ramp, robot frame
        self._contacts = _ContactTracker()
        self._blocking_normals: list[tuple[float, float]] = []  # world xy, unit, last step
        self._textures: dict[int, int] = {}
        self._commands: dict[str, float] = {}  # joint -> last target, as its encoder reads
        self._direction: dict[str, float] = {}  # arm joint -> sign of its last move (backlash)
        self._markers: dict[int, int] = {}  # target marker tag id -> body
        try:
            self._call(pb.setGravity, 0.0, 0.0, -GRAVITY)
            self._call(pb.setTimeStep, self.physics_dt)
            if gui:
                self._call(pb.configureDebugVisualizer, pb.COV_ENABLE_GUI, 0)
            self._build_floor()
            self._build_walls()
            self._build_boxes()
            self._build_people()
            self._build_wall_tags()
            self._urdf = resolve_asset(scenario_path, self.robot_spec.urdf)
            arm = scenario.arm
            self._calibration_seed = (
                scenario.seed if arm.calibration_seed is None else arm.calibration_seed
            )
            self.arm_calibration = ArmCalibration.draw(
                arm.level, self._calibration_seed, arm.backlash_rad
            )
            self._build_robot(self._robot_urdf(), self._start_pose())
        except Exception:
            self.close()
            raise
        self._odometry_pose = self.true_pose()
        self._laser_angles = self._make_laser_angles()
        self._laser_directions = np.column_stack(
            [
                np.cos(self._laser_angles),
                np.sin(self._laser_angles),
                np.zeros_like(self._laser_angles),
            ]
        )

    # ---- lifetime ---------------------------------------------------------------------

    def close(self) -> None:
        """Disconnect from pybullet and remove the temporary asset folder; idempotent."""
        if self._client >= 0:
            pb.disconnect(physicsClientId=self._client)
            self._client = -1
        if self._temporary is not None:
            self._temporary.cleanup()
            self._temporary = None

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        self.close()

    def _call(self, function, *args, **kwargs):  # type: ignore[no-untyped-def]
        """A pybullet call on this world's client."""
        return function(*args, **kwargs, physicsClientId=self._client)

    # ---- building ---------------------------------------------------------------------

    def _add_static(
        self,
        name: str,
        collision: int,
        visual: int,
        position: Array | tuple[float, ...],
        orientation: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0),
        obstacle: bool = True,
    ) -> int:
        body = self._call(
            pb.createMultiBody,
            baseMass=0.0,
            baseCollisionShapeIndex=collision,
            baseVisualShapeIndex=visual,
            basePosition=list(position),
            baseOrientation=list(orientation),
        )
        self._body_names[body] = name
        if collision >= 0:
            self._call(
                pb.setCollisionFilterGroupMask, body, -1, WORLD_GROUP, WORLD_GROUP | ROBOT_GROUP
            )
            if obstacle:
                self._obstacles.append(body)
        return body

    def _box(
        self, name: str, center: Array, half_extents: Array, yaw: float, colour: Colour
    ) -> int:
        collision = self._call(pb.createCollisionShape, pb.GEOM_BOX, halfExtents=list(half_extents))
        visual = self._call(
            pb.createVisualShape,
            pb.GEOM_BOX,
            halfExtents=list(half_extents),
            rgbaColor=list(colour),
        )
        return self._add_static(name, collision, visual, center, _quaternion_yaw(yaw))

    def _build_floor(self) -> None:
        collision = self._call(pb.createCollisionShape, pb.GEOM_PLANE)
        segments = self.scenario.map.array()
        low, high = (
            segments.reshape(-1, 2).min(axis=0) - 2.0,
            segments.reshape(-1, 2).max(axis=0) + 2.0,
        )
        half = np.append(0.5 * (high - low), 0.005)
        visual = self._call(
            pb.createVisualShape,
            pb.GEOM_BOX,
            halfExtents=list(half),
            visualFramePosition=[*(0.5 * (high + low)), -0.005],
            rgbaColor=list(FLOOR_COLOUR),
        )
        self._floor = self._add_static(FLOOR, collision, visual, (0.0, 0.0, 0.0), obstacle=False)

    def _build_walls(self) -> None:
        """Each map segment becomes a wall: wall_thickness x length x wall_height, centred on it."""
        spec = self.scenario.map
        for index, (x1, y1, x2, y2) in enumerate(spec.array()):
            length = math.hypot(x2 - x1, y2 - y1)
            center = np.array([0.5 * (x1 + x2), 0.5 * (y1 + y2), 0.5 * spec.wall_height])
            half = np.array([0.5 * length, 0.5 * spec.wall_thickness, 0.5 * spec.wall_height])
            self._box(f"wall_{index}", center, half, math.atan2(y2 - y1, x2 - x1), WALL_COLOUR)

    def _build_boxes(self) -> None:
        for index, box in enumerate(self.scenario.world.boxes):
            center = np.array([box.center[0], box.center[1], 0.5 * box.height])
            half = 0.5 * np.array([box.size[0], box.size[1], box.height])
            self._box(f"box_{index}", center, half, box.yaw, BOX_COLOUR)

    def _texture(self, tag_id: int) -> int:
        if tag_id not in self._textures:
            png = write_tag_texture(tag_id, self.asset_dir)
            self._textures[tag_id] = self._call(pb.loadTexture, str(png))
        return self._textures[tag_id]

    def _build_wall_tags(self) -> None:
        """Each tag is a visual-only textured quad (no collision: the laser sees the wall).

        ``TagSpec.size`` is the black square's side, the size pose estimation needs; the
        white-bordered plate drawn is ``size / BLACK_FRACTION`` across.
        """
        for tag in self.scenario.world.tags:
            plate = tag.size / BLACK_FRACTION
            visual = self._call(
                pb.createVisualShape,
                pb.GEOM_MESH,
                fileName=str(TAG_QUAD),
                meshScale=[plate, plate, 1.0],
                rgbaColor=[1.0, 1.0, 1.0, 1.0],
            )
            world_T_tag = wall_tag_pose(tag.position, tag.yaw)
            body = self._add_static(
                f"tag_{tag.id}",
                -1,
                visual,
                world_T_tag[:3, 3],
                _matrix_to_quaternion(world_T_tag[:3, :3]),
                obstacle=False,
            )
            self._call(pb.changeVisualShape, body, -1, textureUniqueId=self._texture(tag.id))

    def _start_pose(self) -> Mat4:
        x, y, yaw = self.robot_spec.start
        # z: where the base rests on bullet's contact margin
        return make_transform(rot_z(yaw), np.array([x, y, 0.001]))

    def _build_robot(self, urdf: Path, world_T_base: Mat4) -> None:
        """Load the URDF at ``world_T_base``: frictionless heavy base, joints held at zero."""
        if not urdf.is_file():
            raise FileNotFoundError(f"robot URDF not found: {urdf}")
        self.robot = self._call(
            pb.loadURDF,
            str(urdf),
            basePosition=world_T_base[:3, 3].tolist(),
            baseOrientation=_matrix_to_quaternion(world_T_base[:3, :3]),
            flags=pb.URDF_USE_INERTIA_FROM_FILE,
        )
        self._body_names[self.robot] = "robot"
        self._link_index = {BASE_LINK: -1}
        self.joint_names: list[str] = []  # movable joints, in URDF (pybullet index) order
        self._joint_index: dict[str, int] = {}
        self._joint_limits: dict[str, tuple[float, float, float, float]] = {}
        for index in range(self._call(pb.getNumJoints, self.robot)):
            info = self._call(pb.getJointInfo, self.robot, index)
            name, kind, link = info[1].decode(), info[2], info[12].decode()
            self._link_index[link] = index
            if kind != pb.JOINT_FIXED:
                self.joint_names.append(name)
                self._joint_index[name] = index
                self._joint_limits[name] = (info[8], info[9], info[10], info[11])
        for link in (LASER_LINK, CAMERA_OPTICAL_FRAME, GRASP_FRAME, HAND_TAG_LINK):
            if link not in self._link_index:
                raise ValueError(f"{urdf}: the simulator needs a link named {link!r}")
        for link in self._link_index.values():
            self._call(pb.setCollisionFilterGroupMask, self.robot, link, ROBOT_GROUP, WORLD_GROUP)
        self._call(
            pb.changeDynamics,
            self.robot,
            -1,
            lateralFriction=0.0,
            spinningFriction=0.0,
            rollingFriction=0.0,
            linearDamping=0.0,
            angularDamping=0.0,
            restitution=0.0,
        )
        base_info = self._call(pb.getDynamicsInfo, self.robot, -1)
        self._base_T_com = _pose_matrix(base_info[3], base_info[4])
        self._com_T_base = invert_transform(self._base_T_com)
        self._commands = {}
        self._direction = {name: 0.0 for name in self.arm_calibration.joints}
        self.set_joint_targets({name: 0.0 for name in self.joint_names})
        self._call(
            pb.changeVisualShape,
            self.robot,
            self._link_index[HAND_TAG_LINK],
            textureUniqueId=self._texture(HAND_TAG_ID),
            rgbaColor=[1.0, 1.0, 1.0, 1.0],
        )

    # ---- time -------------------------------------------------------------------------

    @property
    def time(self) -> float:
        """Simulated time since construction, seconds (whole physics steps)."""
        return self._steps * self.physics_dt

    def step(self, n_steps: int = 1) -> None:
        """Advance physics by ``n_steps`` steps of ``physics_dt`` seconds.

        In each step, in order: people walk (or wait), the base velocity ramps toward the
        command and is applied, bullet steps, and contacts are recorded.
        """
        for _ in range(n_steps):
            world_T_base = self._world_T_base()
            self._walk_people(world_T_base[:2, 3])
            self._drive_base(world_T_base)
            self._call(pb.stepSimulation)
            self._steps += 1
            self._record_contacts()

    # ---- base -------------------------------------------------------------------------

    def set_base_command(self, vx: float, vy: float, wz: float) -> None:
        """Request a base velocity in the robot frame: vx forward, vy left (m/s), wz (rad/s).

        Held until the next call. The linear speed is clamped to ``robot.max_speed`` (as a
        vector, keeping its direction) and the turn rate to ``robot.max_turn``; the applied
        velocity then ramps toward it at ``robot.max_accel`` / ``max_angular_accel``.
        """
        linear = np.array([vx, vy], dtype=float)
        speed = float(np.linalg.norm(linear))
        if speed > self.robot_spec.max_speed:
            linear *= self.robot_spec.max_speed / speed
        turn = float(np.clip(wz, -self.robot_spec.max_turn, self.robot_spec.max_turn))
        if not np.all(np.isfinite([*linear, turn])):
            raise ValueError(f"base command must be finite, got {(vx, vy, wz)}")
        self._command = np.array([linear[0], linear[1], turn])

    @property
    def applied_base_velocity(self) -> Array:
        """(vx, vy, wz) the base is being driven at after the ramp: robot frame, m/s, rad/s."""
        return self._applied.copy()

    def _drive_base(self, world_T_base: Mat4) -> None:
        """Ramp the base velocity one step toward the command and set it on the base.

        The applied velocity is a set point, like a drive's: it ramps toward the command at
        the acceleration limits. Where the robot touches an obstacle, the set point's
        component into the obstacle is removed (contact normals of the last step), as the
        obstacle would stall a real drive: the base then slides along a wall or rests
        against it, instead of being re-launched into it at full speed every step.
        Plain floats, not numpy: this runs every physics step.
        """
        dt = self.physics_dt
        vx, vy, wz = self._applied
        command_x, command_y, command_wz = self._command
        ax, ay = command_x - vx, command_y - vy
        change = math.hypot(ax, ay)
        limit = self.robot_spec.max_accel * dt
        if change > limit:
            ax, ay = ax * limit / change, ay * limit / change
        limit = self.robot_spec.max_angular_accel * dt
        wz += min(max(command_wz - wz, -limit), limit)
        cos, sin = world_T_base[0, 0], world_T_base[1, 0]
        norm = math.hypot(cos, sin)
        cos, sin = cos / norm, sin / norm
        world_x = cos * (vx + ax) - sin * (vy + ay)
        world_y = sin * (vx + ax) + cos * (vy + ay)
        for _ in range(2):  # twice, for corners touching two obstacles
            for normal_x, normal_y in self._blocking_normals:
                into = world_x * normal_x + world_y * normal_y
                if into < 0.0:
                    world_x, world_y = world_x - into * normal_x, world_y - into * normal_y
        self._applied[:] = (cos * world_x + sin * world_y, -sin * world_x + cos * world_y, wz)
        # pybullet sets the centre of mass's velocity: add omega x (base origin -> com)
        ox, oy = self._com_offset_world(world_T_base)
        vertical = self._call(pb.getBaseVelocity, self.robot)[0][2]
        self._call(
            pb.resetBaseVelocity,
            self.robot,
            [world_x - wz * oy, world_y + wz * ox, vertical],
            [0.0, 0.0, wz],
        )

    def _com_offset_world(self, world_T_base: Mat4) -> tuple[float, float]:
        """x, y of the vector from base_link's origin to the base's centre of mass, world."""
        offset = world_T_base[:2, :3] @ self._base_T_com[:3, 3]
        return float(offset[0]), float(offset[1])

    # ---- arm and head -----------------------------------------------------------------

    def set_joint_targets(self, targets: dict[str, float]) -> None:
        """Position targets (rad) for movable joints by name, as their encoders read.

        Each joint moves toward its target at no more than its URDF velocity limit and with
        no more than its effort limit; targets persist until replaced. An arm joint with a
        calibration error (:attr:`arm_calibration`) really goes to ``target + offset``, and
        with backlash its link stops half the dead band short in the direction it moved
        (its encoder, on the motor side, still reads ``target``). The true target is clipped
        to the URDF limits.
        """
        calibration = self.arm_calibration
        half_band = 0.5 * calibration.backlash_rad
        for name, target in targets.items():
            if name not in self._joint_index:
                raise KeyError(f"unknown joint {name!r}; movable joints are {self.joint_names}")
            target = float(target)
            previous = self._commands.get(name)
            if previous == target:
                continue  # held: nothing changes (a driver repeats its command every tick)
            self._commands[name] = target
            true_target = target
            if name in self._direction:
                if previous is not None and abs(target - previous) > 1e-12:
                    self._direction[name] = math.copysign(1.0, target - previous)
                true_target += calibration.offset_of(name) - self._direction[name] * half_band
            lower, upper, effort, velocity = self._joint_limits[name]
            if lower < upper:
                true_target = float(np.clip(true_target, lower, upper))
            self._call(
                pb.setJointMotorControl2,
                self.robot,
                self._joint_index[name],
                pb.POSITION_CONTROL,
                targetPosition=true_target,
                force=effort,
                maxVelocity=velocity,
                positionGain=JOINT_POSITION_GAIN,
            )

    def joint_states(self) -> dict[str, tuple[float, float]]:
        """Movable joints' (position rad, velocity rad/s) by name, as the encoders read them
        (an arm joint's reading is its true angle minus its calibration offset, plus half the
        backlash band in the direction it last moved)."""
        indices = [self._joint_index[name] for name in self.joint_names]
        states = self._call(pb.getJointStates, self.robot, indices)
        result = {}
        for name, state in zip(self.joint_names, states, strict=True):
            position = state[0]
            if name in self._direction:
                position += (
                    self._direction[name] * 0.5 * self.arm_calibration.backlash_rad
                    - self.arm_calibration.offset_of(name)
                )
            result[name] = (position, state[1])
        return result

"""The simulated world in pybullet: the one module of the project that imports pybullet.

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

Frames: world is x, y on the floor, z up; the robot frame is ``base_link`` (origin on the
floor at the base centre, x forward, y left). Units are SI: metres, radians, seconds.

Long: the scene, the people, the sensors, the arm's injected errors and the truth share one
pybullet client and one set of body ids; a split into parts was made but did not survive the
parallel changes of this turn (people that do not yield, faults, ROS-map walls) and is left
for a later change.
"""

from __future__ import annotations

import bisect
import itertools
import math
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import Self

import numpy as np
import pybullet as pb
from numpy.typing import NDArray

from robocog.arm.experiment import (
    TARGET_PLATE_M,
    TARGET_TAG_IDS,
    ArmCalibration,
    perturbed_urdf_text,
)
from robocog.geometry import (
    Mat4,
    invert_transform,
    make_transform,
    relative2,
    rot_z,
    wrap_angle,
)
from robocog.scenario import PersonSpec, Scenario, resolve_asset
from robocog.perception.tags import BLACK_FRACTION, HAND_TAG_ID, write_tag_texture
from sim.stepping import AdaptiveSteps, closing_speed, glide

Array = NDArray[np.float64]

GRAVITY = 9.81  # m/s^2
FLOOR = "floor"
TAG_QUAD = (
    Path(__file__).resolve().parent.parent / "scenarios" / "robots" / "meshes" / "tag_plate.obj"
)

# Collision filter groups. pybullet pairs two bodies when either one's group is in the
# other's mask. A ray is a group of its own: bullet's default, RAY_GROUP. Bullet's ray test
# skips a body whose mask lacks the ray's group *before* its narrow phase, while the mask
# passed to rayTestBatch only drops hits *after* it: so the robot's links leave RAY_GROUP out
# of their mask, and a scan cast from inside the robot never tests the robot's meshes (which
# it could not hit anyway; testing them cost two thirds of a scan).
RAY_GROUP = 0b0001
ROBOT_GROUP = 0b0010
# A ROS map's wall compounds: hit by the robot and by rays, never paired with each other
# -- bullet would test abutting walls every step.
WALL_GROUP = 0b0100
WORLD_GROUP = 0b1000
# The static scene's ray-only triangle mesh (see SimWorld._build_laser_proxy): in no mask but
# a ray's (pybullet pairs two bodies when *either* one's group is in the other's mask).
LASER_PROXY_GROUP = 0b10000
LASER_HITS = WORLD_GROUP | WALL_GROUP | LASER_PROXY_GROUP  # the hits a scan keeps
WORLD_MASK = RAY_GROUP | WORLD_GROUP | ROBOT_GROUP  # floor, map walls, boxes, people
WALL_MASK = RAY_GROUP | WORLD_GROUP | ROBOT_GROUP
ROBOT_MASK = WORLD_GROUP | WALL_GROUP  # never RAY_GROUP, see above

# Contact hysteresis on the signed distance of bullet's contact points (metres): a body
# starts touching at CONTACT_ON and stops only beyond CONTACT_OFF, so a base resting
# against a wall is one contact, not a chatter of them.
CONTACT_ON = 0.0
CONTACT_OFF = 0.005
# A contact is the robot's fault when, at the touch, the base's driven velocity toward the
# contact point (along the contact normal into the obstacle) exceeds this (m/s).
AT_FAULT_SPEED = 0.05

ROS_WALL_TILE_M = 2.0  # boxes are grouped into compounds tile by tile of this size
ROS_WALL_CHUNK = 16  # wall boxes per compound body (bigger compounds lose ray hits in pybullet)
ROS_WALL_LIFT_M = 0.1  # the walls' collision boxes start this high (see _build_floor)
TAG_STANDOFF = 0.001  # m, wall tags are drawn this far in front of their position (no z-fight)
PERSON_MARGIN = 0.05  # m, the gap a polite person keeps to the robot's footprint
# seconds a polite person waits for the robot before turning round (a robot that cannot make way,
# cornered between a wall, a box and them, kept one waiting 2 cm from the end of their walk
# for good in a 4 h soak: each waited for the other)
PERSON_TURN_BACK_S = 10.0
LINK_RADIUS = 0.05  # m, an arm link's half thickness beyond its frame origin
EXTENT_EVERY = 24  # physics steps between updates of the robot's horizontal extent
CLEARANCE_RANGE = 1.0  # m, min_clearance looks this far and reports it if nothing is closer

CAMERA_NEAR = 0.03  # m, camera clipping planes
CAMERA_FAR = 25.0

# Link names the simulator relies on (scenarios/robots/ursus.urdf)
BASE_LINK = "base_link"
LASER_LINK = "laser_link"
CAMERA_OPTICAL_FRAME = "camera_optical_frame"
GRASP_FRAME = "grasp_frame"
HAND_TAG_LINK = "hand_tag_link"
HAND_TAG_PLATE = 0.08  # m, side of the hand's tag plate in the URDF
JOINT_POSITION_GAIN = 1.0  # bullet's position-motor gain: a joint settles in a few steps
HIDDEN = (0.0, 0.0, -50.0)  # where the target marker waits, out of every view

Colour = tuple[float, float, float, float]
WALL_COLOUR: Colour = (0.80, 0.78, 0.72, 1.0)
BOX_COLOUR: Colour = (0.55, 0.38, 0.22, 1.0)
PERSON_COLOUR: Colour = (0.85, 0.45, 0.35, 1.0)
FLOOR_COLOUR: Colour = (0.45, 0.45, 0.47, 1.0)
TABLE_COLOUR: Colour = (0.62, 0.50, 0.36, 1.0)
FINGER_FRICTION = 1.2


@dataclass
class _Person:
    """A walking cylinder's state: arc length ``s`` along its polyline, walking direction."""

    body: int
    spec: PersonSpec
    path: list[tuple[float, float]]  # K vertices, metres, world
    cumulative: list[float]  # K arc lengths at the vertices, metres
    s: float = 0.0
    direction: float = 1.0
    pause_left: float = 0.0
    waiting: bool = False
    waited_s: float = 0.0  # how long it has been waiting for the robot, seconds

    @property
    def length(self) -> float:
        return self.cumulative[-1]

    def point_at(self, s: float) -> tuple[float, float]:
        """World (x, y) at arc length ``s`` (metres) along the path (plain floats: hot path)."""
        cumulative = self.cumulative
        index = min(max(bisect.bisect_right(cumulative, s) - 1, 0), len(cumulative) - 2)
        start, end = cumulative[index], cumulative[index + 1]
        t = (s - start) / (end - start) if end > start else 0.0
        (x1, y1), (x2, y2) = self.path[index], self.path[index + 1]
        return x1 + t * (x2 - x1), y1 + t * (y2 - y1)


@dataclass
class _ContactTracker:
    """Rising edges of robot contacts, with hysteresis (see CONTACT_ON / CONTACT_OFF)."""

    touching: set[int] = field(default_factory=set)
    pending: list[tuple[str, bool]] = field(default_factory=list)  # (body name, at fault)
    count: int = 0
    at_fault: int = 0
    """Rising edges where the base was driving into the contact faster than AT_FAULT_SPEED."""
    base_count: int = 0  # of those, contacts begun by the base itself (not the arm)
    links: list[str] = field(default_factory=list)  # the robot link of each pending contact


def _boxes_obj(boxes: Array, height: float | Array) -> str:
    """Wavefront OBJ text of boxes (B, 5: centre x, y, size x, y, yaw), floor to ``height``
    (metres, one for all or (B,))."""
    corners = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]], dtype=float) * 0.5
    lines: list[str] = []
    faces = [(1, 3, 2), (1, 4, 3), (5, 6, 7), (5, 7, 8), (1, 2, 6), (1, 6, 5),
             (2, 3, 7), (2, 7, 6), (3, 4, 8), (3, 8, 7), (4, 1, 5), (4, 5, 8)]
    heights = np.broadcast_to(np.asarray(height, dtype=float), (len(boxes),))
    for index, ((cx, cy, sx, sy, yaw), top) in enumerate(zip(boxes, heights, strict=True)):
        c, s = math.cos(yaw), math.sin(yaw)
        local = corners * np.array([sx, sy])
        xy = np.column_stack([cx + c * local[:, 0] - s * local[:, 1],
                              cy + s * local[:, 0] + c * local[:, 1]])
        for z in (0.0, top):
            lines.extend(f"v {x:.4f} {y:.4f} {z:.4f}" for x, y in xy)
        base = 8 * index
        lines.extend(f"f {a + base} {b + base} {c_ + base}" for a, b, c_ in faces)
    return "\n".join(lines) + "\n"


def _quaternion_yaw(yaw: float) -> tuple[float, float, float, float]:
    return (0.0, 0.0, math.sin(0.5 * yaw), math.cos(0.5 * yaw))


def _matrix_to_quaternion(rotation: Array) -> tuple[float, float, float, float]:
    """(x, y, z, w) of a 3x3 rotation matrix (Shepperd's method, numerically safe)."""
    m = rotation
    trace = m[0, 0] + m[1, 1] + m[2, 2]
    if trace > 0.0:
        s = 2.0 * math.sqrt(trace + 1.0)
        return ((m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, 0.25 * s)
    i = int(np.argmax(np.diag(m)))
    j, k = (i + 1) % 3, (i + 2) % 3
    s = 2.0 * math.sqrt(1.0 + m[i, i] - m[j, j] - m[k, k])
    q = [0.0, 0.0, 0.0, 0.0]
    q[i] = 0.25 * s
    q[j] = (m[j, i] + m[i, j]) / s
    q[k] = (m[k, i] + m[i, k]) / s
    q[3] = (m[k, j] - m[j, k]) / s
    return (q[0], q[1], q[2], q[3])


def _pose_matrix(position: tuple[float, ...], orientation: tuple[float, ...]) -> Mat4:
    """4x4 from a pybullet (position, quaternion xyzw) pair."""
    rotation = np.asarray(pb.getMatrixFromQuaternion(orientation)).reshape(3, 3)
    return make_transform(rotation, np.asarray(position))


def wall_tag_pose(position: tuple[float, float, float], yaw: float) -> Mat4:
    """world_T_tag of the wall tag a TagSpec describes: centre ``position``, facing ``yaw``.

    The tag's z is the horizontal facing direction, its y is world up (the tag stands
    upright) and its x = y cross z is to the right of a viewer facing the tag. The plate is
    drawn TAG_STANDOFF in front of ``position`` (so a tag placed on a wall's face is not
    lost in it), and this pose is the drawn one.
    """
    z_axis = np.array([math.cos(yaw), math.sin(yaw), 0.0])
    y_axis = np.array([0.0, 0.0, 1.0])
    centre = np.asarray(position, dtype=float) + TAG_STANDOFF * z_axis
    return make_transform(np.column_stack([np.cross(y_axis, z_axis), y_axis, z_axis]), centre)


def default_ray_threads() -> int:
    """Threads for a laser scan's rays: two where this process may use two cores or more.

    A sweep that runs a world per core passes 1 instead (``RunOptions.ray_threads``): there
    the second thread only adds CPU.
    """
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        cores = os.cpu_count() or 1
    return 2 if cores >= 2 else 1


def camera_intrinsics(width: int, height: int, fov_deg: float) -> Array:
    """The pinhole K (3x3, pixels) of :meth:`SimWorld.render_camera` at this size and fov.

    ``fov_deg`` is the *vertical* field of view (pybullet's convention); pixels are square,
    so ``fx = fy = (height / 2) / tan(fov / 2)``. The principal point is where pybullet's
    tiny renderer puts the optical axis in OpenCV pixel coordinates (integers at the
    points the rasteriser samples): ``cx = width / 2``, ``cy = height / 2 - 1``. The
    renderer samples each pixel at its corner, not its centre, and its flip to top-down rows
    shifts by one more row; both were measured by rendering edges at known sub-pixel
    positions (tests/test_sim_world.py checks it).

    The projection matrix that goes with it is ``pb.computeProjectionMatrixFOV(fov_deg,
    width / height, near, far)``: its [0, 0] element is ``2 fx / width`` and [1, 1] is
    ``2 fy / height``, with the axis through the image centre.
    """
    focal = 0.5 * height / math.tan(math.radians(fov_deg) / 2.0)
    return np.array([[focal, 0.0, width / 2.0], [0.0, focal, height / 2.0 - 1.0], [0.0, 0.0, 1.0]])


class SimWorld:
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
        ray_threads: int | None = None,
    ) -> None:
        self.scenario = scenario
        self.ray_threads = default_ray_threads() if ray_threads is None else max(1, ray_threads)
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
        self._command_floats = (0.0, 0.0, 0.0)  # the same two as plain floats (hot path)
        self._applied_floats = (0.0, 0.0, 0.0)
        self._contacts = _ContactTracker()
        self._blocking_normals: list[tuple[float, float]] = []  # world xy, unit, last step
        self._textures: dict[int, int] = {}
        self._commands: dict[str, float] = {}  # joint -> last target, as its encoder reads
        self._direction: dict[str, float] = {}  # arm joint -> sign of its last move (backlash)
        self._markers: dict[int, int] = {}  # target marker tag id -> body
        sim = scenario.sim
        self._stepper = AdaptiveSteps(
            self._client,
            -1,
            lambda: self._obstacles,
            self.physics_dt,
            max(1, round(sim.physics_hz / sim.driver_hz)) if sim.adaptive_steps else 1,
            closing_speed(
                self.robot_spec.max_speed,
                self.robot_spec.max_turn,
                (person.speed for person in scenario.world.people),
            ),
        )
        try:
            self._call(pb.setGravity, 0.0, 0.0, -GRAVITY)
            self._call(pb.setTimeStep, self.physics_dt)
            if gui:
                self._call(pb.configureDebugVisualizer, pb.COV_ENABLE_GUI, 0)
            self._build_floor()
            self._build_walls()
            self._build_boxes()
            self._build_laser_proxy()
            self._build_people()
            self._build_wall_tags()
            self._build_tables()
            self._objects: dict[str, int] = {}  # graspable objects (issue #10): name -> body
            self._build_objects()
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
        if visual < 0 <= collision:
            # pybullet's renderers draw a body without a visual shape by its collision shapes:
            # the laser proxy and the ROS walls' compounds then lay a second, white copy
            # over the walls the camera should see (z-fighting speckle, and more fill: a
            # 320 x 240 apartment render 36 -> 25 ms). Fully transparent, the renderer skips them
            self._call(pb.changeVisualShape, body, -1, rgbaColor=[0.0, 0.0, 0.0, 0.0])
        if collision >= 0:
            self._call(
                pb.setCollisionFilterGroupMask, body, -1, WORLD_GROUP, WORLD_MASK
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
        """The floor: an infinite plane; on a ROS map a thin box under the map instead.

        Bullet pairs every body whose bounding box overlaps another's before it looks at the
        collision masks, and a plane's box is infinite: with a building's walls in a hundred
        compound bodies that pairing cost 0.7 ms of every 0.8 ms physics step (warehouse). A
        finite floor under walls whose collision boxes start ROS_WALL_LIFT_M up overlaps none
        of them (the base, 0-0.3 m tall, still meets them, and so does the laser's plane).
        """
        segments = self.scenario.map.faces()
        low, high = (
            segments.reshape(-1, 2).min(axis=0) - 2.0,
            segments.reshape(-1, 2).max(axis=0) + 2.0,
        )
        half = np.append(0.5 * (high - low), 0.005)
        if self.scenario.map.occupancy is None:
            collision = self._call(pb.createCollisionShape, pb.GEOM_PLANE)
        else:
            collision = self._call(
                pb.createCollisionShape,
                pb.GEOM_BOX,
                halfExtents=list(half),
                collisionFramePosition=[*(0.5 * (high + low)), -0.005],
            )
        visual = self._call(
            pb.createVisualShape,
            pb.GEOM_BOX,
            halfExtents=list(half),
            visualFramePosition=[*(0.5 * (high + low)), -0.005],
            rgbaColor=list(FLOOR_COLOUR),
        )
        self._floor = self._add_static(FLOOR, collision, visual, (0.0, 0.0, 0.0), obstacle=False)

    def _build_walls(self) -> None:
        """Each map segment becomes a wall: wall_thickness x length x wall_height, centred on it.

        A ROS map's not-free cells (occupied and unknown) become walls too, merged into few
        boxes (``ros_wall_<i>``), so the laser sees the grid at its resolution.
        """
        spec = self.scenario.map
        for index, (x1, y1, x2, y2) in enumerate(spec.array()):
            length = math.hypot(x2 - x1, y2 - y1)
            center = np.array([0.5 * (x1 + x2), 0.5 * (y1 + y2), 0.5 * spec.wall_height])
            half = np.array([0.5 * length, 0.5 * spec.wall_thickness, 0.5 * spec.wall_height])
            self._box(f"wall_{index}", center, half, math.atan2(y2 - y1, x2 - x1), WALL_COLOUR)
        if spec.occupancy is not None:
            self._build_ros_walls(spec.occupancy.wall_boxes(), spec.wall_height)

    def _build_ros_walls(self, boxes: Array, height: float) -> None:
        """The ROS map's wall boxes (B, 5: centre x, y, size x, y, yaw) as a few compound
        bodies (``ros_walls_<k>``) of up to ROS_WALL_CHUNK boxes each: a thousand separate
        static bodies make bullet walk a thousand-odd abutting pairs every step, a compound
        keeps its children in its own tree."""
        tile = np.floor(boxes[:, 0:2] / ROS_WALL_TILE_M).astype(int)
        boxes = boxes[np.lexsort((tile[:, 1], tile[:, 0]))]  # neighbours share a compound
        for index in range(0, boxes.shape[0], ROS_WALL_CHUNK):
            chunk = boxes[index : index + ROS_WALL_CHUNK]
            halves = [[0.5 * sx, 0.5 * sy, 0.5 * (height - ROS_WALL_LIFT_M)]
                      for _, _, sx, sy, _ in chunk]  # fmt: skip
            positions = [[cx, cy, 0.5 * (height + ROS_WALL_LIFT_M)] for cx, cy, _, _, _ in chunk]
            orientations = [list(_quaternion_yaw(float(yaw))) for *_, yaw in chunk]
            collision = self._call(
                pb.createCollisionShapeArray,
                [pb.GEOM_BOX] * len(chunk),
                halfExtents=halves,
                collisionFramePositions=positions,
                collisionFrameOrientations=orientations,
            )
            body = self._add_static(
                f"ros_walls_{index // ROS_WALL_CHUNK}", collision, -1, (0.0, 0.0, 0.0)
            )
            self._call(
                pb.setCollisionFilterGroupMask, body, -1, WALL_GROUP, WALL_MASK
            )
        # What the camera sees: every box in one triangle mesh on one visual-only body
        # (pybullet's visual shape arrays take only a few shapes, and each extra body, even
        # without collision, costs every physics step).
        mesh = self.asset_dir / "ros_walls.obj"
        mesh.write_text(_boxes_obj(boxes, height), encoding="utf-8")
        visual = self._call(
            pb.createVisualShape, pb.GEOM_MESH, fileName=str(mesh), rgbaColor=list(WALL_COLOUR)
        )
        self._add_static("ros_walls_visual", -1, visual, (0.0, 0.0, 0.0), obstacle=False)

    def _build_boxes(self) -> None:
        for index, box in enumerate(self.scenario.world.boxes):
            center = np.array([box.center[0], box.center[1], 0.5 * box.height])
            half = 0.5 * np.array([box.size[0], box.size[1], box.height])
            self._box(f"box_{index}", center, half, box.yaw, BOX_COLOUR)

    def _build_laser_proxy(self) -> None:
        """What the laser's rays hit of the static scene: every wall and box built so far, as
        one triangle mesh (``laser_proxy``, no visual, no contact with anything but rays).

        The same boxes, so the same surfaces: bullet ray casts a triangle mesh through its
        own BVH with an exact ray-triangle test, a box body by a GJK cast (within a
        millimetre, and slower: the apartment's scans cost 35 % less this way). The boxes
        themselves stay as they were for contacts, clearance and the camera; they only
        leave RAY_GROUP out of their mask. Bodies added later (people, a marker; tables,
        objects) are ray cast as themselves.
        """
        spec = self.scenario.map
        boxes = [
            (0.5 * (x1 + x2), 0.5 * (y1 + y2), math.hypot(x2 - x1, y2 - y1), spec.wall_thickness,
             math.atan2(y2 - y1, x2 - x1), spec.wall_height)
            for x1, y1, x2, y2 in spec.array()
        ]
        boxes += [
            (*box.center, *box.size, box.yaw, box.height) for box in self.scenario.world.boxes
        ]
        if spec.occupancy is not None:
            boxes += [(*box, spec.wall_height) for box in spec.occupancy.wall_boxes()]
        if not boxes:
            return
        table = np.asarray(boxes, dtype=float)
        mesh = self.asset_dir / "laser_proxy.obj"
        mesh.write_text(_boxes_obj(table[:, :5], table[:, 5]), encoding="utf-8")
        shape = self._call(
            pb.createCollisionShape, pb.GEOM_MESH, fileName=str(mesh),
            flags=pb.GEOM_FORCE_CONCAVE_TRIMESH,
        )
        for body, name in self._body_names.items():
            if name.startswith(("wall_", "box_")):
                self._call(pb.setCollisionFilterGroupMask, body, -1, WORLD_GROUP,
                           WORLD_MASK & ~RAY_GROUP)
            elif name.startswith("ros_walls_") and name != "ros_walls_visual":
                self._call(pb.setCollisionFilterGroupMask, body, -1, WALL_GROUP,
                           WALL_MASK & ~RAY_GROUP)
        body = self._add_static("laser_proxy", shape, -1, (0.0, 0.0, 0.0), obstacle=False)
        self._call(pb.setCollisionFilterGroupMask, body, -1, LASER_PROXY_GROUP, RAY_GROUP)

    def _build_people(self) -> None:
        for index, spec in enumerate(self.scenario.world.people):
            collision = self._call(
                pb.createCollisionShape, pb.GEOM_CYLINDER, radius=spec.radius, height=spec.height
            )
            visual = self._call(
                pb.createVisualShape,
                pb.GEOM_CYLINDER,
                radius=spec.radius,
                length=spec.height,
                rgbaColor=list(PERSON_COLOUR),
            )
            path = [(float(x), float(y)) for x, y in spec.path]
            cumulative = [0.0]
            for (x1, y1), (x2, y2) in itertools.pairwise(path):
                cumulative.append(cumulative[-1] + math.hypot(x2 - x1, y2 - y1))
            body = self._add_static(
                f"person_{index}", collision, visual, (*path[0], 0.5 * spec.height)
            )
            self._people.append(_Person(body, spec, path, cumulative))
        self._person_bodies = frozenset(person.body for person in self._people)

    def _build_tables(self) -> None:
        """Each map table is a solid box from the floor up to its height (an obstacle)."""
        for table in self.scenario.map.tables:
            center = np.array([table.center[0], table.center[1], 0.5 * table.height])
            half = 0.5 * np.array([table.size[0], table.size[1], table.height])
            body = self._box(f"table_{table.name}", center, half, table.yaw, TABLE_COLOUR)
            self._call(pb.changeDynamics, body, -1, lateralFriction=0.8)

    def _build_objects(self) -> None:
        """Each world object is a dynamic cylinder standing on its table (contact and
        friction only: nothing ever glues it to the hand)."""
        for item in self.scenario.world.objects:
            collision = self._call(
                pb.createCollisionShape, pb.GEOM_CYLINDER, radius=item.radius, height=item.height
            )
            visual = self._call(
                pb.createVisualShape, pb.GEOM_CYLINDER, radius=item.radius, length=item.height,
                rgbaColor=[*item.color, 1.0],
            )
            body = self._call(
                pb.createMultiBody, baseMass=item.mass, baseCollisionShapeIndex=collision,
                baseVisualShapeIndex=visual, basePosition=[0.0, 0.0, -10.0],
            )
            self._body_names[body] = f"object_{item.name}"
            self._call(pb.setCollisionFilterGroupMask, body, -1, WORLD_GROUP, WORLD_MASK)
            self._call(pb.changeDynamics, body, -1, lateralFriction=1.0, spinningFriction=0.3,
                       rollingFriction=0.0005, restitution=0.0)
            self._objects[item.name] = body
            self._obstacles.append(body)  # the glide's swept query sees it like a table
            self._stepper.watch(body)  # and physics keeps its rate while the object moves
            self.place_object(item.name, item.position, item.yaw)

    def place_object(self, name: str, position: tuple[float, float] | Array, yaw: float = 0.0) -> None:
        """World set-up: stand object ``name`` upright at ``position`` (world x, y) on its
        table (the table it was specified on), at rest."""
        item = self.scenario.world.object(name)
        table = self.scenario.map.table(item.on) if item is not None else None
        if item is None or table is None:
            raise KeyError(f"unknown object {name!r}")
        z = table.height + 0.5 * item.height + 0.0005
        self._call(pb.resetBasePositionAndOrientation, self._objects[name],
                   [float(position[0]), float(position[1]), z], _quaternion_yaw(yaw))
        self._call(pb.resetBaseVelocity, self._objects[name], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0])

    def true_object_pose(self, name: str) -> Mat4:
        """world_T_object (4x4) of an object's centre (evaluator and world set-up only)."""
        position, orientation = self._call(pb.getBasePositionAndOrientation, self._objects[name])
        return _pose_matrix(position, orientation)

    def object_touches_robot(self, name: str) -> bool:
        """Whether the object is in contact with any robot link (evaluator only)."""
        return bool(self._call(pb.getContactPoints, bodyA=self._objects[name], bodyB=self.robot))

    def object_names(self) -> list[str]:
        return list(self._objects)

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
        self.last_contact_links: list[str] = []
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
            self._call(
                pb.setCollisionFilterGroupMask, self.robot, link, ROBOT_GROUP, ROBOT_MASK
            )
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
        for name in ("finger_left_link", "finger_right_link"):
            if name in self._link_index:
                # torsional friction too: a cylinder held by two flat fingers would otherwise
                # pivot freely about the line through the two contacts
                self._call(pb.changeDynamics, self.robot, self._link_index[name],
                           lateralFriction=FINGER_FRICTION, spinningFriction=0.3,
                           frictionAnchor=1)
        self._link_names = {index: name for name, index in self._link_index.items()}
        self._arm_link_indices = [index for name, index in self._link_index.items()
                                  if name.startswith(("arm_link_", "hand", "finger"))]
        self._robot_extent = self.robot_spec.radius
        self._extent_due = 0  # physics step at which the extent is measured again
        base_info = self._call(pb.getDynamicsInfo, self.robot, -1)
        self._base_T_com = _pose_matrix(base_info[3], base_info[4])
        self._com_T_base = invert_transform(self._base_T_com)
        # the same as plain floats for the per-step base drive (_drive_base, _base_rotation)
        self._base_com_offset = tuple(float(v) for v in self._base_T_com[:3, 3])
        self._com_rotation_base = tuple(float(v) for v in self._com_T_base[:3, :3].ravel())
        self._commands = {}
        self._direction = {name: 0.0 for name in self.arm_calibration.joints}
        self._stepper.set_robot(self.robot, self._joint_index.values())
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
        command and is applied, bullet steps, and contacts are recorded. While nothing needs
        the physics rate (:mod:`sim.stepping`: joints at rest, nothing touching or within
        reach), up to a driver period's worth of steps is taken as one kinematic glide of
        the base (:func:`sim.stepping.glide`) instead.
        """
        remaining = n_steps
        while remaining > 0:
            touching = bool(self._contacts.touching or self._blocking_normals)
            span = self._stepper.span(remaining, touching)
            self._stepper.count(span)
            dt = span * self.physics_dt
            if self._people:
                world_T_base = self._world_T_base()
                if self._steps >= self._extent_due:
                    self._robot_extent = self._horizontal_extent(world_T_base)
                    self._extent_due = self._steps + EXTENT_EVERY
                self._walk_people(world_T_base[:2, 3], dt)
            before = self._call(pb.getBaseVelocity, self.robot) if span > 1 else None
            self._drive_base(self._base_rotation(), dt)
            self._steps += span
            remaining -= span
            if before is not None:
                glide(self._client, self.robot, dt, before, span)  # nothing within reach:
                continue  # no contact to record
            self._call(pb.stepSimulation)
            self._record_contacts()

    @property
    def step_counts(self) -> tuple[int, int]:
        """(glides, physics-rate steps) taken so far (see :mod:`sim.stepping`)."""
        return self._stepper.glides, self._stepper.fine_steps

    @property
    def glided_share(self) -> float:
        """The part of the physics steps so far that glides stood for (0 before any)."""
        glided, fine = self._stepper.glided_steps, self._stepper.fine_steps
        return glided / (glided + fine) if glided + fine else 0.0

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
        self._command_floats = (float(linear[0]), float(linear[1]), turn)

    @property
    def applied_base_velocity(self) -> Array:
        """(vx, vy, wz) the base is being driven at after the ramp: robot frame, m/s, rad/s."""
        return self._applied.copy()

    def _drive_base(self, rotation: tuple[float, ...], dt: float) -> None:
        """Ramp the base velocity one step toward the command and set it on the base.

        The applied velocity is a set point, like a drive's: it ramps toward the command at
        the acceleration limits. Where the robot touches an obstacle, the set point's
        component into the obstacle is removed (contact normals of the last step), as the
        obstacle would stall a real drive: the base then slides along a wall or rests
        against it, instead of being re-launched into it at full speed every step.
        Plain floats, not numpy: this runs every physics step. ``rotation``: world_R_base's
        first two rows (:meth:`_base_rotation`); ``dt``: the step, seconds.
        """
        vx, vy, wz = self._applied_floats
        command_x, command_y, command_wz = self._command_floats
        ax, ay = command_x - vx, command_y - vy
        change = math.hypot(ax, ay)
        limit = self.robot_spec.max_accel * dt
        if change > limit:
            ax, ay = ax * limit / change, ay * limit / change
        limit = self.robot_spec.max_angular_accel * dt
        wz += min(max(command_wz - wz, -limit), limit)
        cos, sin = rotation[0], rotation[3]
        norm = math.hypot(cos, sin)
        cos, sin = cos / norm, sin / norm
        world_x = cos * (vx + ax) - sin * (vy + ay)
        world_y = sin * (vx + ax) + cos * (vy + ay)
        for _ in range(2):  # twice, for corners touching two obstacles
            for normal_x, normal_y in self._blocking_normals:
                into = world_x * normal_x + world_y * normal_y
                if into < 0.0:
                    world_x, world_y = world_x - into * normal_x, world_y - into * normal_y
        applied = (cos * world_x + sin * world_y, -sin * world_x + cos * world_y, wz)
        self._applied_floats = applied
        self._applied[:] = applied
        # pybullet sets the centre of mass's velocity: add omega x (base origin -> com)
        tx, ty, tz = self._base_com_offset
        ox = rotation[0] * tx + rotation[1] * ty + rotation[2] * tz
        oy = rotation[3] * tx + rotation[4] * ty + rotation[5] * tz
        vertical = self._call(pb.getBaseVelocity, self.robot)[0][2]
        self._call(
            pb.resetBaseVelocity,
            self.robot,
            [world_x - wz * oy, world_y + wz * ox, vertical],
            [0.0, 0.0, wz],
        )

    def _base_rotation(self) -> tuple[float, ...]:
        """world_R_base's first two rows (r00, r01, r02, r10, r11, r12), plain floats: the
        centre of mass frame's rotation (pybullet's) times base_T_com's, summed as a 3x3
        product (exactly :meth:`_world_T_base`'s entries when base_T_com does not turn)."""
        orientation = self._call(pb.getBasePositionAndOrientation, self.robot)[1]
        m = pb.getMatrixFromQuaternion(orientation)
        c = self._com_rotation_base
        return tuple(
            m[3 * row] * c[col] + m[3 * row + 1] * c[3 + col] + m[3 * row + 2] * c[6 + col]
            for row in (0, 1)
            for col in (0, 1, 2)
        )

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
            self._stepper.joint_commanded(self._joint_index[name], true_target)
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

    def true_joint_positions(self) -> dict[str, float]:
        """The joints' true angles (rad) by name: what the links do, not what encoders say."""
        indices = [self._joint_index[name] for name in self.joint_names]
        states = self._call(pb.getJointStates, self.robot, indices)
        return {name: state[0] for name, state in zip(self.joint_names, states, strict=True)}

    # ---- arm calibration errors (issue #5, paper 3.2) -----------------------------------

    def _robot_urdf(self) -> Path:
        """The URDF bullet loads: the scenario's, or a copy with displaced arm joint origins
        (written to the asset folder) when the calibration has any. pinocchio, and so the
        arm's planning model, always reads the scenario's nominal file."""
        if not np.any(self.arm_calibration.displacements):
            return self._urdf
        path = self.asset_dir / f"robot-arm-level{self.arm_calibration.level}.urdf"
        path.write_text(perturbed_urdf_text(self._urdf, self.arm_calibration), encoding="utf-8")
        return path

    def set_arm_calibration(self, level: int, backlash_rad: float | None = None) -> None:
        """Inject the calibration errors of ``level`` (and ``backlash_rad``, default unchanged).

        The robot is reloaded from a re-perturbed URDF where it stands: the base keeps its
        pose and velocity, every joint keeps its encoder reading and its command, the arm
        jumps to where the new errors put it. Deterministic: the errors of a level are drawn
        from the scenario's calibration seed (:meth:`ArmCalibration.draw`).
        """
        readings = {name: position for name, (position, _) in self.joint_states().items()}
        commands = {name: self._commands.get(name, readings[name]) for name in self.joint_names}
        world_T_base = self._world_T_base()
        linear, angular = self._call(pb.getBaseVelocity, self.robot)
        self._body_names.pop(self.robot, None)
        self._call(pb.removeBody, self.robot)
        backlash = self.arm_calibration.backlash_rad if backlash_rad is None else backlash_rad
        self.arm_calibration = ArmCalibration.draw(level, self._calibration_seed, backlash)
        self._build_robot(self._robot_urdf(), world_T_base)
        for name, reading in readings.items():
            true = reading + self.arm_calibration.offset_of(name)
            self._call(pb.resetJointState, self.robot, self._joint_index[name], true, 0.0)
        self._commands = {}
        self.set_joint_targets(commands)
        self._call(pb.resetBaseVelocity, self.robot, linear, angular)
        self._contacts.touching = set()

    # ---- the target marker (world set-up for the arm experiment) ------------------------

    def show_target_markers(self, world_T_markers: dict[int, Mat4] | None) -> None:
        """Draw the target's marker tags (tag id -> pose of its tag frame, world), each a
        TARGET_PLATE_M plate, visual only: nothing collides with them. None hides them."""
        for tag_id in TARGET_TAG_IDS:
            if tag_id not in self._markers:
                visual = self._call(
                    pb.createVisualShape,
                    pb.GEOM_MESH,
                    fileName=str(TAG_QUAD),
                    meshScale=[TARGET_PLATE_M, TARGET_PLATE_M, 1.0],
                    rgbaColor=[1.0, 1.0, 1.0, 1.0],
                )
                body = self._add_static(f"target_{tag_id}", -1, visual, HIDDEN, obstacle=False)
                self._call(pb.changeVisualShape, body, -1, textureUniqueId=self._texture(tag_id))
                self._markers[tag_id] = body
            pose = None if world_T_markers is None else world_T_markers.get(tag_id)
            if pose is None:
                self._call(pb.resetBasePositionAndOrientation, self._markers[tag_id], HIDDEN,
                           (0.0, 0.0, 0.0, 1.0))
                continue
            self._call(
                pb.resetBasePositionAndOrientation,
                self._markers[tag_id],
                np.asarray(pose)[:3, 3].tolist(),
                _matrix_to_quaternion(np.asarray(pose)[:3, :3]),
            )

    @property
    def target_tag_size(self) -> float:
        """Side of a target marker's black square, metres."""
        return TARGET_PLATE_M * BLACK_FRACTION

    # ---- odometry ---------------------------------------------------------------------

    def odometry_delta(self) -> tuple[float, float, float]:
        """(dx, dy, dyaw) of the base since the last call, in the robot frame at that call.

        The true relative motion plus seeded noise from ``robot.odometry_noise`` (all in
        metres and radians). With ``d`` the distance and ``|dyaw|`` the turn of this
        interval and ``u`` the unit direction of motion:

        * translation: ``(dx, dy) * (1 + bias_scale) + u * N(0, translation_per_m**2 * d)``;
        * rotation: ``dyaw * (1 + bias_scale) + N(0, rotation_per_rad**2 * |dyaw| +
          rotation_per_m**2 * d)``.

        Variances grow linearly with distance and turn, so the error after travelling
        ``D`` metres has std ``translation_per_m * sqrt(D)`` whatever the call rate (one
        metre gives exactly the configured std). All parameters zero: the exact motion.
        """
        now = self.true_pose()
        delta = relative2(self._odometry_pose, now)
        self._odometry_pose = now
        noise = self.robot_spec.odometry_noise
        dx, dy, dyaw = delta
        distance = math.hypot(dx, dy)
        turn = abs(dyaw)
        scale = 1.0 + noise.bias_scale
        dx, dy, dyaw = dx * scale, dy * scale, dyaw * scale
        translation_var = noise.translation_per_m**2 * distance
        if translation_var > 0.0:
            error = self.rng.normal(0.0, math.sqrt(translation_var))
            dx, dy = dx + error * delta[0] / distance, dy + error * delta[1] / distance
        rotation_var = noise.rotation_per_rad**2 * turn + noise.rotation_per_m**2 * distance
        if rotation_var > 0.0:
            dyaw += self.rng.normal(0.0, math.sqrt(rotation_var))
        return float(dx), float(dy), float(dyaw)

    def teleport(self, x: float, y: float, yaw: float) -> None:
        """Put the base at (x, y, yaw), world, at rest: the robot carried away (a kidnap).

        The odometry does not see the jump (its reference moves along), and the ramped
        base velocity starts again from zero, as for a robot set down.
        """
        world_T_base = make_transform(rot_z(yaw), np.array([x, y, 0.001]))
        world_T_com = world_T_base @ self._base_T_com
        self._call(
            pb.resetBasePositionAndOrientation,
            self.robot,
            world_T_com[:3, 3].tolist(),
            _matrix_to_quaternion(world_T_com[:3, :3]),
        )
        self._call(pb.resetBaseVelocity, self.robot, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0])
        self._applied[:] = 0.0
        self._applied_floats = (0.0, 0.0, 0.0)
        self._blocking_normals = []
        self._odometry_pose = self.true_pose()
        self._stepper.placed()

    # ---- laser ------------------------------------------------------------------------

    def _make_laser_angles(self) -> Array:
        laser = self.robot_spec.laser
        if laser.fov_deg >= 360.0:
            count = round(360.0 / laser.resolution_deg)
            return np.radians(-180.0 + laser.resolution_deg * np.arange(count))
        count = math.floor(laser.fov_deg / laser.resolution_deg + 1e-9) + 1
        return np.radians(-0.5 * laser.fov_deg + laser.resolution_deg * np.arange(count))

    @property
    def laser_angles(self) -> Array:
        """(K,) beam angles in the laser frame, radians, counter-clockwise from its x axis."""
        return self._laser_angles.copy()

    def scan(self) -> tuple[Array, Array]:
        """One laser scan: (ranges (K,) metres, angles (K,) radians) in ``laser_link``.

        Rays are cast in the laser's xy plane from its origin out to ``max_range_m``; they
        hit walls, boxes and people, never the robot (collision filter mask). A range gets
        Gaussian noise of ``noise_std_m``; a ray with no return, or whose noisy range falls
        below ``min_range_m`` or beyond ``max_range_m``, reads ``inf``.
        """
        laser = self.robot_spec.laser
        world_T_laser = self.true_link_pose(LASER_LINK)
        origin = world_T_laser[:3, 3]
        directions = self._laser_directions @ world_T_laser[:3, :3].T
        ends = origin + laser.max_range_m * directions
        starts = np.repeat(origin[None, :], len(ends), axis=0)
        # numpy arrays go in faster than lists. Bullet's pool splits the rays over
        # ``ray_threads`` threads: each ray is cast alone, so the hits are the same; two
        # threads take ~45 % less wall time (apartment 2.5 -> 1.3 ms) for ~20 % more CPU
        hits = self._call(
            pb.rayTestBatch, starts, ends, numThreads=self.ray_threads,
            collisionFilterMask=LASER_HITS,
        )
        fractions = np.array([hit[2] if hit[0] >= 0 else np.inf for hit in hits])
        ranges = fractions * laser.max_range_m
        if laser.noise_std_m > 0.0:
            ranges = ranges + self.rng.normal(0.0, laser.noise_std_m, ranges.shape)
        ranges[(ranges < laser.min_range_m) | (ranges > laser.max_range_m)] = np.inf
        return ranges, self._laser_angles.copy()

    # ---- camera -----------------------------------------------------------------------

    camera_intrinsics = staticmethod(camera_intrinsics)

    def render_camera(
        self,
        width: int = 640,
        height: int = 480,
        fov_deg: float = 60.0,
        roi: tuple[int, int, int, int] | None = None,
    ) -> tuple[NDArray[np.uint8], NDArray[np.float32]]:
        """Render the head camera from ``camera_optical_frame`` (tiny renderer, no shadows).

        Returns (rgb (H, W, 3) uint8, depth (H, W) float32 metres along the optical axis,
        ``inf`` where nothing is within CAMERA_FAR). ``fov_deg`` is vertical; the matching
        K is :func:`camera_intrinsics` (width, height, fov_deg).

        ``roi`` = (u0, v0, u1, v1), pixel columns u0..u1-1 and rows v0..v1-1 of that image:
        only that window is read out, as a camera's region-of-interest readout does; the
        rest is black with no depth. The window is rendered as its own off-axis frustum (the
        same pixels as the full image's crop, to one intensity level on its edge rows), so
        its cost is its own pixel count: the tiny renderer's cost is pixel fill (640 x 480:
        100-160 ms, a 160 x 120 window ~12 ms).
        """
        world_T_optical = self.true_link_pose(CAMERA_OPTICAL_FRAME)
        # OpenGL's camera looks down -z with y up: the optical frame turned about its x
        world_T_gl = world_T_optical @ np.diag([1.0, -1.0, -1.0, 1.0])
        view = invert_transform(world_T_gl).T.reshape(-1)  # column-major, as OpenGL
        if roi is None:
            u0, v0, u1, v1 = 0, 0, width, height
            projection = pb.computeProjectionMatrixFOV(
                fov_deg, width / height, CAMERA_NEAR, CAMERA_FAR
            )
        else:
            u0, v0 = max(0, int(roi[0])), max(0, int(roi[1]))
            u1, v1 = min(width, int(roi[2])), min(height, int(roi[3]))
            if u1 - u0 < 1 or v1 - v0 < 1:
                raise ValueError(f"camera roi {roi} holds no pixel of a {width} x {height} image")
            # the full frustum's near-plane window, cut to the roi's columns and rows
            top = CAMERA_NEAR * math.tan(math.radians(fov_deg) / 2.0)
            right = top * width / height
            projection = pb.computeProjectionMatrix(
                -right + 2.0 * right * u0 / width,
                -right + 2.0 * right * u1 / width,
                top - 2.0 * top * v1 / height,
                top - 2.0 * top * v0 / height,
                CAMERA_NEAR,
                CAMERA_FAR,
            )
        _, _, rgba, depth_buffer, _ = self._call(
            pb.getCameraImage,
            u1 - u0,
            v1 - v0,
            view.tolist(),
            projection,
            shadow=0,
            renderer=pb.ER_TINY_RENDERER,
            flags=pb.ER_NO_SEGMENTATION_MASK,
        )
        window = np.asarray(rgba, dtype=np.uint8).reshape(v1 - v0, u1 - u0, 4)[:, :, :3]
        buffer = np.asarray(depth_buffer, dtype=np.float64).reshape(v1 - v0, u1 - u0)
        window_depth = CAMERA_FAR * CAMERA_NEAR / (CAMERA_FAR - (CAMERA_FAR - CAMERA_NEAR) * buffer)
        window_depth[buffer >= 1.0 - 1e-7] = np.inf
        if roi is None:
            return window.copy(), window_depth.astype(np.float32)
        rgb = np.zeros((height, width, 3), dtype=np.uint8)
        depth = np.full((height, width), np.inf, dtype=np.float32)
        rgb[v0:v1, u0:u1] = window
        depth[v0:v1, u0:u1] = window_depth
        return rgb, depth

    # ---- people -----------------------------------------------------------------------

    def _walk_people(self, robot_xy: Array, dt: float) -> None:
        """Advance each person one step of ``dt`` seconds along its path, back and forth.

        Polite (``yields``, the default): a person whose step would end within (its radius +
        the robot's horizontal extent (its footprint radius, or its arm held out) +
        PERSON_MARGIN) of the robot's centre, and closer than it is now, waits instead;
        stepping away from the robot is always allowed, and after PERSON_TURN_BACK_S of waiting
        it turns round (as at the end of its path, without the pause), so nobody is stuck for
        good.
        A person with ``yields = false`` walks on whatever the robot does: its cylinder is
        moved into the base, and bullet's solver pushes the base out of the way -- but not
        through a wall: while the robot it touches also touches something that does not give
        (a wall, a box, a table; not another person), it waits instead of stepping closer, as
        a person stops pushing what is pinned (a kinematic cylinder would otherwise crush the
        robot into the wall until bullet's solver pops it up and tips it over).
        At either end of the path a person turns round after ``pause_s`` seconds, counted
        from when it got there (also within a step), so the walk's timing does not depend on
        the step length.
        """
        keep = self._robot_extent + PERSON_MARGIN
        robot_x, robot_y = float(robot_xy[0]), float(robot_xy[1])
        touching = self._contacts.touching
        pinned = bool(touching) and any(body not in self._person_bodies for body in touching)
        for person in self._people:
            walk = dt  # seconds of this step spent walking: what a pause leaves of it
            if person.pause_left > 0.0:
                pause = min(person.pause_left, walk)
                person.pause_left -= pause
                walk -= pause
                if walk <= 1e-12:
                    continue
            s_next = person.s + person.direction * person.spec.speed * walk
            at_end = s_next >= person.length or s_next <= 0.0
            overshoot = max(s_next - person.length, -s_next, 0.0)  # metres past the end
            s_next = min(max(s_next, 0.0), person.length)
            here, there = person.point_at(person.s), person.point_at(s_next)
            gap_now = math.hypot(here[0] - robot_x, here[1] - robot_y)
            gap_next = math.hypot(there[0] - robot_x, there[1] - robot_y)
            limit = keep + person.spec.radius
            closing = gap_next < limit and gap_next <= gap_now
            person.waiting = closing and (
                person.spec.yields or (pinned and person.body in touching)
            )
            if person.waiting:
                person.waited_s += dt
                if person.spec.yields and person.waited_s >= PERSON_TURN_BACK_S:
                    person.direction = -person.direction  # steps away from now on
                    person.waited_s = 0.0
                continue
            person.waited_s = 0.0
            person.s = s_next
            self._call(
                pb.resetBasePositionAndOrientation,
                person.body,
                [there[0], there[1], 0.5 * person.spec.height],
                [0.0, 0.0, 0.0, 1.0],
            )
            if at_end:  # the pause starts when the end was reached, within this step
                person.direction = -person.direction
                late = overshoot / person.spec.speed if person.spec.speed > 0.0 else 0.0
                person.pause_left = max(person.spec.pause_s - late, 0.0)

    def _horizontal_extent(self, world_T_base: Mat4) -> float:
        """How far the robot reaches from its centre in the floor plane (m): the footprint
        radius, or farther where the arm sticks out (link origins plus LINK_RADIUS), so that a
        polite person keeps clear of an arm held out, not only of the base."""
        states = self._call(pb.getLinkStates, self.robot, self._arm_link_indices)
        centre = world_T_base[:2, 3]
        reach = max((math.hypot(st[4][0] - centre[0], st[4][1] - centre[1]) for st in states),
                    default=0.0)
        return max(self.robot_spec.radius, reach + LINK_RADIUS)

    def people_positions(self) -> Array:
        """(N, 2) true positions of the people, metres, world, in scenario order."""
        if not self._people:
            return np.zeros((0, 2))
        return np.array([person.point_at(person.s) for person in self._people])

    def people_waiting(self) -> list[bool]:
        """Whether each person held still in the last step to keep clear of the robot."""
        return [person.waiting for person in self._people]

    # ---- contacts ---------------------------------------------------------------------

    def _record_contacts(self) -> None:
        """Contact bookkeeping after a physics step: rising edges and blocking normals."""
        closest: dict[int, float] = {}
        normals: list[tuple[float, float]] = []
        into: dict[int, float] = {}  # body -> the base's driven speed into it, m/s
        velocity_x, velocity_y = self._driven_world_velocity()
        objects = set(self._objects.values())
        base_touching: set[int] = set()
        self._touching_link: dict[int, int] = {}
        for point in self._call(pb.getContactPoints, bodyA=self.robot):
            other, distance = point[2], point[8]
            if other == self._floor or other in objects:
                continue  # the floor, and the things the robot handles, are no collisions
            closest[other] = min(distance, closest.get(other, math.inf))
            if point[3] == -1 and distance <= CONTACT_ON:
                base_touching.add(other)
            if distance <= CONTACT_ON:
                self._touching_link[other] = point[3]
            normal_x, normal_y = point[7][0], point[7][1]  # on the obstacle, toward the robot
            horizontal = math.hypot(normal_x, normal_y)
            if horizontal > 1e-9:
                speed = -(velocity_x * normal_x + velocity_y * normal_y) / horizontal
                into[other] = max(speed, into.get(other, -math.inf))
            if distance <= CONTACT_OFF and horizontal > 0.3:
                normals.append((normal_x / horizontal, normal_y / horizontal))
        self._blocking_normals = normals
        tracker = self._contacts
        started = {body for body, distance in closest.items() if distance <= CONTACT_ON}
        held = {body for body in tracker.touching if closest.get(body, math.inf) <= CONTACT_OFF}
        for body in sorted(started - tracker.touching):
            at_fault = into.get(body, 0.0) > AT_FAULT_SPEED
            tracker.pending.append((self._body_names.get(body, f"body_{body}"), at_fault))
            tracker.links.append(self._link_names.get(self._touching_link.get(body, -1), "?"))
            tracker.count += 1
            tracker.at_fault += int(at_fault)
            tracker.base_count += body in base_touching
        tracker.touching = started | held

    def _driven_world_velocity(self) -> tuple[float, float]:
        """The base's driven linear velocity (the set point of the last step), world, m/s.

        The drive's set point, not bullet's solved velocity: at a touch the solver has
        already stopped the base, while the drive was still pushing it there.
        """
        rotation = self._base_rotation()
        cos, sin = rotation[0], rotation[3]
        norm = math.hypot(cos, sin) or 1.0
        vx, vy = self._applied_floats[0], self._applied_floats[1]
        return (cos * vx - sin * vy) / norm, (sin * vx + cos * vy) / norm

    def new_contacts(self) -> list[str]:
        """Names of bodies the robot started touching since the last call (floor excluded).

        Names are ``wall_<i>`` (map segment i), ``box_<i>``, ``person_<i>``, in the order
        the contacts began; a body touched, released and touched again appears twice.
        """
        return [name for name, _ in self.new_contacts_attributed()]

    def new_contacts_attributed(self) -> list[tuple[str, bool]]:
        """Like :meth:`new_contacts`, each with whether it was the robot's fault: the base
        was driven toward the contact faster than AT_FAULT_SPEED at the touch."""
        contacts, self._contacts.pending = self._contacts.pending, []
        self.last_contact_links, self._contacts.links = self._contacts.links, []
        return contacts

    @property
    def base_collision_count(self) -> int:
        """Contacts begun by the base link (not the arm or head) since construction."""
        return self._contacts.base_count

    @property
    def collision_count(self) -> int:
        """Contacts begun since construction (every rising edge, floor excluded)."""
        return self._contacts.count

    @property
    def collisions_at_fault(self) -> int:
        """Of :attr:`collision_count`, those where the robot drove into the contact."""
        return self._contacts.at_fault

    # ---- ground truth (evaluator only) -------------------------------------------------

    def _world_T_base(self) -> Mat4:
        position, orientation = self._call(pb.getBasePositionAndOrientation, self.robot)
        # pybullet reports the base's centre-of-mass frame; base_link is offset from it
        return _pose_matrix(position, orientation) @ self._com_T_base

    def true_pose(self) -> Array:
        """(x, y, yaw) of base_link in the world: metres, radians in (-pi, pi]."""
        world_T_base = self._world_T_base()
        yaw = math.atan2(world_T_base[1, 0], world_T_base[0, 0])
        return np.array([world_T_base[0, 3], world_T_base[1, 3], wrap_angle(yaw)])

    def true_base_transform(self) -> Mat4:
        """world_T_base (4x4), including any roll, pitch and height."""
        return self._world_T_base()

    def true_velocity(self) -> Array:
        """(vx, vy, wz) of base_link in the robot frame: m/s and rad/s, measured."""
        linear, angular = self._call(pb.getBaseVelocity, self.robot)
        world_T_base = self._world_T_base()
        com_offset = world_T_base[:3, :3] @ self._base_T_com[:3, 3]
        origin_velocity = np.asarray(linear) - np.cross(np.asarray(angular), com_offset)
        robot_frame = world_T_base[:3, :3].T @ origin_velocity
        return np.array([robot_frame[0], robot_frame[1], angular[2]])

    def true_link_pose(self, link: str) -> Mat4:
        """world_T_link (4x4) of any robot link by URDF name."""
        if link not in self._link_index:
            raise KeyError(f"unknown link {link!r}")
        index = self._link_index[link]
        if index < 0:
            return self._world_T_base()
        state = self._call(pb.getLinkState, self.robot, index, computeForwardKinematics=True)
        return _pose_matrix(state[4], state[5])  # the URDF link frame, not its inertial frame

    def true_hand_pose(self) -> Mat4:
        """world_T_grasp (4x4): the grasp_frame at the centre of the palm."""
        return self.true_link_pose(GRASP_FRAME)

    def true_hand_tag_pose(self) -> Mat4:
        """world_T_tag (4x4) of the hand's tag (tag frame as in robocog.perception.tags)."""
        return self.true_link_pose(HAND_TAG_LINK)

    @property
    def hand_tag_size(self) -> float:
        """Side of the hand tag's black square, metres (the plate is HAND_TAG_PLATE)."""
        return HAND_TAG_PLATE * BLACK_FRACTION

    def wall_tag_poses(self) -> dict[int, Mat4]:
        """world_T_tag (4x4) of each wall tag by id."""
        return {tag.id: wall_tag_pose(tag.position, tag.yaw) for tag in self.scenario.world.tags}

    def min_clearance(self) -> float:
        """Distance (m) from the base's collision shape to the nearest wall, box or person.

        Looks CLEARANCE_RANGE metres out and returns that much when nothing is nearer;
        negative when the base penetrates something.
        """
        nearest = CLEARANCE_RANGE
        low, high = self._call(pb.getAABB, self.robot, -1)
        reach = np.array([CLEARANCE_RANGE, CLEARANCE_RANGE, 0.0])
        overlapping = self._call(
            pb.getOverlappingObjects, list(np.asarray(low) - reach), list(np.asarray(high) + reach)
        )
        near = {body for body, _ in overlapping or ()}
        for body in (b for b in self._obstacles if b in near):
            for point in self._call(
                pb.getClosestPoints, self.robot, body, CLEARANCE_RANGE, linkIndexA=-1
            ):
                nearest = min(nearest, point[8])
        return float(nearest)

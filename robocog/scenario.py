"""Scenario files: TOML validated by pydantic, with errors a person can act on.

A scenario file says what the robot knows (the map), what is really there (the world: map
walls plus unmodeled boxes and people), where the robot starts, and what it must do (tasks).
Every model forbids unknown keys, so a typo is an error and not a silently ignored key.
:func:`load_scenario` turns any failure into a :class:`ScenarioError` whose one-line message
names the file, the key and what was expected; the CLI prints that line, no traceback.

**Knowledge and world.** The file keeps one TOML shape, but the parsed :class:`Scenario` is
used through two views (``Scenario.split()``):

* :class:`Knowledge` -- what a deployed robot is given: the map (walls and furniture), the
  robot's description and limits, its sensors, the initial belief, the task list, every
  algorithm parameter (localization, planner, band, arm servo and grid, AprilLoc) and the
  surveyed tag map. Algorithm actors (localizer, controller, planner, band, task runners,
  arm, head, AprilLoc) are constructed from this only.
* :class:`World` -- what only the simulator and the evaluator may know: unmodeled boxes,
  people, the true start, the arm's injected errors (level, backlash, calibration seed), and
  the placements of the tags as they really hang.

Where a new field goes: a field a real robot would be told (a parameter, a map layer, a task)
goes into the spec models below *and* into :class:`Knowledge` (or one of its parts); a field
that describes how the simulated world differs from what the robot is told (objects and
where they lie, faults to inject, people, errors) goes into the ``[world]`` section (or the
sim-only keys of a section, like ``arm.level``) and into :class:`World` only. ``Knowledge``
and ``World`` are strict models built field by field in :meth:`Scenario.split`, so a field
that is added to a spec but to neither view is visible to no actor (a test checks that every
spec field lands in exactly one view, see ``tests/test_scenario.py``).

An omitted ``robot.belief`` is not the truth: it becomes the start plus an error drawn from
``localization.initial_std`` (what a person clicking "here is the robot" gives), seeded by
the scenario's seed, so the same scenario gives the same belief.

Long: the whole scenario schema and its two views are kept in one module, so
that every key of the README's scenario table is found in one place.
"""

from __future__ import annotations

import math
import tomllib
import zlib
from pathlib import Path
from collections.abc import Sequence
from typing import Annotated, Any, Literal, get_args

import numpy as np
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    PrivateAttr,
    ValidationError,
    ValidationInfo,
    field_validator,
    model_validator,
)

from robocog.geometry import box_segments, point_segment_distance
from robocog.localization.cgr import wall_faces
from robocog.mapping.ros_map import DEFAULT_LINE_TOLERANCE_M, OccupancyMap, load_ros_map

Finite = Annotated[float, Field(allow_inf_nan=False)]
Positive = Annotated[float, Field(gt=0.0, allow_inf_nan=False)]
NonNegative = Annotated[float, Field(ge=0.0, allow_inf_nan=False)]
Point = tuple[Finite, Finite]
# Bounds that keep a run finite: a rate of 1e9 Hz would never end, a laser of 1e-7 degrees
# would ask for gigabytes. Generous for any real robot.
Rate = Annotated[float, Field(gt=0.0, le=1000.0, allow_inf_nan=False)]
PlanarPose = tuple[Finite, Finite, Finite]


class ScenarioError(ValueError):
    """A scenario that cannot be used; the message is one line naming file and key."""


class Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class TableSpec(Strict):
    """Furniture the robot knows and puts things on: a box of ``size`` (w along its yaw, d
    across, metres) centred at ``center`` (world), standing on the floor up to ``height``.
    Its outline joins the map's segments for localization and planning."""

    name: str = Field(min_length=1)
    center: Point
    size: tuple[Positive, Positive]
    height: Annotated[float, Field(gt=0.1, le=2.0, allow_inf_nan=False)] = 0.75
    yaw: Finite = 0.0

    def outline(self, inset: float = 0.0) -> np.ndarray:
        """(4, 4) segments of the table's outline shrunk by ``inset`` on every side, metres,
        world. The map extrudes its segments by the wall thickness, so the map knows a table
        as its outline inset by half that: the faces then lie on the table's true edges."""
        size = np.maximum(np.asarray(self.size) - 2.0 * inset, 0.01)
        return box_segments(np.asarray(self.center), size, self.yaw)

    def local(self, point: Sequence[float]) -> np.ndarray:
        """``point`` (2,) world -> the table's frame (x along its width), metres."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        dx, dy = point[0] - self.center[0], point[1] - self.center[1]
        return np.array([c * dx + s * dy, -s * dx + c * dy])

    def contains(self, point: Sequence[float], margin: float = 0.0) -> bool:
        """Whether ``point`` (2,) world lies on the top, at least ``margin`` m from its edges."""
        local = np.abs(self.local(point))
        return bool(local[0] <= 0.5 * self.size[0] - margin and local[1] <= 0.5 * self.size[1] - margin)


class MapSpec(Strict):
    """What the robot knows: walls and furniture as 2D segments, metres, world frame, and
    the tables it may take things from and put them on.

    ``segments`` are wall centre lines (built ``wall_thickness`` thick); ``ros_map`` names a
    ROS map_server YAML (relative to the scenario file, like the URDF) whose free regions'
    boundaries, extracted at ``line_tolerance_m``, are the wall *faces* themselves. Either or
    both may be given. ``tables`` are furniture boxes; their outlines join the faces the laser
    sees and the lines the planner keeps clear of.
    """

    segments: list[tuple[Finite, Finite, Finite, Finite]] = []
    ros_map: str | None = None
    line_tolerance_m: Annotated[float, Field(ge=0.005, le=0.5, allow_inf_nan=False)] = (
        DEFAULT_LINE_TOLERANCE_M
    )
    wall_thickness: Positive = 0.1
    wall_height: Positive = 1.0
    tables: list[TableSpec] = []
    _occupancy: OccupancyMap | None = PrivateAttr(default=None)

    @field_validator("tables")
    @classmethod
    def _unique_table_names(cls, tables: list[TableSpec]) -> list[TableSpec]:
        names = [table.name for table in tables]
        for name in names:
            if names.count(name) > 1:
                raise ValueError(f"table name {name!r} is used twice")
        return tables

    def table(self, name: str) -> TableSpec | None:
        return next((table for table in self.tables if table.name == name), None)

    def table_outlines(self, inset: float = 0.0) -> np.ndarray:
        """(4T, 4) the tables' outlines shrunk by ``inset`` (metres, world); none without
        tables. ``inset = 0``: their true edges, the faces the laser sees."""
        return np.vstack(
            [np.zeros((0, 4))] + [table.outline(inset) for table in self.tables]
        )

    @field_validator("segments")
    @classmethod
    def _no_degenerate_segment(cls, segments: list[tuple[float, ...]]) -> list[tuple[float, ...]]:
        for index, (x1, y1, x2, y2) in enumerate(segments):
            if math.hypot(x2 - x1, y2 - y1) < 1e-6:
                raise ValueError(f"segment {index} has zero length")
        return segments

    @model_validator(mode="after")
    def _load_ros_map(self, info: ValidationInfo) -> MapSpec:
        if not self.segments and self.ros_map is None:
            raise ValueError("give segments, ros_map or both")
        if self.ros_map is not None and self._occupancy is None:
            # (pydantic runs this again when the spec is put into another model, e.g. the
            # Knowledge view, without the scenario's context: the loaded map is kept.)
            context = info.context if isinstance(info.context, dict) else {}
            scenario_path = context.get("scenario_path", bundled_scenarios_dir() / "_")
            path = resolve_asset(scenario_path, self.ros_map)
            self._occupancy = _cached_ros_map(path, self.line_tolerance_m)
        return self

    @property
    def occupancy(self) -> OccupancyMap | None:
        """The loaded ROS map (grid, line map, fidelity), None without ``ros_map``."""
        return self._occupancy

    def array(self) -> np.ndarray:
        """(M, 4) the hand-written wall centre lines (possibly none), metres, world."""
        return np.asarray(self.segments, dtype=float).reshape(-1, 4)

    def faces(self) -> np.ndarray:
        """(F, 4) the laser-visible surfaces: the centre lines' wall faces, the ROS map's
        extracted boundaries and the tables' edges, metres, world. What CGR, the band and the
        controller use."""
        parts = [wall_faces(self.array(), self.wall_thickness)] if self.segments else []
        if self._occupancy is not None:
            parts.append(self._occupancy.segments)
        parts.append(self.table_outlines())
        return np.vstack(parts)

    def obstacles(self) -> tuple[np.ndarray, float]:
        """The lines a disc robot plans against and how far their surface is from them:
        the centre lines and the tables' outlines inset by half a wall, with half a wall; or,
        with a ROS map, all faces and 0."""
        if self._occupancy is None:
            half = 0.5 * self.wall_thickness
            return np.vstack([self.array(), self.table_outlines(half)]), half
        return self.faces(), 0.0


_ROS_MAPS: dict[tuple[str, int, float], OccupancyMap] = {}


def _cached_ros_map(path: Path, tolerance: float) -> OccupancyMap:
    """Load a ROS map once per file version and tolerance (the big ones take a second)."""
    try:
        stamp = path.stat().st_mtime_ns
    except OSError:
        stamp = -1
    key = (str(path.resolve()), stamp, tolerance)
    if key not in _ROS_MAPS:
        _ROS_MAPS.clear() if len(_ROS_MAPS) > 8 else None
        _ROS_MAPS[key] = load_ros_map(path, tolerance)
    return _ROS_MAPS[key]


class BoxSpec(Strict):
    """An obstacle in the world that is not in the map."""

    center: Point
    size: tuple[Positive, Positive]
    yaw: Finite = 0.0
    height: Positive = 0.8


class PersonSpec(Strict):
    """A walking cylinder that goes back and forth along its path."""

    path: list[Point] = Field(min_length=2)
    speed: Positive = 0.8
    radius: Positive = 0.25
    height: Positive = 1.7
    pause_s: NonNegative = 0.0
    yields: bool = True  # False: walks its path whatever the robot does (pushes the base)


class TagSpec(Strict):
    """An AprilTag (tag36h11) on a wall: centre at height z, facing along yaw."""

    id: Annotated[int, Field(ge=0, le=586)]
    position: tuple[Finite, Finite, Finite]
    yaw: Finite
    size: Positive = 0.16


Colour = tuple[
    Annotated[float, Field(ge=0.0, le=1.0)],
    Annotated[float, Field(ge=0.0, le=1.0)],
    Annotated[float, Field(ge=0.0, le=1.0)],
]


class ObjectModel(Strict):
    """What the robot may know of an object: its name, shape, size (metres) and colour (0-1)."""

    name: str = Field(min_length=1)
    shape: Literal["cylinder"] = "cylinder"
    radius: Annotated[float, Field(gt=0.005, le=0.045, allow_inf_nan=False)]
    height: Annotated[float, Field(gt=0.01, le=0.3, allow_inf_nan=False)]
    color: Colour


class ObjectSpec(Strict):
    """An object in the world, standing on table ``on`` at ``position`` (world, metres).

    Its placement and mass are world truth (simulator and evaluator only); the robot knows
    only :meth:`model` (name, shape, size and colour). The gripper opens 0.10 m, hence
    ``radius`` <= 0.045 m."""

    name: str = Field(min_length=1)
    shape: Literal["cylinder"] = "cylinder"
    radius: Annotated[float, Field(gt=0.005, le=0.045, allow_inf_nan=False)] = 0.035
    height: Annotated[float, Field(gt=0.01, le=0.3, allow_inf_nan=False)] = 0.1
    mass: Positive = 0.2
    color: Colour = (0.85, 0.1, 0.1)
    on: str = Field(min_length=1)
    position: Point
    yaw: Finite = 0.0

    def model(self) -> ObjectModel:
        return ObjectModel(
            name=self.name, shape=self.shape, radius=self.radius, height=self.height,
            color=self.color,
        )


class WorldSpec(Strict):
    boxes: list[BoxSpec] = []
    people: list[PersonSpec] = []
    tags: list[TagSpec] = []
    objects: list[ObjectSpec] = []

    def object(self, name: str) -> ObjectSpec | None:
        return next((item for item in self.objects if item.name == name), None)


class OdometryNoise(Strict):
    """Odometry error model: slip grows with distance travelled and with turning."""

    translation_per_m: NonNegative = 0.02  # std of distance error per metre travelled
    rotation_per_rad: NonNegative = 0.02  # std of heading error per radian turned
    rotation_per_m: NonNegative = 0.005  # std of heading error (rad) per metre travelled
    bias_scale: NonNegative = 0.0  # systematic scale error of the wheels (fraction)


class LaserSpec(Strict):
    fov_deg: Annotated[float, Field(gt=0.0, le=360.0)] = 270.0
    resolution_deg: Annotated[float, Field(ge=0.01, le=90.0, allow_inf_nan=False)] = 0.5
    min_range_m: NonNegative = 0.05
    max_range_m: Annotated[float, Field(gt=0.0, le=100.0, allow_inf_nan=False)] = 10.0
    noise_std_m: NonNegative = 0.01
    rate_hz: Annotated[float, Field(gt=0.0, le=100.0, allow_inf_nan=False)] = 10.0


class RobotSpec(Strict):
    urdf: str = "robots/ursus.urdf"  # relative to the scenarios folder, or absolute
    start: PlanarPose
    belief: PlanarPose | None = None  # initial estimate; default: start + a seeded error
    radius: Positive = 0.3  # footprint radius used for planning and the start check
    max_speed: Positive = 0.6  # m/s
    max_turn: Positive = 1.2  # rad/s
    max_accel: Positive = 1.0  # m/s^2
    max_angular_accel: Positive = 3.0  # rad/s^2
    odometry_noise: OdometryNoise = OdometryNoise()
    laser: LaserSpec = LaserSpec()


class SimSpec(Strict):
    physics_hz: Annotated[float, Field(gt=0.0, le=10000.0, allow_inf_nan=False)] = 240.0
    driver_hz: Rate = 60.0  # base commands, odometry and joint states
    evaluator_hz: Rate = 10.0
    # One bullet step per driver tick while nothing needs the physics rate (sim/stepping.py)
    adaptive_steps: bool = True  # glides: see sim/stepping.py; false steps every tick at physics_hz

    @model_validator(mode="after")
    def _rates_within_physics(self) -> SimSpec:
        for key in ("driver_hz", "evaluator_hz"):
            if getattr(self, key) > self.physics_hz:
                raise ValueError(
                    f"{key} {getattr(self, key):g} Hz exceeds physics_hz {self.physics_hz:g} Hz"
                )
        return self


class DriveCommand(Strict):
    """Hold a base velocity (robot frame) for a duration."""

    vx: Finite = 0.0  # m/s forward
    vy: Finite = 0.0  # m/s left
    wz: Finite = 0.0  # rad/s counter-clockwise
    duration_s: Positive


class DriveTask(Strict):
    kind: Literal["drive"]
    commands: list[DriveCommand] = Field(min_length=1)


class IdleTask(Strict):
    """Hold still for a duration; goals sent over HTTP (the live page) are served meanwhile."""

    kind: Literal["idle"]
    duration_s: Positive


class RouteTask(Strict):
    """Follow a polyline of waypoints (world frame, metres) with the path controller.

    No planning: the route is driven as given, on the belief, and the task succeeds when
    the robot is within ``goal_tolerance_m`` of the last waypoint (having passed the others
    in order). ``speed`` caps the advance speed (m/s, default ``robot.max_speed``).
    """

    kind: Literal["route"]
    waypoints: list[Point] = Field(min_length=2)
    speed: Positive | None = None
    goal_tolerance_m: Positive = 0.1
    timeout_s: Positive | None = None  # sim seconds; default: the scenario's duration

    @field_validator("waypoints")
    @classmethod
    def _no_repeated_waypoint(cls, waypoints: list[Point]) -> list[Point]:
        for index in range(1, len(waypoints)):
            (x1, y1), (x2, y2) = waypoints[index - 1], waypoints[index]
            if math.hypot(x2 - x1, y2 - y1) < 1e-3:
                raise ValueError(f"waypoint {index} repeats waypoint {index - 1}")
        return waypoints

    def length_m(self) -> float:
        points = np.asarray(self.waypoints, dtype=float)
        return float(np.linalg.norm(np.diff(points, axis=0), axis=1).sum())


class LocalizationSpec(Strict):
    """The localizer: CGR on the map's wall faces, fused with odometry.

    ``initial_std`` is how uncertain the initial belief is (x, y metres, yaw radians): the
    particles are seeded from it, and the belief counts as converged only once the laser
    has confirmed it; when it spans a quarter of the map or more (x and y) the localizer
    starts with a search of the whole map. When lost, it searches the whole map once per
    ``global_period_s``. A scan explains a pose when ``min_explained_fraction`` of its rays
    agree with the map ray cast from it and at most ``max_contradicted_fraction`` see through
    a wall; only then is the localizer confident.
    """

    particles: Annotated[int, Field(ge=1, le=2000)] = 30
    refine: bool = True  # CGR's gradient refinement; false is plain Monte Carlo localization
    refine_iterations: Annotated[int, Field(ge=0, le=50)] = 3
    ray_stride: Annotated[int, Field(ge=1)] = 8  # CGR uses every n-th laser ray
    rate_hz: Rate | None = None  # odometry integration; default twice the laser's rate
    initial_std: tuple[NonNegative, NonNegative, NonNegative] = (0.05, 0.05, 0.03)
    min_std: tuple[Positive, Positive] = (0.01, 0.005)  # floor of CGR's std (m, rad) in fusion
    max_fusion_std_m: Positive = 0.3  # CGR's estimate is not fused while its spread is larger
    converged_innovation_m: Positive = 0.02  # ... and converged once corrections stay this small
    lost_inlier_fraction: Annotated[float, Field(ge=0.0, le=1.0)] = 0.25
    lost_after_s: Positive = 1.5  # a collapse must last this long to count as lost
    # Global relocalization (when lost, or when initial_std covers the map) and the honest
    # confidence: a scan must explain this fraction of rays and contradict at most that one.
    global_period_s: Positive = 1.0  # one whole-map search per this long while lost
    min_explained_fraction: Annotated[float, Field(ge=0.0, le=1.0)] = 0.5
    max_contradicted_fraction: Annotated[float, Field(ge=0.0, le=1.0)] = 0.12


class AprilLocSpec(Strict):
    """AprilLoc: pose from the wall tags in the head camera, for evaluation only."""

    enabled: bool = True  # runs when the world has tags
    rate_hz: Rate = 1.0  # camera renders per sim second
    width: Annotated[int, Field(ge=16, le=4096)] = 320
    height: Annotated[int, Field(ge=16, le=4096)] = 240
    fov_deg: Annotated[float, Field(gt=1.0, lt=179.0)] = 60.0  # vertical
    max_distance_m: Positive = 4.0  # tags farther than this are ignored
    min_tag_pixels: Positive = 14.0  # tags smaller than this (side, pixels) are ignored
    max_reprojection_px: Positive = 2.0


class NavigateTask(Strict):
    """Go to each goal in turn (world frame, metres), planned on the roadmap G_B.

    Each goal is posted as a ``goal`` event for the planner (a third number is the final
    heading, rad: the base then docks to stand within a few cm and degrees of it); the task fails when a goal is
    refused (outside the map, inside an obstacle) or unreachable, or takes longer than
    ``goal_timeout_s`` sim seconds (default: no limit but the scenario's duration).
    """

    kind: Literal["navigate"]
    goals: list[Point | PlanarPose] = Field(min_length=1)  # [x, y] or [x, y, yaw]
    goal_timeout_s: Positive | None = None


class TourTask(Strict):
    """Random reachable goals, one after another, until ``distance_m`` has been travelled.

    Goals are drawn from the roadmap's nodes at least ``min_goal_distance_m`` from the
    robot and ``goal_clearance_m`` clear of the map (beyond the robot's own clearance); a
    refused or unreachable goal is replaced, and the task fails after ``max_failures`` in a
    row. The distance is the belief's (the task never sees the truth).
    """

    kind: Literal["tour"]
    distance_m: Positive
    min_goal_distance_m: NonNegative = 2.0
    goal_clearance_m: NonNegative = 0.2
    max_failures: Annotated[int, Field(ge=1)] = 5
    goal_timeout_s: Positive | None = 120.0


class PlannerSpec(Strict):
    """The base planner (paper 2.3, 2.5): PRM roadmap G_B, RRT for islands, learning.

    Distances in metres, times in sim seconds (except ``rrt_max_time_s``, a wall-clock cap
    applied only at a paced ``--speed``; at max speed RRT is bounded by iterations alone).
    The robot's planning clearance from a wall's centre line is ``robot.radius`` + half the
    wall thickness + ``margin_m``.
    """

    rate_hz: Rate = 20.0
    prm_nodes: Annotated[int, Field(ge=1, le=50000)] = 800  # the count, or the cap with a density
    prm_density: Positive | None = None  # nodes per m^2 of free space (robot centre free)
    k_neighbors: Annotated[int, Field(ge=1, le=100)] = 10
    door_nodes: bool = True  # the PRM gets nodes in the map's doors (gaps between wall ends)
    margin_m: NonNegative = 0.05
    rrt_max_iterations: Annotated[int, Field(ge=1)] = 5000
    rrt_max_time_s: Positive = 2.0
    rrt_step_m: Positive = 0.3
    block_s: Positive = 20.0  # a blocked place stays penalised this long
    person_block_s: Positive = 6.0  # ... when someone standing in the way blocked it
    block_radius_m: Positive = 0.45  # edges passing this close to a blocked point are penalised
    learn_spacing_m: Positive = 0.5
    learn_period_s: Positive = 30.0  # learn the driven poses at least this often
    goal_tolerance_m: Positive = 0.15  # the goal is reached when the belief is this close
    learning_optional: bool = False  # a roadmap that cannot be saved does not fail the run
    consolidate_period_s: Positive = 600.0  # merge/prune the learned roadmap this often
    merge_distance_m: Positive = 0.25  # consolidation merges nodes closer than this
    stretch: Annotated[float, Field(ge=1.0, le=3.0)] = 1.15  # sparse-roadmap stretch factor


class BandSpec(Strict):
    """The elastic band under the laser (paper 2.5, Quinlan & Khatib)."""

    rate_hz: Annotated[float, Field(ge=10.0, le=1000.0, allow_inf_nan=False)] = 20.0
    influence_distance_m: Positive = 0.8
    max_deformation_m: Positive = 1.2  # pushed further off the plan: the band is broken
    deformed_event_m: Positive = 0.25  # a ``band_deformed`` event when deformed beyond this
    blocked_holdoff_s: NonNegative = 1.0  # at most one ``path_blocked`` per this long


class ExpectSpec(Strict):
    """Acceptance bounds the run is judged by; omitted bounds are not checked."""

    max_collisions: Annotated[int, Field(ge=0)] = 0
    max_collisions_robot_at_fault: Annotated[int, Field(ge=0)] | None = None
    max_driven_over_shortest: Positive | None = None  # navigation.driven_over_shortest
    min_efficiency: Positive | None = None  # navigation.efficiency
    max_replans_per_goal: NonNegative | None = None  # navigation.replans_per_goal
    localization_mean_m: Positive | None = None
    localization_max_m: Positive | None = None
    localization_mean_yaw_rad: Positive | None = None
    min_distance_m: NonNegative | None = None
    max_convergence_s: Positive | None = None  # belief within 0.05 m of truth by then, for good
    # sim seconds the localizer reported tracking with a true error above 0.5 m
    max_confident_wrong_s: NonNegative | None = 0.0
    # the localizer must have become confident at least once; default: when a task drives on
    # the belief (route, navigate, tour)
    require_confident: bool | None = None
    max_first_fix_s: Positive | None = None  # first tracking within 0.1 m of the truth by then
    max_moved_before_fix_m: NonNegative | None = None  # ... having moved at most this far
    # Fault bounds (each [[faults]] entry is judged by its kind's bounds; see the README)
    max_lost_detection_s: Positive = 3.0  # kidnap: localization_lost this soon after
    max_relocalization_s: Positive = 20.0  # kidnap: tracking within 0.1 m this soon after
    max_moved_while_lost_m: NonNegative = 0.5  # kidnap: the base moves at most this meanwhile
    max_stale_stop_s: Positive = 0.1  # laser: the controller stops this soon after stale
    max_slip_error_m: Positive = 0.1  # odometry_slip: belief error bound during and after


# ---- arm (issue #5): the [arm] block and the reach / arm_experiment tasks ----------------
# Kept together and apart from the navigation models: the arm actor, the head actor, the
# simulated arm's calibration errors and the arm task runners read only these.

Vector3 = tuple[Finite, Finite, Finite]


class ArmGridSpec(Strict):
    """The arm free-space grid G_A (paper 2.4): a box in ``base_link`` (metres), its cell size.

    The grid is built once (``python -m robocog armgrid build``, or at the first run that
    needs it) and kept in the data directory, one file per robot and grid layout.
    """

    resolution: Annotated[float, Field(ge=0.01, le=0.5, allow_inf_nan=False)] = 0.05
    lower: Vector3 = (0.30, -0.55, 0.70)
    upper: Vector3 = (0.65, 0.10, 1.20)

    @model_validator(mode="after")
    def _box_not_empty(self) -> ArmGridSpec:
        if any(high <= low for low, high in zip(self.lower, self.upper, strict=True)):
            raise ValueError(f"upper {self.upper} must exceed lower {self.lower} on every axis")
        return self


class ArmServoSpec(Strict):
    """The visual servo (paper 2.6): stop when the hand *as seen* is within ``tol_m`` metres
    and ``tol_rad`` radians of the target, or give up after ``max_iterations`` measurements
    or ``timeout_s`` sim seconds per reach. ``gain`` in (0, 1] (1: the paper's update).
    ``update``: ``"model"`` estimates the arm's encoder offsets and joint-origin displacements
    from the measurements (:mod:`robocog.arm.calibration`); ``"broyden"`` and ``"constant"``
    correct the hand pose by a secant or a constant error model (:mod:`robocog.arm.servo`)."""

    tol_m: Positive = 0.005
    tol_rad: Positive = 0.1
    max_iterations: Annotated[int, Field(ge=1, le=100)] = 15
    gain: Annotated[float, Field(gt=0.0, le=1.0)] = 1.0
    timeout_s: Positive = 30.0
    update: Literal["model", "broyden", "constant"] = "model"


class ArmSpec(Strict):
    """The arm, the head and the simulated arm's calibration errors.

    ``level`` (0 = none) and ``backlash_rad`` are injected into the *simulated* arm only
    (paper 3.2): each encoder off by level x 1.5 deg (random sign), each joint origin moved by
    level x 5 mm (random direction), drawn from ``calibration_seed`` (default: the scenario's
    seed); backlash is a dead band of that width on every direction reversal. The model the
    arm plans with stays nominal. ``enabled``: None runs the arm and head actors when a task
    needs them or the web page is served. Camera: the head camera image the servo measures
    (vertical ``camera_fov_deg``); ``camera_roi_margin_m``: read out only the window around
    where the hand tag and the target's markers are expected, this far around them (metres,
    at their depth; 0: the whole image each time; a hand not found in it is looked for in a
    whole image). ``max_joint_speed``: rad/s of the fastest joint along a path.
    """

    enabled: bool | None = None
    level: Annotated[int, Field(ge=0, le=10)] = 0
    backlash_rad: Annotated[float, Field(ge=0.0, le=0.1, allow_inf_nan=False)] = 0.0
    calibration_seed: Annotated[int, Field(ge=0)] | None = None
    rate_hz: Rate = 30.0
    head_rate_hz: Rate = 20.0
    max_joint_speed: Positive = 1.0
    learn: bool = True  # remember the servo's corrections per grid cell (saved with the grid)
    learning_optional: bool = False  # a grid that cannot be saved does not fail the run
    settle_rad: Positive = 0.002  # joints count as arrived within this of their command...
    settle_velocity: Positive = 0.02  # ... and slower than this (rad/s)
    settle_timeout_s: Positive = 2.0
    camera_width: Annotated[int, Field(ge=64, le=4096)] = 640
    camera_height: Annotated[int, Field(ge=48, le=4096)] = 480
    camera_fov_deg: Annotated[float, Field(gt=5.0, lt=170.0)] = 60.0
    camera_roi_margin_m: Annotated[float, Field(ge=0.0, le=1.0, allow_inf_nan=False)] = 0.06
    grid: ArmGridSpec = ArmGridSpec()
    servo: ArmServoSpec = ArmServoSpec()


class ReachTarget(Strict):
    """A hand pose in ``base_link``: position (m) and roll, pitch, yaw (rad, fixed axes)."""

    x: Finite
    y: Finite
    z: Finite
    roll: Finite = 0.0
    pitch: Finite = 0.0
    yaw: Finite = 0.0


class ReachTask(Strict):
    """Reach each target in turn (grid path, then the visual servo unless ``servo`` is false).

    ``marker``: show a visual-only target tag plate at each target (world setup in the
    simulator), so the servo sees the target too; without it the servo uses the target
    mapped into the camera through the InnerModel. Fails on the first target not reached
    within the servo's tolerance or ``timeout_s`` sim seconds (default ``arm.servo.timeout_s``).
    """

    kind: Literal["reach"]
    targets: list[ReachTarget] = Field(min_length=1)
    servo: bool = True
    marker: bool = True
    timeout_s: Positive | None = None


class ArmExperimentTask(Strict):
    """The paper's arm experiment (3.2): ``trials`` random target poses at each calibration
    ``level``, closed loop, with the open-loop result of each reach as the baseline.

    Targets: positions uniform in the box ``box_lower``..``box_upper`` (``base_link``, m),
    orientation ``orientation`` (roll, pitch, yaw, rad) tilted about a random axis by up to
    ``tilt_rad``; the same seeded targets at every level. Learning is off in the main trials
    (the paper's loop); afterwards ``learning_targets`` of them are reached twice at
    ``learning_level`` (default: the last level) with learning on, from an empty memory.
    The run is judged on the *true* errors: at least ``min_success_rate`` of the trials of a
    level (one value, or one per level) within ``success_m`` and ``success_rad``, a median of
    at most ``max_median_iterations``, and a second learning pass needing at most
    ``max_learning_ratio`` of the first pass's iterations. ``plots``: one PNG per level next
    to the report (needs matplotlib).
    """

    kind: Literal["arm_experiment"]
    levels: list[Annotated[int, Field(ge=0, le=10)]] = Field(default=[1, 2, 3, 4, 5, 6], min_length=1)
    trials: Annotated[int, Field(ge=1, le=10000)] = 100
    box_lower: Vector3 = (0.50, -0.30, 0.82)
    box_upper: Vector3 = (0.60, -0.12, 0.98)
    orientation: Vector3 = (0.0, -1.2208, -2.6416)  # palm down, turned in, tag to the head
    tilt_rad: Annotated[float, Field(ge=0.0, le=1.0)] = 0.2
    learning_targets: Annotated[int, Field(ge=0, le=1000)] = 20
    learning_level: Annotated[int, Field(ge=0, le=10)] | None = None
    success_m: Positive = 0.005
    success_rad: Positive = 0.1
    min_success_rate: Annotated[float, Field(ge=0.0, le=1.0)] | list[
        Annotated[float, Field(ge=0.0, le=1.0)]
    ] | None = None
    max_median_iterations: Positive | None = None
    max_learning_ratio: Positive | None = None
    plots: bool = True

    @model_validator(mode="after")
    def _consistent(self) -> ArmExperimentTask:
        if any(high < low for low, high in zip(self.box_lower, self.box_upper, strict=True)):
            raise ValueError(f"box_upper {self.box_upper} must not be below box_lower")
        if isinstance(self.min_success_rate, list) and len(self.min_success_rate) != len(
            self.levels
        ):
            raise ValueError(
                f"min_success_rate has {len(self.min_success_rate)} values for "
                f"{len(self.levels)} levels"
            )
        return self

    def success_rate_for(self, index: int) -> float | None:
        """The minimum success rate of the ``index``-th level, None if not judged."""
        if isinstance(self.min_success_rate, list):
            return self.min_success_rate[index]
        return self.min_success_rate


# ---- end of the arm section ----------------------------------------------------------------


class BringTask(Strict):
    """BringMe (issue #10): fetch ``object`` from table ``from`` and put it down at ``place``
    (world, metres) on table ``to``; ``trials`` times. Each trial after the first re-places
    the object (world set-up) at a seeded random spot within ``jitter_m`` of its
    ``position`` on its table, and the robot sets off from wherever it is. A trial fails
    after ``timeout_s`` sim seconds. Judged by the evaluator on the truth: the object upright
    (tilt < ``max_tilt_rad``) on ``to`` within ``place_tolerance_m`` of ``place``, not in
    the hand, no collision of the base."""

    kind: Literal["bring"]
    object: str = Field(min_length=1)
    from_: str = Field(alias="from", min_length=1)
    to: str = Field(min_length=1)
    place: Point
    trials: Annotated[int, Field(ge=1, le=1000)] = 1
    jitter_m: NonNegative = 0.0
    timeout_s: Positive = 180.0
    place_tolerance_m: Positive = 0.05
    max_tilt_rad: Positive = 0.2
    min_success_rate: Annotated[float, Field(ge=0.0, le=1.0)] | None = None


Task = Annotated[
    DriveTask | IdleTask | RouteTask | NavigateTask | TourTask | ReachTask | ArmExperimentTask
    | BringTask,
    Field(discriminator="kind"),
]


# ---- faults (issue #12): what goes wrong, injected by the simulator and the runtime ----------
# World, not knowledge: no algorithm actor is given these; the simulator driver applies the
# sensor and motion faults, the runtime the actor crash, the evaluator records them.


class KidnapFault(Strict):
    """The robot is carried away: teleported to ``to`` (x, y m, yaw rad, world), nothing told.

    It lands at the first laser instant at or after ``at_s``, so the first scan after it is
    taken at the new place."""

    kind: Literal["kidnap"]
    at_s: NonNegative
    to: PlanarPose


class SensorFault(Strict):
    """No scans (``laser_dropout``), the last scan repeated with its old stamp
    (``laser_freeze``), or black camera images (``camera_blackout``) for ``duration_s``."""

    kind: Literal["laser_dropout", "laser_freeze", "camera_blackout"]
    at_s: NonNegative
    duration_s: Positive


class OdometrySlipFault(Strict):
    """Odometry reports ``scale`` times the true motion for ``duration_s``."""

    kind: Literal["odometry_slip"]
    at_s: NonNegative
    duration_s: Positive
    scale: Annotated[float, Field(gt=0.0, le=10.0, allow_inf_nan=False)]


class ActorCrashFault(Strict):
    """The named actor raises in its first step at or after ``at_s`` (the supervisor's job)."""

    kind: Literal["actor_crash"]
    at_s: NonNegative
    actor: str = Field(min_length=1)


Fault = Annotated[
    KidnapFault | SensorFault | OdometrySlipFault | ActorCrashFault,
    Field(discriminator="kind"),
]


class Scenario(Strict):
    name: str = Field(min_length=1)
    seed: Annotated[int, Field(ge=0)] = 0
    duration_s: Annotated[float, Field(gt=0.0, le=1e6, allow_inf_nan=False)] = 600.0
    map: MapSpec
    world: WorldSpec = WorldSpec()
    robot: RobotSpec
    sim: SimSpec = SimSpec()
    localization: LocalizationSpec = LocalizationSpec()
    apriltag_loc: AprilLocSpec = AprilLocSpec()
    planner: PlannerSpec = PlannerSpec()
    band: BandSpec = BandSpec()
    expect: ExpectSpec = ExpectSpec()
    arm: ArmSpec = ArmSpec()
    tasks: list[Task] = Field(min_length=1)
    faults: list[Fault] = []

    @model_validator(mode="after")
    def _faults_within_the_run(self) -> Scenario:
        for index, fault in enumerate(self.faults):
            if fault.at_s >= self.duration_s:
                raise ValueError(
                    f"faults[{index}].at_s {fault.at_s:g} s is not before duration_s "
                    f"{self.duration_s:g} s"
                )
            if isinstance(fault, KidnapFault):
                clearance = self._clearance(fault.to[:2])
                limit = self.robot.radius + 0.5 * self.map.wall_thickness
                if not self._inside_map(fault.to[:2]):
                    raise ValueError(f"faults[{index}].to {tuple(fault.to[:2])} is outside the map")
                if clearance < limit:
                    raise ValueError(
                        f"faults[{index}].to {tuple(fault.to[:2])} is {clearance:.3f} m from an "
                        f"obstacle; expected at least {limit:.3f} m (robot radius + half a wall)"
                    )
        return self

    def _clearance(self, point: tuple[float, ...]) -> float:
        obstacles = [self.map.array()] + [
            box_segments(np.asarray(b.center), np.asarray(b.size), b.yaw) for b in self.world.boxes
        ]
        return float(point_segment_distance(np.asarray(point, dtype=float), np.vstack(obstacles)).min())

    def knowledge(self) -> Knowledge:
        """What the robot is given (see the module docstring)."""
        return knowledge_of(self)

    def truth(self) -> World:
        """What only the simulator and the evaluator know (see the module docstring)."""
        return world_of(self)

    def split(self) -> tuple[Knowledge, World]:
        return knowledge_of(self), world_of(self)

    @model_validator(mode="after")
    def _route_speed_within_robot_limit(self) -> Scenario:
        for index, task in enumerate(self.tasks):
            speed = task.speed if isinstance(task, RouteTask) else None
            if speed is not None and speed > self.robot.max_speed:
                raise ValueError(
                    f"tasks[{index}].speed {speed:g} m/s exceeds robot.max_speed "
                    f"{self.robot.max_speed:g} m/s"
                )
        return self

    @model_validator(mode="after")
    def _objects_and_bring_tasks_name_what_exists(self) -> Scenario:
        names = [item.name for item in self.world.objects]
        for index, item in enumerate(self.world.objects):
            if names.count(item.name) > 1:
                raise ValueError(f"world.objects[{index}].name {item.name!r} is used twice")
            table = self.map.table(item.on)
            if table is None:
                raise ValueError(f"world.objects[{index}].on: no table named {item.on!r} in map.tables")
            if not table.contains(item.position, item.radius):
                raise ValueError(
                    f"world.objects[{index}].position {tuple(item.position)} is not on table "
                    f"{item.on!r} (at least its radius inside the edges)"
                )
        for index, task in enumerate(self.tasks):
            if not isinstance(task, BringTask):
                continue
            if self.world.object(task.object) is None:
                raise ValueError(f"tasks[{index}].object: no object named {task.object!r} in world.objects")
            for key, name in (("from", task.from_), ("to", task.to)):
                if self.map.table(name) is None:
                    raise ValueError(f"tasks[{index}].{key}: no table named {name!r} in map.tables")
            to = self.map.table(task.to)
            assert to is not None
            if not to.contains(task.place, self.world.object(task.object).radius):  # type: ignore[union-attr]
                raise ValueError(f"tasks[{index}].place {tuple(task.place)} is not on table {task.to!r}")
        return self

    @model_validator(mode="after")
    def _robot_starts_in_free_space(self) -> Scenario:
        start = np.asarray(self.robot.start[:2], dtype=float)
        lines, offset = self.map.obstacles()
        obstacles = [lines] + [
            box_segments(np.asarray(b.center), np.asarray(b.size), b.yaw) for b in self.world.boxes
        ]
        clearance = float(point_segment_distance(start, np.vstack(obstacles)).min())
        limit = self.robot.radius + offset
        if clearance < limit:
            what = "robot radius + half a wall" if offset > 0 else "robot radius"
            raise ValueError(
                f"robot.start {tuple(self.robot.start[:2])} is {clearance:.3f} m from an "
                f"obstacle; expected at least {limit:.3f} m ({what})"
            )
        occupancy = self.map.occupancy
        if occupancy is not None and not occupancy.is_free(start.reshape(1, 2))[0]:
            raise ValueError(
                f"robot.start {tuple(self.robot.start[:2])} is not in a free cell of map.ros_map"
            )
        for key, point in (("robot.start", self.robot.start), ("robot.belief", self.robot.belief)):
            if point is not None and not self._inside_map(point[:2]):
                raise ValueError(
                    f"{key} {tuple(point[:2])} is outside the map (no wall around it in "
                    "every direction)"
                )
        return self

    def _inside_map(self, point: tuple[float, ...]) -> bool:
        """Whether walls surround ``point`` (x, y) in every one of 16 directions."""
        from robocog.localization.raycast import raycast

        directions = np.linspace(-np.pi, np.pi, 16, endpoint=False)
        ranges = raycast(np.asarray(point, dtype=float), directions, self.map.faces())
        return bool(np.all(np.isfinite(ranges)))


# ---- the two views: what the robot knows, what the world is -------------------------------


class RobotKnowledge(Strict):
    """The robot as it is told about itself: description, limits, sensors, initial belief."""

    urdf: str
    belief: PlanarPose  # the initial estimate [x, y, yaw], world frame (never the truth)
    radius: Positive
    max_speed: Positive
    max_turn: Positive
    max_accel: Positive
    max_angular_accel: Positive
    odometry_noise: OdometryNoise
    laser: LaserSpec


class ArmKnowledge(Strict):
    """The arm and head parameters, without the errors injected into the simulated arm."""

    enabled: bool | None
    rate_hz: Positive
    head_rate_hz: Positive
    max_joint_speed: Positive
    learn: bool
    learning_optional: bool
    settle_rad: Positive
    settle_velocity: Positive
    settle_timeout_s: Positive
    camera_width: int
    camera_height: int
    camera_fov_deg: float
    camera_roi_margin_m: float
    grid: ArmGridSpec
    servo: ArmServoSpec


class Knowledge(Strict):
    """Everything a deployed robot is given; algorithm actors are built from this only."""

    name: str
    seed: int
    duration_s: Positive
    map: MapSpec
    tags: list[TagSpec]  # the surveyed tag map
    robot: RobotKnowledge
    sim: SimSpec  # the rates: physics tick, driver (commands, odometry), evaluator
    localization: LocalizationSpec
    apriltag_loc: AprilLocSpec
    planner: PlannerSpec
    band: BandSpec
    arm: ArmKnowledge
    tasks: list[Task]
    objects: list[ObjectModel] = []  # what the robot may know of them: name, shape, size, colour


class ArmErrors(Strict):
    """The calibration errors injected into the simulated arm (see :class:`ArmSpec`)."""

    level: int
    backlash_rad: float
    calibration_seed: int  # resolved: the scenario's seed when the file gives none


class World(Strict):
    """What only the simulator and the evaluator know; never given to an algorithm actor.

    New world fields (object placements, faults) go here, built in :meth:`Scenario.split`.
    """

    start: PlanarPose  # the true start [x, y, yaw], world frame
    boxes: list[BoxSpec]
    people: list[PersonSpec]
    tags: list[TagSpec]  # where the tags really hang
    arm: ArmErrors
    expect: ExpectSpec  # the bounds the evaluator judges by
    faults: list[Fault] = []  # injected by the simulator and the runtime, judged by the evaluator
    objects: list[ObjectSpec] = []  # where the objects stand and their mass


ARM_WORLD_FIELDS = ("level", "backlash_rad", "calibration_seed")
ROBOT_WORLD_FIELDS = ("start",)


def _fields(model: BaseModel, names: Any) -> dict[str, Any]:
    return {name: getattr(model, name) for name in names}


def initial_belief(scenario: Scenario) -> tuple[float, float, float]:
    """``robot.belief``, or the start plus a seeded draw from ``localization.initial_std``."""
    if scenario.robot.belief is not None:
        return tuple(float(v) for v in scenario.robot.belief)  # type: ignore[return-value]
    rng = np.random.default_rng([scenario.seed, zlib.crc32(b"initial_belief")])
    error = rng.normal(0.0, 1.0, 3) * np.asarray(scenario.localization.initial_std, dtype=float)
    x, y, yaw = (np.asarray(scenario.robot.start, dtype=float) + error).tolist()
    return (x, y, math.atan2(math.sin(yaw), math.cos(yaw)))


def knowledge_of(scenario: Scenario) -> Knowledge:
    robot = scenario.robot
    arm = scenario.arm
    return Knowledge(
        name=scenario.name,
        seed=scenario.seed,
        duration_s=scenario.duration_s,
        map=scenario.map,
        tags=list(scenario.world.tags),
        robot=RobotKnowledge(
            belief=initial_belief(scenario),
            **_fields(robot, (n for n in RobotKnowledge.model_fields if n != "belief")),
        ),
        sim=scenario.sim,
        localization=scenario.localization,
        apriltag_loc=scenario.apriltag_loc,
        planner=scenario.planner,
        band=scenario.band,
        arm=ArmKnowledge(**_fields(arm, ArmKnowledge.model_fields)),
        tasks=list(scenario.tasks),
        objects=[item.model() for item in scenario.world.objects],
    )


def world_of(scenario: Scenario) -> World:
    arm = scenario.arm
    seed = arm.calibration_seed if arm.calibration_seed is not None else scenario.seed
    return World(
        start=scenario.robot.start,
        boxes=list(scenario.world.boxes),
        people=list(scenario.world.people),
        tags=list(scenario.world.tags),
        arm=ArmErrors(level=arm.level, backlash_rad=arm.backlash_rad, calibration_seed=seed),
        expect=scenario.expect,
        faults=list(scenario.faults),
        objects=list(scenario.world.objects),
    )


def _task_kinds() -> frozenset[str]:
    """The tags of the task and fault unions (pydantic puts them in error locations)."""
    models = [*get_args(get_args(Task)[0]), *get_args(get_args(Fault)[0])]
    return frozenset(
        kind for model in models for kind in get_args(model.model_fields["kind"].annotation)
    )


def _key_path(location: tuple[Any, ...]) -> str:
    parts: list[str] = []
    for item in location:
        if isinstance(item, int):
            parts[-1:] = [f"{parts[-1] if parts else ''}[{item}]"]
        elif isinstance(item, str) and item in _task_kinds():  # tags of the task union
            continue
        else:
            parts.append(str(item))
    return ".".join(parts) or "(top level)"


def _describe(error: dict[str, Any]) -> str:
    key = _key_path(tuple(error["loc"]))
    kind = error["type"]
    if kind == "missing":
        return f"{key}: required key is missing"
    if kind == "extra_forbidden":
        return f"{key}: unknown key"
    if kind == "union_tag_invalid":
        expected = error.get("ctx", {}).get("expected_tags", "")
        what = "fault" if key.startswith("faults") else "task"
        return f"{key}.kind: unknown {what} kind {error['input'].get('kind')!r}; expected one of {expected}"
    if kind == "union_tag_not_found":
        return f"{key}.kind: required key is missing"
    message = error["msg"].removeprefix("Value error, ")
    return f"{key}: {message} (got {error.get('input')!r})" if kind != "value_error" else (
        f"{key}: {message}"
    )


def parse_scenario(
    data: dict[str, Any], source: str = "<scenario>", path: str | Path | None = None
) -> Scenario:
    """Validate a scenario mapping; raise ScenarioError naming ``source`` and the key.

    ``path``: the scenario file, against which ``map.ros_map`` is resolved (default: the
    bundled scenarios folder).
    """
    context = {"scenario_path": Path(path)} if path is not None else None
    try:
        return Scenario.model_validate(data, context=context)
    except ValidationError as exc:
        # The most specific error first: an unknown key (a typo) explains the missing key
        # it implies; a missing key last.
        rank = {"extra_forbidden": 0, "missing": 2, "union_tag_not_found": 2}
        errors = sorted(exc.errors(), key=lambda error: rank.get(error["type"], 1))
        first = _describe(errors[0])
        more = f" (and {len(errors) - 1} more)" if len(errors) > 1 else ""
        raise ScenarioError(f"{source}: {first}{more}") from None


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario TOML file."""
    path = Path(path)
    if path.is_dir():
        raise ScenarioError(f"{path}: is a directory, not a scenario file")
    if not path.is_file():
        raise ScenarioError(f"{path}: scenario file not found")
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{path}: not valid TOML: {exc}") from None
    except UnicodeDecodeError:
        raise ScenarioError(f"{path}: not a UTF-8 text file") from None
    return parse_scenario(data, str(path), path)


def resolve_asset(scenario_path: str | Path, relative: str) -> Path:
    """An asset path from a scenario: relative to the scenario's folder, else the bundled one."""
    candidate = Path(relative)
    if candidate.is_absolute():
        return candidate
    local = Path(scenario_path).resolve().parent / candidate
    if local.exists():
        return local
    return bundled_scenarios_dir() / candidate


def bundled_scenarios_dir() -> Path:
    return Path(__file__).resolve().parent.parent / "scenarios"

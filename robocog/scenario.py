"""Scenario files: TOML validated by pydantic, with errors a person can act on.

A scenario says what the robot knows (the map), what is really there (the world: map walls
plus unmodeled boxes and people), where the robot starts, and what it must do (tasks).
Every model forbids unknown keys, so a typo is an error and not a silently ignored key.
:func:`load_scenario` turns any failure into a :class:`ScenarioError` whose one-line message
names the file, the key and what was expected; the CLI prints that line, no traceback.
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path
from typing import Annotated, Any, Literal, Union

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from robocog.geometry import box_segments, point_segment_distance

Finite = Annotated[float, Field(allow_inf_nan=False)]
Positive = Annotated[float, Field(gt=0.0, allow_inf_nan=False)]
NonNegative = Annotated[float, Field(ge=0.0, allow_inf_nan=False)]
Point = tuple[Finite, Finite]
PlanarPose = tuple[Finite, Finite, Finite]


class ScenarioError(ValueError):
    """A scenario that cannot be used; the message is one line naming file and key."""


class Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class MapSpec(Strict):
    """What the robot knows: walls and furniture as 2D segments, metres, world frame."""

    segments: list[tuple[Finite, Finite, Finite, Finite]] = Field(min_length=1)
    wall_thickness: Positive = 0.1
    wall_height: Positive = 1.0

    @field_validator("segments")
    @classmethod
    def _no_degenerate_segment(cls, segments: list[tuple[float, ...]]) -> list[tuple[float, ...]]:
        for index, (x1, y1, x2, y2) in enumerate(segments):
            if math.hypot(x2 - x1, y2 - y1) < 1e-6:
                raise ValueError(f"segment {index} has zero length")
        return segments

    def array(self) -> np.ndarray:
        return np.asarray(self.segments, dtype=float)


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


class TagSpec(Strict):
    """An AprilTag (tag36h11) on a wall: centre at height z, facing along yaw."""

    id: Annotated[int, Field(ge=0, le=586)]
    position: tuple[Finite, Finite, Finite]
    yaw: Finite
    size: Positive = 0.16


class WorldSpec(Strict):
    boxes: list[BoxSpec] = []
    people: list[PersonSpec] = []
    tags: list[TagSpec] = []


class OdometryNoise(Strict):
    """Odometry error model: slip grows with distance travelled and with turning."""

    translation_per_m: NonNegative = 0.02  # std of distance error per metre travelled
    rotation_per_rad: NonNegative = 0.02  # std of heading error per radian turned
    rotation_per_m: NonNegative = 0.005  # std of heading error (rad) per metre travelled
    bias_scale: NonNegative = 0.0  # systematic scale error of the wheels (fraction)


class LaserSpec(Strict):
    fov_deg: Annotated[float, Field(gt=0.0, le=360.0)] = 270.0
    resolution_deg: Positive = 0.5
    min_range_m: NonNegative = 0.05
    max_range_m: Positive = 10.0
    noise_std_m: NonNegative = 0.01
    rate_hz: Positive = 10.0


class RobotSpec(Strict):
    urdf: str = "robots/ursus.urdf"  # relative to the scenarios folder, or absolute
    start: PlanarPose
    belief: PlanarPose | None = None  # initial estimate; defaults to start
    radius: Positive = 0.3  # footprint radius used for planning and the start check
    max_speed: Positive = 0.6  # m/s
    max_turn: Positive = 1.2  # rad/s
    max_accel: Positive = 1.0  # m/s^2
    max_angular_accel: Positive = 3.0  # rad/s^2
    odometry_noise: OdometryNoise = OdometryNoise()
    laser: LaserSpec = LaserSpec()

    @property
    def initial_belief(self) -> tuple[float, float, float]:
        return self.belief if self.belief is not None else self.start


class SimSpec(Strict):
    physics_hz: Positive = 240.0
    driver_hz: Positive = 60.0  # base commands, odometry and joint states
    evaluator_hz: Positive = 10.0


class DriveCommand(Strict):
    """Hold a base velocity (robot frame) for a duration."""

    vx: Finite = 0.0  # m/s forward
    vy: Finite = 0.0  # m/s left
    wz: Finite = 0.0  # rad/s counter-clockwise
    duration_s: Positive


class DriveTask(Strict):
    kind: Literal["drive"]
    commands: list[DriveCommand] = Field(min_length=1)


class ExpectSpec(Strict):
    """Acceptance bounds the run is judged by; omitted bounds are not checked."""

    max_collisions: Annotated[int, Field(ge=0)] = 0
    localization_mean_m: Positive | None = None
    localization_max_m: Positive | None = None
    localization_mean_yaw_rad: Positive | None = None
    min_distance_m: NonNegative | None = None


Task = Annotated[Union[DriveTask], Field(discriminator="kind")]


class Scenario(Strict):
    name: str = Field(min_length=1)
    seed: Annotated[int, Field(ge=0)] = 0
    duration_s: Positive = 600.0
    map: MapSpec
    world: WorldSpec = WorldSpec()
    robot: RobotSpec
    sim: SimSpec = SimSpec()
    expect: ExpectSpec = ExpectSpec()
    tasks: list[Task] = Field(min_length=1)

    @model_validator(mode="after")
    def _robot_starts_in_free_space(self) -> Scenario:
        start = np.asarray(self.robot.start[:2], dtype=float)
        obstacles = [self.map.array()] + [
            box_segments(np.asarray(b.center), np.asarray(b.size), b.yaw) for b in self.world.boxes
        ]
        clearance = float(point_segment_distance(start, np.vstack(obstacles)).min())
        limit = self.robot.radius + 0.5 * self.map.wall_thickness
        if clearance < limit:
            raise ValueError(
                f"robot.start {tuple(self.robot.start[:2])} is {clearance:.3f} m from an "
                f"obstacle; expected at least {limit:.3f} m (robot radius + half a wall)"
            )
        return self


def _key_path(location: tuple[Any, ...]) -> str:
    parts: list[str] = []
    for item in location:
        if isinstance(item, int):
            parts[-1:] = [f"{parts[-1] if parts else ''}[{item}]"]
        elif item in ("drive",):  # discriminator tags of the task union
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
        return f"{key}.kind: unknown task kind {error['input'].get('kind')!r}; expected one of {expected}"
    if kind == "union_tag_not_found":
        return f"{key}.kind: required key is missing"
    message = error["msg"].removeprefix("Value error, ")
    return f"{key}: {message} (got {error.get('input')!r})" if kind != "value_error" else (
        f"{key}: {message}"
    )


def parse_scenario(data: dict[str, Any], source: str = "<scenario>") -> Scenario:
    """Validate a scenario mapping; raise ScenarioError naming ``source`` and the key."""
    try:
        return Scenario.model_validate(data)
    except ValidationError as exc:
        errors = exc.errors()
        first = _describe(errors[0])
        more = f" (and {len(errors) - 1} more)" if len(errors) > 1 else ""
        raise ScenarioError(f"{source}: {first}{more}") from None


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario TOML file."""
    path = Path(path)
    if not path.is_file():
        raise ScenarioError(f"{path}: scenario file not found")
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{path}: not valid TOML: {exc}") from None
    except UnicodeDecodeError:
        raise ScenarioError(f"{path}: not a UTF-8 text file") from None
    return parse_scenario(data, str(path))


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

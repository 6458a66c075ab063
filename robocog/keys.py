"""The blackboard's keys and the data flow between the actors, in one place.

Two tables, both plain data:

* :data:`KEYS` -- every key (or ``prefix/*`` family) with its value type, its one writer, the
  actors that read it, and what it means. Actors still declare their ``reads`` and
  ``writes`` themselves (the runtime builds their clients from those); ``tests/test_keys.py``
  checks that the declarations and this table agree both ways, and that the README's key
  table is :func:`markdown_table` (regenerate it with ``python -m robocog.keys``).
* :data:`PIPELINE` -- the step order within one instant, by stage of the data flow:
  sensors -> mission -> estimation -> planning -> control -> evaluation. The runtime sorts
  actors by it (``actors/runtime.py``); an actor names its stage with ``stage = ...``.

Why the mission (task runners) steps before estimation: a task reacts to the answers of the
previous instant (``controller/status``, ``planner/status``, goal events) and its new goal or
route is taken up by the planner and the controller in the same instant. The band steps
before the planner so that a ``path_blocked`` it posts is answered by a replan in the same
instant; the arm before the head so that a new ``look_at`` point is followed at once.
AprilLoc is evaluation-only (it never touches the belief) and steps with the evaluators.

A key pattern may name one path segment with ``<name>`` (``tf/<joint>``): the joints come
from the URDF.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

SENSORS, MISSION, ESTIMATION, PLANNING, CONTROL, EVALUATION = (
    "sensors",
    "mission",
    "estimation",
    "planning",
    "control",
    "evaluation",
)

# Stages in data-flow order; within a stage, the known actors in this order, then any other
# actor of that stage in the order it was given to the runtime.
PIPELINE: tuple[tuple[str, tuple[str, ...]], ...] = (
    (SENSORS, ("sim",)),
    (MISSION, ("task",)),
    (ESTIMATION, ("localizer",)),
    (PLANNING, ("tracker", "band", "planner")),
    (CONTROL, ("controller", "arm", "head")),
    (EVALUATION, ("apriltag_loc", "evaluator", "arm_recorder", "bring_recorder", "recorder")),
)
STAGES: tuple[str, ...] = tuple(stage for stage, _ in PIPELINE)


def step_rank(name: str, stage: str) -> tuple[int, int]:
    """Sort key of an actor within one instant: its stage, then its place in the stage."""
    if stage not in STAGES:
        raise ValueError(f"actor {name!r}: unknown stage {stage!r}; one of {list(STAGES)}")
    index = STAGES.index(stage)
    members = PIPELINE[index][1]
    return index, members.index(name) if name in members else len(members)


@dataclass(frozen=True)
class Key:
    """One blackboard key or ``prefix/*`` family."""

    pattern: str
    type: str
    writer: str
    readers: tuple[str, ...]
    what: str
    wall_clock: tuple[str, ...] = ()  # fields of a dict value that depend on the wall clock


FRAMES_WRITER = "each node's owner"
KEYS: tuple[Key, ...] = (
    # -- sensors: the simulator (on a robot: the drivers) -----------------------------------
    Key("odom/pose", "ndarray (3,)", "sim", ("localizer", "evaluator", "recorder"),
        "odometry pose `(x, y, yaw)` in the odometry frame, noisy"),
    Key("laser/scan", "Scan", "sim", ("localizer", "tracker", "controller", "band", "recorder"),
        "`Scan(stamp, ranges, angles)` in the laser frame, metres"),
    Key("joints/state", "dict[str, float]", "sim", ("task", "arm"),
        "measured joint angles, rad (the fingers' openings, m)"),
    Key("camera/image", "CameraImage", "sim", ("task", "arm", "apriltag_loc", "recorder"),
        "head camera image rendered on a `camera_request` event"),
    Key("tf/<joint>", "Mat4", "sim", (), "the robot's joint transforms in the InnerModel"),
    Key("truth/*", "various", "sim", ("evaluator", "arm_recorder", "bring_recorder", "recorder"),
        "ground truth: `truth/pose`, `collisions`, `collisions_at_fault`, `base_collisions` "
        "(contacts begun by the base link), `clearance`, `people`; with the arm "
        "`truth/hand` (the true hand pose with each rendered image), `truth/target`, "
        "`truth/arm_calibration` (the injected errors); with objects `truth/objects` (name -> "
        "`pose`, `touches_robot`). Read only with the `read_truth` capability"),
    # -- the InnerModel -------------------------------------------------------------------
    Key("node/*", "NodeInfo", "blackboard",
        ("task", "localizer", "tracker", "controller", "band", "planner", "apriltag_loc", "arm"),
        "the InnerModel's nodes (type, parent); added by each node's owner"),
    Key("tf/*", "Mat4", FRAMES_WRITER,
        ("task", "localizer", "tracker", "controller", "band", "apriltag_loc", "arm", "recorder"),
        "parent -> node transforms; `transform()` reads every edge between two frames"),
    Key("attr/map/*", "segments (N, 4), floats", "world", ("localizer", "controller", "task"),
        "the map node: wall segments (metres, world), `wall_thickness`, `wall_height`"),
    # -- estimation -----------------------------------------------------------------------
    Key("tf/base_link", "Mat4", "localizer", (), "the belief as world -> robot"),
    Key("belief/*", "PoseEstimate, dict", "localizer",
        ("tracker", "controller", "band", "planner", "task", "evaluator", "recorder"),
        "`belief/pose` (with covariance), `belief/status`: `state` (converging, tracking, "
        "lost), `confident`, spreads, counters"),
    Key("localizer/*", "ndarray (P, 3)", "localizer", ("recorder",), "`localizer/particles`: the CGR particles"),
    Key("people/*", "list[dict], dict", "tracker", ("controller", "band", "task", "recorder"),
        "`people/tracks`: the tracked unmapped objects, `id`, `x`, `y` (m, world), `vx`, `vy` "
        "(m/s), `speed`, `moving`, `moved`, `static_s`, `width`, `age_s`; `people/stats`"),
    # -- mission --------------------------------------------------------------------------
    Key("task/status", "dict", "task", (), "what runs: kind, index, count, progress"),
    Key("task/outcomes", "list[dict]", "task", (), "what ended, with details"),
    Key("task/teleop", "Twist or None", "task", ("controller",), "open-loop drive commands"),
    Key("task/route", "RouteRequest", "task", ("controller",), "the route to follow"),
    Key("task/look_at", "ndarray (3,) or None", "task", ("head",),
        "a point (metres, `base_link`) the bring task wants the head to look at"),
    Key("cmd/joints/gripper", "dict[str, float]", "task", ("sim",),
        "finger targets of the bring task (name -> opening, m)"),
    Key("bring/*", "dict", "task", (),
        "`bring/seen`: the markerless estimate of the object (`position` in `base_link`, "
        "`world` x, y, `confidence`, fit residual and heights); `bring/grasp`: the last grasp "
        "check (`attempt`, `ok`, `reason`, finger `gap_m`); `bring/place`: the last look after "
        "letting go (`attempt`, `verdict`)"),
    # -- planning -------------------------------------------------------------------------
    Key("path/*", "ndarray (N, 2), ...", "planner", ("controller", "band", "recorder"),
        "`path/points` the planned path (world), `path/goal`, `path/id`, `path/heading` (the "
        "goal's final heading, rad, or None)"),
    Key("planner/*", "dict", "planner", ("task",),
        "`planner/status` (ready / refused), `planner/stats` (the report's counters)",
        wall_clock=("message", "replan_wall_ms_max")),
    Key("goal/current", "dict or None", "planner", ("controller", "recorder"),
        "the goal being served"),
    Key("attr/freespace_base/*", "ndarray", "planner", ("task", "recorder"),
        "G_B in the InnerModel: node `freespace_base` with `nodes (N, 2)`, `edges (E, 2)` "
        "(row indices), `components`, `clearance`"),
    Key("band/*", "ndarray (N, 2), float, dict", "band", ("controller", "evaluator", "recorder"),
        "`band/nodes` the elastic band (world; first node the robot; empty without a path), "
        "`band/length`, `band/state` (blocked / deformation), `band/stats`"),
    # -- control --------------------------------------------------------------------------
    Key("cmd/base", "Twist", "controller", ("sim", "evaluator"),
        "base velocity `Twist(vx, vy, wz)`, robot frame"),
    Key("controller/*", "str, dict", "controller", ("task", "evaluator"),
        "`controller/state` (idle, teleop, holding, following, blocked, backing_off, "
        "arrived), `controller/status` (which path, progress, `goal_reached`)"),
    Key("cmd/joints/arm", "dict[str, float]", "arm", ("sim",),
        "arm joint targets (name -> rad, as the encoders read)"),
    Key("arm/*", "dict", "arm", ("task", "head"),
        "`arm/state`: `ready`, `phase`, the reach's `target_id` and `look_at` point; "
        "`arm/result`: the last reach's answer"),
    Key("attr/freespace_arm/*", "ndarray", "arm", ("task", "recorder"),
        "G_A: node `freespace_arm` under `base_link` with `nodes (N, 3)`, `edges (E, 2)`, "
        "`resolution`, `coverage`, `corrections`, `file`"),
    Key("cmd/joints/head", "dict[str, float]", "head", ("sim",),
        "pan and tilt (rad) that put `arm/state[\"look_at\"]` on the optical axis"),
    Key("head/*", "dict", "head", ("task", "arm"),
        "`head/status`: the point the angles were computed for"),
    # -- evaluation -----------------------------------------------------------------------
    Key("apriltag/*", "PoseEstimate, dict", "apriltag_loc", ("evaluator",),
        "`apriltag/estimate` (stamped with its image), `apriltag/status`: for the evaluator only"),
    Key("eval/summary", "dict", "evaluator", (),
        "running distance, collisions, clearance, localization error"),
    Key("arm_eval/*", "dict", "arm_recorder", (), "`arm_eval/summary`: trials filed so far"),
    Key("bring_eval/*", "dict", "bring_recorder", (),
        "`bring_eval/summary`: bring trials judged so far"),
    Key("stats/actors", "dict", "runtime", (), "per-actor statistics"),
    Key("runtime/*", "-", "runtime", (), "reserved for the runtime"),
)


def _regex(pattern: str) -> re.Pattern[str]:
    body = pattern[:-1] if pattern.endswith("*") else pattern
    text = re.sub(r"<[a-z_]+>", "\0", body)
    text = re.escape(text).replace("\0", "[^/]+")  # NUL survives re.escape unchanged
    return re.compile(text + (".*" if pattern.endswith("*") else "") + r"\Z")


def entry_for(pattern: str) -> Key | None:
    """The registry row of a declared pattern: the same pattern, or a ``<name>`` row."""
    exact = next((key for key in KEYS if key.pattern == pattern), None)
    if exact is not None:
        return exact
    return next(
        (key for key in KEYS if "<" in key.pattern and _regex(key.pattern).match(pattern)), None
    )


def covers(row: str, pattern: str) -> bool:
    """Whether every key that ``pattern`` matches is in the family of registry row ``row``."""
    if pattern.endswith("*"):
        return row.endswith("*") and pattern[:-1].startswith(row[:-1])
    return bool(_regex(row).match(pattern))


def overlaps(row: str, pattern: str) -> bool:
    """Whether some key is both in row ``row``'s family and matched by ``pattern``."""
    if covers(row, pattern):
        return True
    if pattern.endswith("*"):
        prefix = pattern[:-1]
        return row.startswith(prefix) or (row.endswith("*") and prefix.startswith(row[:-1]))
    return False


def covering(pattern: str) -> list[Key]:
    """The registry rows whose family contains every key that ``pattern`` matches."""
    return [key for key in KEYS if covers(key.pattern, pattern)]


def wall_clock_fields(key: str) -> tuple[str, ...]:
    """The wall-clock fields of ``key``'s value (left out when runs are compared)."""
    return tuple(field for row in covering(key) for field in row.wall_clock)


def markdown_table() -> str:
    """The README's key table."""
    lines = ["| key | type | writer | readers | what |", "| --- | --- | --- | --- | --- |"]
    for key in KEYS:
        readers = ", ".join(key.readers) or "-"
        lines.append(f"| `{key.pattern}` | {key.type} | {key.writer} | {readers} | {key.what} |")
    return "\n".join(lines)


if __name__ == "__main__":
    print(markdown_table())

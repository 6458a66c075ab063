"""Crossing policy: what the base does about people walking near its path.

The band bends around people, but a band cannot make a crossing person go away, and the
planner must not be asked to (replanning around someone who has already gone is what made
the robot thrash). So the controller asks this policy, each tick, about the tracker's
moving tracks (world frame, constant velocity over ``horizon_s``):

* **clear**: nobody's predicted path comes near the robot's;
* **following**: someone walks ahead in the robot's direction: keep to their pace;
* **slow** / **waiting**: someone will cross the path ahead, or paused near it (the end of
  their walk; waited for ``pause_wait_s``; waiting on their line, the robot first steps off
  it where a step clears it: a pacing person walks back along it, into the robot standing
  in a door); the robot, driving its path at
  ``cruise_speed``, would come within ``pass_gap`` (between the two discs) of them: slow
  when the meeting is far off, stop at once when it is near, and go again when the
  prediction no longer meets (the gap has opened). In a door this is giving way: whoever
  comes through it first passes first;
* **giving_way**: someone will walk into the robot *even if it stands still* (a person who
  does not yield, walking at it): step aside, perpendicular to their walk, to the side
  away from their line, if the laser shows room there to clear their line; where no side
  has that room (a door, a narrow corridor) retreat along their walk, out of their way;
  failing both, step to the roomier side; if nothing has room (**cornered**), stand still:
  a standing robot is never at fault. A way the laser does not see (behind the robot, out
  of its field of view) has little room (``blind_room_m``); retreat is never blind;
  cornered, the robot turns toward a way it cannot see yet (``turn``). The same for
  someone who walked at the robot and stopped in front of it (within ``stand_aside_gap``, less than ``stand_aside_s`` ago): a
  polite person waiting for the robot to clear their way, say in a door; waiting for each
  other would last for ever. Once chosen, a way out is kept while it has room
  (``previous_escape``): a person walking straight at the robot is on neither side, and
  choosing afresh each tick made the robot shuffle left and right in front of them.
  Not when the robot's own path carries it out of their way: driving on (from its speed
  now, at ``drive_accel`` up to ``cruise_speed``, the path within ``drive_cone`` of its
  heading) keeps ``pass_gap`` plus ``drive_margin`` from them all the way, and nobody else
  slows it. Someone coming out of a door at where the robot is, as it drives past along
  the corridor, was given way to by a step back along the corridor, against the robot's
  own way (and the way there driven twice).

Pure: numbers in, a :class:`CrossingDecision` out. Frames: world (poses, paths, tracks)
and base (laser points); metres, seconds, m/s.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from robocog.geometry import Array, Points2
from robocog.navigation.controller import front_distance

__all__ = ["CrossingConfig", "CrossingDecision", "decide", "unseen"]


@dataclass(frozen=True)
class CrossingConfig:
    robot_radius: float = 0.3
    person_radius: float = 0.25
    pass_gap: float = 0.15
    """Gap (m) between the discs the robot keeps when it drives past someone."""
    contact_gap: float = 0.1
    """Someone predicted to come this close (m, between discs) to the standing robot is
    walking into it."""
    horizon_s: float = 3.0
    step_s: float = 0.2
    cruise_speed: float = 0.5
    """The speed (m/s) the robot is assumed to drive its path at."""
    slow_after_s: float = 1.5
    """A meeting predicted later than this only slows the robot."""
    slow_scale: float = 0.5
    escape_speed: float = 0.4
    retreat_margin: float = 0.1
    """Retreating along someone's walk goes this much (m/s) faster than they walk."""
    escape_room_m: float = 0.12
    """Free travel (m) a direction needs before the robot steps that way."""
    lookout_m: float = 5.0
    """Tracks farther than this from the robot are not considered."""
    min_speed: float = 0.2
    """Tracks slower than this (m/s) are not treated as walking."""
    stand_aside_gap: float = 0.5
    """Someone who walked at the robot and stopped this close (m, between discs) in front of
    it is waiting for it: the robot gives way as if they still walked."""
    stand_aside_s: float = 8.0
    """...if they stopped less than this long ago (seconds)."""
    field_of_view: float = math.radians(270.0)
    """The laser's field of view (rad, centred ahead). A way out within ``blind_margin`` of
    its unseen sector behind has at most ``blind_room_m`` of room: the laser cannot say it
    is free (retreating far into a second person walking up behind is how the robot came
    to push someone)."""
    blind_margin: float = math.radians(20.0)
    blind_room_m: float = 0.3
    pause_wait_s: float = 2.5
    drive_cone: float = math.radians(60.0)
    """Driving on past someone walking at the robot needs the path this near its heading
    (rad): the follower translates at full speed there."""
    drive_accel: float = 0.5
    """Acceleration (m/s^2) assumed when driving on is predicted from the speed now."""
    drive_margin: float = 0.05
    """Driving on needs this much (m) more than ``pass_gap`` between the discs."""
    """Someone seen walking who stopped near the path ahead (a pause at the end of their
    walk, a person about to turn round) is waited for this long before being passed."""


@dataclass(frozen=True)
class CrossingDecision:
    mode: str  # clear, following, slow, waiting, giving_way, cornered
    scale: float  # factor on the path follower's advance, [0, 1]
    escape: Array | None = None  # (2,) world velocity, m/s, while giving way
    track_id: int | None = None
    turn: float | None = None  # a world heading (rad) to face, standing, to see a way out


CLEAR = CrossingDecision("clear", 1.0)


def _path_samples(robot: Array, path: Points2, distances: Array) -> Points2:
    """Points (T, 2) at arc lengths ``distances`` along robot -> path (world)."""
    points = np.vstack([robot, np.asarray(path, dtype=float).reshape(-1, 2)])
    hops = np.linalg.norm(np.diff(points, axis=0), axis=1)
    arc = np.concatenate([[0.0], np.cumsum(hops)])
    if arc[-1] <= 1e-9:
        return np.repeat(robot[None, :], len(distances), axis=0)
    s = np.minimum(distances, arc[-1])
    return np.column_stack([np.interp(s, arc, points[:, 0]), np.interp(s, arc, points[:, 1])])


def _room(
    points_base: Points2, yaw: float, direction: Array, radius: float,
    cfg: CrossingConfig | None = None,
) -> float:
    """Free travel (m) of the robot's disc along a world direction (2,), from the laser;
    at most ``blind_room_m`` toward what the laser does not see (``cfg``'s field of view,
    less its margin)."""
    heading = math.atan2(direction[1], direction[0]) - yaw
    if cfg is not None and cfg.field_of_view < 2.0 * math.pi:
        relative = abs(math.atan2(math.sin(heading), math.cos(heading)))
        if relative > 0.5 * cfg.field_of_view - cfg.blind_margin:
            return min(_room(points_base, yaw, direction, radius), cfg.blind_room_m)
    c, s = math.cos(heading), math.sin(heading)
    rotated = points_base @ np.array([[c, -s], [s, c]])  # into a frame whose x is `direction`
    return front_distance(rotated, radius)


def unseen(yaw: float, direction: Array, cfg: CrossingConfig) -> bool:
    """Whether a world direction (2,) lies in (or near) the laser's unseen sector."""
    heading = math.atan2(direction[1], direction[0]) - yaw
    relative = abs(math.atan2(math.sin(heading), math.cos(heading)))
    return relative > 0.5 * cfg.field_of_view - cfg.blind_margin


def decide(
    pose: Array,
    path: Points2,
    tracks: list[dict[str, Any]],
    points_base: Points2,
    config: CrossingConfig | None = None,
    previous: str = "clear",
    previous_escape: Array | None = None,
    speed: float | None = None,
) -> CrossingDecision:
    """The crossing decision for the robot at belief ``pose`` (3,) following ``path`` (N, 2),
    with the tracker's ``tracks`` (dicts with x, y, vx, vy, moving, id) and the laser's
    returns ``points_base`` (K, 2) in the base frame. ``previous``: the last decision's mode
    (giving way goes on a little longer than strictly needed, to clear the way well);
    ``previous_escape``: the last decision's escape velocity (2,), world, if it gave way.
    ``speed``: the base's speed now (m/s); without it the robot never drives on past
    someone walking at it (it gives way)."""
    cfg = config or CrossingConfig()
    robot = np.asarray(pose[:2], dtype=float)
    times = np.arange(0.0, cfg.horizon_s + 1e-9, cfg.step_s)
    ahead = _path_samples(robot, path, cfg.cruise_speed * times)
    discs = cfg.robot_radius + cfg.person_radius
    direction = ahead[min(3, len(ahead) - 1)] - robot
    norm = float(np.hypot(*direction))
    direction = direction / norm if norm > 1e-6 else np.array([math.cos(pose[2]), math.sin(pose[2])])
    decision = CLEAR
    drive = _drive_on(robot, float(pose[2]), path, direction, times, speed, previous, cfg)
    passed: list[tuple[Array, Array, int]] = []  # walking at the robot, out of the way by driving
    for track in tracks:
        position = np.array([track["x"], track["y"]], dtype=float)
        velocity = np.array([track["vx"], track["vy"]], dtype=float)
        speed = float(np.hypot(*velocity))
        if np.hypot(*(position - robot)) > cfg.lookout_m:
            continue
        if not track.get("moving") or speed < cfg.min_speed:
            walk = np.array([track.get("walk_vx", 0.0), track.get("walk_vy", 0.0)], dtype=float)
            if _waiting_for_robot(robot, position, walk, track, cfg):
                held = previous_escape if previous == "giving_way" else None
                given = _give_way(
                    pose, position, walk, points_base, cfg, int(track["id"]), held, partial=False
                )
                if given is not None:
                    return given
                continue  # no way clears their line: pass them by the band, they wait
            paused = track.get("moved") and float(track.get("static_s", 0.0)) < cfg.pause_wait_s
            near = np.linalg.norm(ahead - position, axis=1).min() < discs + cfg.pass_gap
            if paused and near and decision.scale > 0.0:
                back = _on_their_line(robot, position, walk, cfg)
                if back is not None:
                    # waiting on their line, they walk on or back along it into the robot:
                    # wait beside it (a step that clears it), not in their way
                    held = previous_escape if previous == "giving_way" else None
                    given = _give_way(
                        pose, position, back, points_base, cfg, int(track["id"]), held,
                        partial=False, retreat=False,
                    )
                    if given is not None:
                        return given
                    # no step seen clears it: the step away from their line may be one the
                    # laser does not see (behind); turn, standing, to look that way
                    look = _look_away(pose, position, back, cfg)
                    decision = CrossingDecision("waiting", 0.0, None, int(track["id"]), look)
                    continue
                decision = CrossingDecision("waiting", 0.0, None, int(track["id"]))
            continue
        person = position + times[:, None] * velocity
        stay = np.linalg.norm(person - robot, axis=1)
        contact = discs + cfg.contact_gap + (0.03 if previous == "giving_way" else 0.0)
        if stay.min() < contact and float(velocity @ (robot - position)) > 0.0:
            clear_m = discs + cfg.pass_gap + cfg.drive_margin
            if drive is not None and np.linalg.norm(person - drive, axis=1).min() >= clear_m:
                passed.append((position, velocity, int(track["id"])))
                continue
            held = previous_escape if previous == "giving_way" else None
            return _give_way(pose, position, velocity, points_base, cfg, int(track["id"]), held)
        go = np.linalg.norm(person - ahead, axis=1)
        meeting = int(np.argmin(go))
        if go[meeting] >= discs + cfg.pass_gap:
            continue
        along = float(velocity @ direction)
        gap_now = float(np.hypot(*(position - robot))) - discs
        lateral = float(np.hypot(*((position - robot) - ((position - robot) @ direction) * direction)))
        if along > 0.85 * speed and float((position - robot) @ direction) > 0.0 and lateral < discs:
            # walking ahead, our way: keep their pace, and a gap
            scale = 0.0 if gap_now < cfg.pass_gap else min(1.0, along / max(cfg.cruise_speed, 1e-6))
            candidate = CrossingDecision("following", scale, None, int(track["id"]))
        elif times[meeting] > cfg.slow_after_s:
            candidate = CrossingDecision("slow", cfg.slow_scale, None, int(track["id"]))
        else:
            candidate = CrossingDecision("waiting", 0.0, None, int(track["id"]))
        if candidate.scale < decision.scale:
            decision = candidate
    if passed and decision.scale < 1.0:
        # someone else slows or stops the robot: it will not drive out of the way after all
        position, velocity, track_id = passed[0]
        held = previous_escape if previous == "giving_way" else None
        return _give_way(pose, position, velocity, points_base, cfg, track_id, held)
    return decision


def _drive_on(
    robot: Array, yaw: float, path: Points2, direction: Array, times: Array,
    speed: float | None, previous: str, cfg: CrossingConfig,
) -> Points2 | None:
    """Where the robot (2,) will be at ``times`` (T,) driving its path on from ``speed``
    (world, (T, 2)); None when it will not drive on now: no speed given, giving way already
    (a step is finished, not dropped halfway), or the path too far off its heading."""
    if speed is None or previous == "giving_way":
        return None
    off = math.atan2(float(direction[1]), float(direction[0])) - yaw
    if abs(math.atan2(math.sin(off), math.cos(off))) > cfg.drive_cone:
        return None
    v0 = min(max(float(speed), 0.0), cfg.cruise_speed)
    rise = (cfg.cruise_speed - v0) / cfg.drive_accel  # seconds to cruise speed
    early = np.minimum(times, rise)
    travelled = v0 * early + 0.5 * cfg.drive_accel * early**2
    travelled = travelled + cfg.cruise_speed * np.maximum(times - rise, 0.0)
    return _path_samples(robot, path, travelled)


def _on_their_line(
    robot: Array, position: Array, walk: Array, cfg: CrossingConfig
) -> Array | None:
    """For someone paused (``walk``: the velocity they last walked with, world, m/s) with the
    robot on their line within ``lookout_m``: their walk turned toward the robot (2,), the
    velocity they would come at it with; else None."""
    speed = float(np.hypot(*walk))
    if speed < cfg.min_speed:
        return None
    unit = walk / speed
    to_robot = robot - position
    along = float(unit @ to_robot)
    lateral = abs(float(unit[0] * to_robot[1] - unit[1] * to_robot[0]))
    if lateral >= cfg.robot_radius + cfg.person_radius + cfg.contact_gap:
        return None
    if abs(along) > cfg.lookout_m:
        return None
    return walk if along >= 0.0 else -walk


def _look_away(
    pose: Array, position: Array, walk: Array, cfg: CrossingConfig
) -> float | None:
    """The world heading (rad) of the step away from the line of someone walking (or about
    to walk) at ``walk`` (world, m/s) from ``position``, when the laser does not see that
    way from ``pose``; None when it does (then what it sees decides)."""
    unit = walk / max(float(np.hypot(*walk)), 1e-9)
    normal = np.array([-unit[1], unit[0]])
    offset = float(normal @ (np.asarray(pose[:2], dtype=float) - position))
    away = normal if offset >= 0.0 else -normal
    if not unseen(float(pose[2]), away, cfg):
        return None
    return math.atan2(float(away[1]), float(away[0]))


def _waiting_for_robot(
    robot: Array, position: Array, walk: Array, track: dict[str, Any], cfg: CrossingConfig
) -> bool:
    """Whether a standing track walked (``walk``, m/s, world) at the robot and stopped right
    in front of it, the robot on their line: someone waiting for the robot to move."""
    speed = float(np.hypot(*walk))
    if not track.get("moved") or speed < cfg.min_speed:
        return False
    if float(track.get("static_s", np.inf)) >= cfg.stand_aside_s:
        return False
    discs = cfg.robot_radius + cfg.person_radius
    to_robot = robot - position
    if float(np.hypot(*to_robot)) - discs > cfg.stand_aside_gap:
        return False
    along = float(walk @ to_robot) / speed
    lateral = abs(float(walk[0] * to_robot[1] - walk[1] * to_robot[0])) / speed
    return along > 0.0 and lateral < discs + cfg.contact_gap


def _give_way(
    pose: Array,
    position: Array,
    velocity: Array,
    points_base: Points2,
    cfg: CrossingConfig,
    track_id: int,
    held: Array | None = None,
    partial: bool = True,
    retreat: bool = True,
) -> CrossingDecision | None:
    """Step aside from someone walking at the robot; retreat; or stand (cornered).

    ``held``: the escape velocity (2,), world, chosen at the last tick, kept while its way
    has room. ``partial``: whether a step that does not clear their line (to the roomier
    side) or standing cornered will do; without it (someone standing, waiting for the
    robot: a step that leaves the robot in their way only makes it shuffle in a door) None
    is returned when no way clears their line. ``retreat``: whether retreating along their
    walk will do (not for someone paused, who may not come at all).
    """
    robot = np.asarray(pose[:2], dtype=float)
    yaw = float(pose[2])
    walk = velocity / max(float(np.hypot(*velocity)), 1e-9)
    # retreating ahead of them is outrun by a faster walker: at least their pace and a bit
    retreat_speed = max(cfg.escape_speed, float(np.hypot(*velocity)) + cfg.retreat_margin)
    normal = np.array([-walk[1], walk[0]])
    offset = float(normal @ (robot - position))
    side = 1.0 if offset >= 0.0 else -1.0
    discs = cfg.robot_radius + cfg.person_radius
    if held is not None and float(np.hypot(*held)) > 1e-9:
        direction = np.asarray(held, dtype=float) / float(np.hypot(*held))
        # a side step is kept while it has room (without ``partial``: room to clear their
        # line); a retreat only until a side step clears it (below), or the walker would be
        # led all the way along a corridor
        retreating = float(direction @ walk) > 0.9
        room = _room(points_base, yaw, direction, cfg.robot_radius, cfg)
        away = float(direction @ normal) * offset >= 0.0
        clears = room >= discs + cfg.contact_gap + (-1.0 if away else 1.0) * abs(offset)
        if not retreating and room > cfg.escape_room_m and (partial or clears):
            return CrossingDecision("giving_way", 0.0, cfg.escape_speed * direction, track_id)
    options = [side * normal, -side * normal, walk]
    rooms = [_room(points_base, yaw, option, cfg.robot_radius, cfg) for option in options]
    # sideways clears their line after this much (m): away from it, or across it
    need = [discs + cfg.contact_gap - abs(offset), discs + cfg.contact_gap + abs(offset)]
    sides = [0]
    if abs(offset) < 0.15:  # nearly straight at the robot: either side will do
        sides = [0, 1] if rooms[0] >= rooms[1] else [1, 0]
    choice = next((index for index in sides if rooms[index] >= need[index]), None)
    if (
        retreat and choice is None and abs(offset) < discs + 0.03
        and rooms[2] > cfg.escape_room_m and not unseen(yaw, options[2], cfg)
    ):
        # no side clears their line (a door): out of their way ahead of them
        return CrossingDecision("giving_way", 0.0, retreat_speed * walk, track_id)
    if choice is None and not partial:
        return None
    if choice is None:
        best = max(sides, key=lambda index: rooms[index])
        choice = best if rooms[best] > cfg.escape_room_m else None
    if choice is None:
        # nothing seen has room; a way the laser does not see may: turn to look at it
        hidden = [i for i in sides + [2] if unseen(yaw, options[i], cfg)
                  and _room(points_base, yaw, options[i], cfg.robot_radius) > cfg.escape_room_m]
        turn = None
        if hidden:
            way = options[hidden[0]]
            turn = math.atan2(way[1], way[0])
        return CrossingDecision("cornered", 0.0, None, track_id, turn)
    return CrossingDecision("giving_way", 0.0, cfg.escape_speed * options[choice], track_id)

"""Path-following controller of the paper's eq. 1, for the omnidirectional base.

    V_a = V_M * exp(alpha * C) * G(beta * V_r)        G(x) = exp(-x^2)
    V_r = phi + arctan(d) + C

The advance speed ``V_a`` is the maximum speed inhibited by the world: by the curvature ``C`` of
the path just ahead (alpha < 0) and by how much the robot must still turn, ``V_r``; ``V_r`` is
the rotation speed, built from ``phi`` (heading error to the path tangent at the closest
point), ``arctan(d)`` (``d`` the signed perpendicular distance to the path, positive when the
path lies to the robot's left) and ``C`` (signed, positive when the path bends left). A large
``V_r`` makes ``G`` small, so the robot turns on the spot before it drives. The turn rate is
``rotation_gain * V_r``, except that its curvature term is scaled by the safety factor: used
literally, a robot stopped by the safety check whose heading error equals -C never turns
and stays stuck at a door jamb.

Around eq. 1 sit what a real base needs: gains on each term of ``V_r`` (the paper's terms
have different units), speed and acceleration limits, a slow-down near the goal so the robot
can stop within its deceleration, a ``goal_reached`` flag, and ``safety_scale`` which takes
the linear speed to zero when the laser sees something closer than the safety distance ahead
(measured as the free travel of the robot's disc straight ahead, :func:`front_distance`).

The base is omnidirectional (Ursus has mecanum wheels). With ``omni_cone`` 0 the robot drives
like the paper's, heading along the path; ``vy`` is only a small lateral correction toward the
path, ``lateral_gain * d`` clipped to ``max_lateral_speed`` (set the gain to 0 for a pure,
differential-drive eq. 1 controller). With ``omni_cone`` above 0 (what the controller actor
uses) the base translates along the path, bent toward it by ``arctan(distance_gain * d)``,
while its heading turns to the tangent: eq. 1's turning on the spot and its curvature
inhibition cost the most time on a plain flat (loops at every goal, a crawl through doors
met at an angle), and a holonomic base needs neither. Only the direction of travel is held
near the heading (full speed within ``omni_cone``, a Gaussian beyond, never more than 90 deg
off it), because the laser does not see behind; the caller measures the free travel along
:meth:`PathController.motion_direction`. Pure: the only state is the last command, for the
acceleration limits.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from robocog.geometry import Array, Points2, wrap_angle
from robocog.messages import Twist

__all__ = [
    "STOP",
    "ControllerConfig",
    "PathController",
    "PathGeometry",
    "Twist",
    "front_distance",
    "path_geometry",
]


STOP = Twist(0.0, 0.0, 0.0)


@dataclass(frozen=True)
class ControllerConfig:
    """Gains and limits; speeds m/s, rates rad/s, accelerations m/s^2 and rad/s^2."""

    max_speed: float = 0.6
    """V_M."""
    alpha: float = -0.4
    """Curvature inhibition, metres (C in 1/m): speed * exp(alpha |C|)."""
    beta: float = 0.9
    """Gain inside the Gaussian on V_r."""
    heading_gain: float = 1.0
    distance_gain: float = 1.5
    """arctan(distance_gain * d): how hard a lateral offset turns the robot."""
    curvature_gain: float = 0.15
    """Weight of C in V_r (inside the Gaussian)."""
    rotation_gain: float = 1.2
    """wz = rotation_gain * V_r (its C term times the safety factor)."""
    max_angular_speed: float = 1.0
    lateral_gain: float = 0.5
    max_lateral_speed: float = 0.1
    max_linear_acceleration: float = 0.6
    max_linear_deceleration: float = 1.2
    max_angular_acceleration: float = 2.0
    curvature_lookahead: float = 0.8
    """Metres of path ahead of the closest point over which C is measured."""
    tangent_lookahead: float = 0.3
    """The path tangent for phi is the chord to the point this far ahead, metres."""
    goal_tolerance: float = 0.1
    goal_slowdown_gain: float = 1.2
    """Near the goal speed <= min(sqrt(2 a_dec s), gain * s) for s metres left."""
    min_speed: float = 0.05
    """Below this the advance is raised while the goal is still ahead (beats friction)."""
    safety_stop_distance: float = 0.08
    """Free travel ahead (metres, see :func:`front_distance`) at which the advance stops."""
    safety_slow_distance: float = 0.5
    """From this free travel down to the stop distance the advance ramps down linearly."""
    omni_cone: float = 0.0
    """Radians; above 0 the base translates along the path (omnidirectional following, see
    :meth:`PathController.motion_direction`) at full speed while the path's direction lies
    within this angle of its heading; 0: eq. 1 literally (drive along the heading)."""
    omni_beta: float = 1.5
    """Gain inside the Gaussian on the angle by which the path's direction leaves the cone."""
    max_lateral_acceleration: float = 0.5
    """m/s^2, omnidirectional following: speed <= sqrt(this / |C|) on a bend."""


class PathGeometry(NamedTuple):
    """Where the robot is with respect to a path."""

    closest: Array
    """(2,) metres, world, the closest point on the path."""
    heading_error: float
    """phi, radians: path tangent angle minus robot yaw, wrapped."""
    offset: float
    """d, metres: signed distance to the path, positive when the path is on the robot's left."""
    curvature: float
    """C, 1/m: mean signed curvature over the lookahead ahead of the closest point."""
    remaining: float
    """Metres of path from the closest point to the end."""


class PathController:
    """Eq. 1 path follower; :meth:`command` once per control tick."""

    def __init__(self, config: ControllerConfig | None = None) -> None:
        self.config = config or ControllerConfig()
        self._last = STOP
        self.goal_reached = False

    @property
    def last_command(self) -> Twist:
        return self._last

    def reset(self) -> None:
        """Forget the last command (the base is at rest) and the goal flag."""
        self._last = STOP
        self.goal_reached = False

    def command(self, pose: Array, path: Points2, dt: float, speed_scale: float = 1.0) -> Twist:
        """Velocity for belief pose (3,) x, y metres, yaw radians, world, along path (N, 2).

        dt: seconds since the last command (for the acceleration limits). speed_scale in
        [0, 1] multiplies the linear speeds, typically :meth:`safety_scale`; at 0 the advance
        stops at once, bypassing the deceleration limit. An empty path stops the robot;
        within ``goal_tolerance`` of the path's end the robot stops and ``goal_reached`` is
        set.
        """
        cfg = self.config
        pose = np.asarray(pose, dtype=float).reshape(3)
        points = np.asarray(path, dtype=float).reshape(-1, 2)
        if len(points) == 0:
            return self._emit(STOP, dt, hard_stop=True)
        distance_to_goal = float(np.linalg.norm(points[-1] - pose[:2]))
        if distance_to_goal <= cfg.goal_tolerance:
            self.goal_reached = True
            return self._emit(STOP, dt, hard_stop=True)
        self.goal_reached = False
        if len(points) == 1:
            points = np.vstack([pose[:2], points])
        geometry = path_geometry(pose, points, cfg.curvature_lookahead, cfg.tangent_lookahead)
        if cfg.omni_cone > 0.0:
            return self._omni(geometry, distance_to_goal, dt, speed_scale)

        steer = cfg.heading_gain * geometry.heading_error + np.arctan(
            cfg.distance_gain * geometry.offset
        )
        rotation = steer + cfg.curvature_gain * geometry.curvature  # eq. 1's V_r
        gaussian = np.exp(-((cfg.beta * rotation) ** 2))
        advance = cfg.max_speed * np.exp(cfg.alpha * abs(geometry.curvature)) * gaussian
        remaining = max(geometry.remaining, distance_to_goal)
        stop_speed = min(
            np.sqrt(2.0 * cfg.max_linear_deceleration * remaining),
            cfg.goal_slowdown_gain * remaining,
        )
        advance = min(advance, stop_speed)
        if gaussian > 0.5:  # pointing roughly along the path: keep creeping toward the goal
            advance = max(advance, min(cfg.min_speed, stop_speed))
        scale = float(np.clip(speed_scale, 0.0, 1.0))
        advance *= scale
        lateral = scale * np.clip(
            cfg.lateral_gain * geometry.offset, -cfg.max_lateral_speed, cfg.max_lateral_speed
        )
        # The curvature term of the turn rate anticipates a bend the robot is driving into; it
        # is scaled like the advance, so a robot held by the safety check turns to the tangent
        # instead of freezing where its heading error cancels C.
        wz = np.clip(
            cfg.rotation_gain * (steer + scale * cfg.curvature_gain * geometry.curvature),
            -cfg.max_angular_speed,
            cfg.max_angular_speed,
        )
        target = Twist(float(advance), float(lateral), float(wz))
        return self._emit(target, dt, hard_stop=scale == 0.0)

    def motion_direction(self, pose: Array, path: Points2) -> float:
        """Radians, base frame: the direction the base will translate in along ``path``
        (0, straight ahead, in eq. 1's mode). The safety check measures the free travel
        along it (:func:`front_distance` on the points rotated by minus this angle)."""
        cfg = self.config
        points = np.asarray(path, dtype=float).reshape(-1, 2)
        if cfg.omni_cone <= 0.0 or len(points) == 0:
            return 0.0
        pose = np.asarray(pose, dtype=float).reshape(3)
        if len(points) == 1:
            points = np.vstack([pose[:2], points])
        geometry = path_geometry(pose, points, cfg.curvature_lookahead, cfg.tangent_lookahead)
        return self._relative_direction(geometry)

    def _relative_direction(self, geometry: PathGeometry) -> float:
        """The path's direction seen from the base (phi) bent toward the path by the offset,
        clipped to the laser's side: never more than 90 degrees off the heading."""
        cfg = self.config
        angle = geometry.heading_error + float(np.arctan(cfg.distance_gain * geometry.offset))
        return float(np.clip(wrap_angle(angle), -0.5 * np.pi, 0.5 * np.pi))

    def _omni(
        self, geometry: PathGeometry, distance_to_goal: float, dt: float, speed_scale: float
    ) -> Twist:
        """Omnidirectional following: translate along the path (toward it when off it) while
        the heading turns to the path's tangent. Full speed while the direction of travel is
        within ``omni_cone`` of the heading (the laser looks there), inhibited by a Gaussian
        beyond it (a path behind the robot: it turns on the spot first); on a bend the speed
        keeps the lateral acceleration within ``max_lateral_acceleration`` (the base need not
        turn with the bend, so eq. 1's curvature inhibition is not needed)."""
        cfg = self.config
        direction = self._relative_direction(geometry)
        raw = wrap_angle(geometry.heading_error + float(np.arctan(cfg.distance_gain * geometry.offset)))
        excess = max(abs(float(raw)) - cfg.omni_cone, 0.0)
        gaussian = float(np.exp(-((cfg.omni_beta * excess) ** 2)))
        curvature = abs(geometry.curvature)
        bend = cfg.max_speed
        if curvature > 1e-6:
            bend = float(np.sqrt(cfg.max_lateral_acceleration / curvature))
        advance = min(cfg.max_speed, bend) * gaussian
        remaining = max(geometry.remaining, distance_to_goal)
        stop_speed = min(
            np.sqrt(2.0 * cfg.max_linear_deceleration * remaining),
            cfg.goal_slowdown_gain * remaining,
        )
        advance = min(advance, stop_speed)
        if gaussian > 0.5:
            advance = max(advance, min(cfg.min_speed, stop_speed))
        scale = float(np.clip(speed_scale, 0.0, 1.0))
        advance *= scale
        # turn the heading to the tangent, with the bend's rate fed forward
        wz = np.clip(
            cfg.rotation_gain * cfg.heading_gain * geometry.heading_error
            + advance * geometry.curvature,
            -cfg.max_angular_speed,
            cfg.max_angular_speed,
        )
        target = Twist(
            float(advance * np.cos(direction)), float(advance * np.sin(direction)), float(wz)
        )
        return self._emit(target, dt, hard_stop=scale == 0.0)

    def safety_scale(self, min_front_distance: float) -> float:
        """Speed factor in [0, 1] from the free travel ahead, metres (inf or nan: clear).

        0 at or below ``safety_stop_distance``, 1 from ``safety_slow_distance`` on, linear in
        between. The distance is what :func:`front_distance` gives for the robot's disc.
        """
        cfg = self.config
        if not np.isfinite(min_front_distance):
            return 1.0
        span = max(cfg.safety_slow_distance - cfg.safety_stop_distance, 1e-9)
        return float(np.clip((min_front_distance - cfg.safety_stop_distance) / span, 0.0, 1.0))

    def _emit(self, target: Twist, dt: float, hard_stop: bool) -> Twist:
        """Apply the acceleration limits against the last command and remember the result."""
        cfg = self.config
        last = self._last
        dt = max(float(dt), 0.0)
        if hard_stop:
            vx, vy = target.vx, target.vy
        else:
            vx = _ramp(
                last.vx, target.vx, cfg.max_linear_acceleration, cfg.max_linear_deceleration, dt
            )
            vy = _ramp(
                last.vy, target.vy, cfg.max_linear_acceleration, cfg.max_linear_deceleration, dt
            )
        wz = _ramp(
            last.wz, target.wz, cfg.max_angular_acceleration, cfg.max_angular_acceleration, dt
        )
        if hard_stop and target == STOP:
            wz = 0.0
        self._last = Twist(vx, vy, wz)
        return self._last


def _ramp(current: float, target: float, accel: float, decel: float, dt: float) -> float:
    """Move current toward target by at most accel*dt when speeding up, decel*dt slowing."""
    speeding_up = abs(target) > abs(current) and target * current >= 0.0
    limit = (accel if speeding_up else decel) * dt
    return float(current + np.clip(target - current, -limit, limit))


def path_geometry(
    pose: Array, path: Points2, curvature_lookahead: float, tangent_lookahead: float = 0.3
) -> PathGeometry:
    """phi, d, C and the remaining length of path (N >= 2, metres, world) seen from pose (3,).

    The tangent at the closest point is the chord to the point ``tangent_lookahead`` metres
    further along the path, and C is the heading change between the two halves of the next
    ``curvature_lookahead`` metres divided by half that length (1/R on a circle). Chords
    rather than single segments keep both steady on a band whose nodes jitter by centimetres.
    """
    a, b = path[:-1], path[1:]
    ab = b - a
    length = np.linalg.norm(ab, axis=1)
    valid = length > 1e-9
    if not np.any(valid):
        return PathGeometry(path[-1].copy(), 0.0, 0.0, 0.0, 0.0)
    a, ab, length = a[valid], ab[valid], length[valid]
    points = np.vstack([a, a[-1:] + ab[-1:]])
    t = np.clip(np.einsum("ij,ij->i", pose[:2] - a, ab) / length**2, 0.0, 1.0)
    closest_points = a + t[:, None] * ab
    k = int(np.argmin(np.linalg.norm(closest_points - pose[:2], axis=1)))
    closest = closest_points[k]
    arc = np.concatenate([[0.0], np.cumsum(length)])
    here = arc[k] + t[k] * length[k]
    remaining = float(arc[-1] - here)

    def point_at(distance: float) -> Array:
        s = min(here + distance, arc[-1])
        return np.array([np.interp(s, arc, points[:, 0]), np.interp(s, arc, points[:, 1])])

    def heading(start: Array, end: Array, fallback: Array) -> float:
        delta = end - start
        if np.hypot(*delta) < 1e-6:
            delta = fallback
        return float(np.arctan2(delta[1], delta[0]))

    segment_direction = ab[k]
    tangent_heading = heading(closest, point_at(tangent_lookahead), segment_direction)
    tangent = np.array([np.cos(tangent_heading), np.sin(tangent_heading)])
    phi = float(wrap_angle(tangent_heading - pose[2]))
    to_path = closest - pose[:2]
    offset = float(-tangent[1] * to_path[0] + tangent[0] * to_path[1])  # along the left normal

    half = 0.5 * curvature_lookahead
    middle, end = point_at(half), point_at(curvature_lookahead)
    curvature = 0.0
    if np.hypot(*(middle - closest)) > 1e-6 and np.hypot(*(end - middle)) > 1e-6:
        turn = wrap_angle(
            heading(middle, end, segment_direction) - heading(closest, middle, segment_direction)
        )
        curvature = float(turn) / half
    return PathGeometry(closest, phi, offset, curvature, remaining)


def goal_within_free_travel(pose: Array, goal: Array, free_travel: float, tolerance: float) -> bool:
    """Whether the goal lies straight ahead and nearer than what stands beyond it.

    pose (3,) x, y metres, yaw radians, world; goal (2,) metres, world. True when the goal
    lies ahead within ``tolerance`` of the robot's heading line and the travel it takes to
    come within ``tolerance`` of it is at most ``free_travel`` (metres, :func:`front_distance`).
    Then the obstacle ahead (a box the goal stands next to) is where the robot is going, not
    in its way: the ordinary safety ramp (stop at ``safety_stop_distance``) is enough, and the
    wider margin the controller keeps from unmodeled obstacles would stop it short for good.
    """
    c, s = np.cos(pose[2]), np.sin(pose[2])
    dx, dy = float(goal[0] - pose[0]), float(goal[1] - pose[1])
    ahead, side = c * dx + s * dy, -s * dx + c * dy
    if ahead <= 0.0 or abs(side) > tolerance:
        return False
    return float(np.hypot(ahead, side)) - tolerance <= free_travel


def front_distance(points_base: Points2, radius: float, max_range: float = np.inf) -> float:
    """Free travel, metres, of a disc of ``radius`` driving straight ahead among laser points.

    points_base: (K, 2) metres, base frame (x forward). A point at lateral offset |y| < radius
    is touched after x - sqrt(radius^2 - y^2) metres; the least such distance is returned (0
    if something already touches the disc ahead, inf when nothing is in the way). Feed it to
    :meth:`PathController.safety_scale`.
    """
    p = np.asarray(points_base, dtype=float).reshape(-1, 2)
    ahead = (p[:, 0] > 0.0) & (np.abs(p[:, 1]) < radius) & (p[:, 0] <= max_range)
    if not np.any(ahead):
        return float("inf")
    travel = p[ahead, 0] - np.sqrt(radius**2 - p[ahead, 1] ** 2)
    return float(max(travel.min(), 0.0))


# ---- the final heading (issue #10): docking on an omnidirectional base ----------------------

DOCK_RADIUS_M = 0.35
"""Within this of a goal that has a heading, the base docks instead of following the path."""
DOCK_TOLERANCE_M = 0.02
DOCK_TOLERANCE_RAD = 0.03


@dataclass(frozen=True)
class DockConfig:
    """Gains and limits of :func:`dock_command`: m/s per m, rad/s per rad, m/s, rad/s."""

    position_gain: float = 1.2
    heading_gain: float = 1.5
    max_speed: float = 0.15
    min_speed: float = 0.02
    max_turn: float = 0.6
    tolerance_m: float = DOCK_TOLERANCE_M
    tolerance_rad: float = DOCK_TOLERANCE_RAD


def dock_command(pose: Array, goal: Array, config: DockConfig | None = None) -> tuple[Twist, bool]:
    """The omnidirectional base's command to stand at ``goal`` (x, y, yaw; metres, rad,
    world) from ``pose`` (the belief, same frame), and whether it is there (within the
    tolerances; then the command is zero).

    A proportional law in the robot frame, the translation and the turn at once (the base
    is holonomic), each clipped to its limit; the linear speed is kept above ``min_speed``
    while outside the tolerance so that the last centimetre is not crept forever.
    """
    config = config or DockConfig()
    error = np.asarray(goal[:2], dtype=float) - np.asarray(pose[:2], dtype=float)
    yaw_error = wrap_angle(float(goal[2]) - float(pose[2]))
    distance = float(np.hypot(*error))
    if distance <= config.tolerance_m and abs(yaw_error) <= config.tolerance_rad:
        return STOP, True
    c, s = np.cos(pose[2]), np.sin(pose[2])
    local = np.array([c * error[0] + s * error[1], -s * error[0] + c * error[1]])
    speed = config.position_gain * distance
    if distance > config.tolerance_m * 0.5:
        speed = max(speed, config.min_speed)
    speed = min(speed, config.max_speed)
    linear = local / distance * speed if distance > 1e-9 else np.zeros(2)
    if distance <= config.tolerance_m * 0.5:
        linear = np.zeros(2)
    turn = float(np.clip(config.heading_gain * yaw_error, -config.max_turn, config.max_turn))
    return Twist(float(linear[0]), float(linear[1]), turn), False

"""How finely to step physics: at the physics rate only while something needs it.

A base on a flat floor, driven by a velocity set point, with its arm and head held still and
nothing it could reach within one driver tick, moves rigidly: the set point is constant over
the tick, its only contact is the frictionless floor, and the people are moved kinematically
anyway. Such a tick is taken as one *glide* (:func:`glide`, called by
:meth:`sim.world.SimWorld.step`): the base is moved kinematically by the set point's twist
over the tick, as bullet's steps would integrate it but without the floor contact's bounce,
and bullet does not step. Its collisions are checked by a swept query before the move:
nothing within the distance the robot (base speed, arm swung by the turn rate) and the
fastest person can close in that time, plus CLEARANCE_SLACK_M. The query measures the
nearest obstacle out to LOOKAHEAD_M, and is repeated only once the time that distance allows
has been used up (by steps of any kind).
Everything that makes physics matter gets the full rate back, decided before each step:

* the robot was just placed (start, reload, teleport: SETTLE_S of landing on the floor);
* a movable joint (arm, head, the gripper's fingers) is farther than JOINT_TOLERANCE_RAD from its
  target or moves faster than SETTLED_RAD_S (the base's accelerations shake a held arm by
  a few mrad/s; a joint on its way moves at tenths of rad/s), so a glide never freezes a
  joint short of where bullet would have settled it. Measured before every glide, never
  remembered from the last command: a push or a crush moves joints no command moved;
* the base not upright on the floor (tilted over 0.5 deg, rising, sinking or rocking: a
  push that tips it);
* a body the robot touched in the last step, or a blocking normal is active;
* any obstacle (wall, box, person; a table's, an object's) within that swept distance:
  every touch, push and rising contact edge happens at the physics rate, as before;
* a watched dynamic body (a grasped or free object, :meth:`AdaptiveSteps.watch`) moving
  faster than SETTLED_M_S.

Nothing here reads a clock, so a run stays deterministic for a seed. ``sim.adaptive_steps =
false`` turns glides off (every step at ``physics_hz``).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Collection, Iterable
from typing import Any

import pybullet as pb

SETTLED_RAD_S = 0.02  # a joint moving slower than this (rad/s) ...
# ... and this close to its target is at rest: a held joint sits within 2e-5 rad of it, even
# while the base drives; a glide freezes a joint where it is, so this bounds what it can leave
# (5e-5 rad: 0.03 mm at the hand)
JOINT_TOLERANCE_RAD = 5e-5
SETTLED_M_S = 1e-3  # a watched body moving slower than this (m/s, rad/s) is at rest
# the base stands upright on the floor: tilted less than 0.5 deg (as 1 - cos(tilt); driving
# on the floor it tilts <= 0.013 deg), rising or sinking slower than 0.05 m/s and rolling or
# pitching slower than 0.2 rad/s (the floor's contact gives up to 0.016 m/s and 0.06 rad/s
# within a step); a push that tips the base gets the physics rate until it is down again
UPRIGHT_TILT = 1.0 - math.cos(math.radians(0.5))
SETTLED_M_S_VERTICAL = 0.05
SETTLED_TILT_RAD_S = 0.2
SETTLE_S = 0.25  # s of physics-rate steps after the robot is placed
CLEARANCE_SLACK_M = 0.03  # margin beyond what can be closed in one coarse step, metres
LOOKAHEAD_M = 0.5  # the swept query measures the nearest obstacle out to this far, metres
ARM_REACH_M = 1.2  # m, how far beyond the base's box a robot link can be (arm stretched)


class AdaptiveSteps:
    """Chooses how many physics steps of ``physics_dt`` the next step spans (more than one:
    a glide, see the module's docstring).

    client: the pybullet client; robot: the robot's body id; obstacles: a callable giving
    the ids of the bodies the robot may collide with (the floor excluded); physics_dt:
    seconds; coarse: the most steps one glide may span (the driver's period in physics
    steps; 1 disables glides); closing_speed: the fastest the robot and a
    person can approach each other, m/s.
    """

    def __init__(
        self,
        client: int,
        robot: int,
        obstacles: Callable[[], Collection[int]],
        physics_dt: float,
        coarse: int,
        closing_speed: float,
    ) -> None:
        self._client = client
        self.robot = robot
        self._obstacles = obstacles
        self._obstacle_set: frozenset[int] = frozenset()
        self.physics_dt = physics_dt
        self.coarse = max(1, int(coarse))
        self._closing_speed = closing_speed
        self._joints: list[int] = []
        self._targets: dict[int, float] = {}  # joint index -> true target, rad
        self._watched: list[int] = []
        self._settle_left = 0  # physics steps still to take at the full rate
        self._free_steps = 0  # physics steps in which nothing can come within the slack
        self.glides = 0  # steps taken as glides, and at the physics rate (tests, benchmarks)
        self.fine_steps = 0
        self.glided_steps = 0  # physics steps the glides stood for

    def set_robot(self, robot: int, joints: Iterable[int]) -> None:
        """The robot's body id and its movable joints' indices (again after a reload)."""
        self.robot = robot
        self._joints = list(joints)
        self._targets = {}
        self.placed()

    def placed(self) -> None:
        """The robot was put down somewhere: let it land at the full rate first."""
        self._settle_left = max(1, round(SETTLE_S / self.physics_dt))
        self._free_steps = 0

    def joint_commanded(self, joint: int, target: float) -> None:
        """Joint ``joint`` (index) got a new true target (rad): fine steps until it is there."""
        self._targets[joint] = target

    def watch(self, body: int) -> None:
        """Keep the physics rate while this dynamic body moves (an object in the gripper)."""
        if body not in self._watched:
            self._watched.append(body)

    def unwatch(self, body: int) -> None:
        if body in self._watched:
            self._watched.remove(body)

    def span(self, remaining: int, touching: bool) -> int:
        """Physics steps (1 .. min(coarse, remaining)) the next bullet step may cover.

        touching: the robot touched something in the last step or is blocked by it.
        """
        if self._settle_left > 0:
            self._settle_left -= 1
            return 1
        if touching or self._moving_watched():
            self._free_steps = 0
            return 1
        if self.coarse <= 1 or remaining <= 1 or not self._at_rest():
            return 1
        span = min(self.coarse, remaining)
        if self._free_steps < span:  # measure again how far the nearest obstacle is
            nearest = self._nearest(LOOKAHEAD_M)
            closing = self._closing_speed * self.physics_dt  # metres per physics step
            self._free_steps = math.floor((nearest - CLEARANCE_SLACK_M) / closing)
            if self._free_steps < span:
                return 1
        return span

    def count(self, span: int) -> None:
        """Note a step of ``span`` physics steps as taken (glide or not, it uses up that
        much of the time in which nothing can have come near)."""
        self._free_steps -= span
        if span > 1:
            self.glides += 1
            self.glided_steps += span
        else:
            self.fine_steps += 1

    def _at_rest(self) -> bool:
        """Every movable joint (arm, head, fingers) at rest on its target, and the base
        upright on the floor, as physics left them *now*: measured before every glide, never
        remembered, since any physics step (a push, a touch, the base's acceleration) may
        have moved a joint that no command moved, or tipped the base."""
        client = self._client
        _, orientation = pb.getBasePositionAndOrientation(self.robot, physicsClientId=client)
        qx, qy = orientation[0], orientation[1]
        if 2.0 * (qx * qx + qy * qy) > UPRIGHT_TILT:  # 1 - cos(tilt) of the base's z axis
            return False
        linear, angular = pb.getBaseVelocity(self.robot, physicsClientId=client)
        if (abs(linear[2]) > SETTLED_M_S_VERTICAL
                or max(abs(angular[0]), abs(angular[1])) > SETTLED_TILT_RAD_S):
            return False
        if not self._joints:
            return True
        states = pb.getJointStates(self.robot, self._joints, physicsClientId=client)
        targets = self._targets
        return all(
            abs(state[1]) <= SETTLED_RAD_S
            and abs(state[0] - targets.get(joint, state[0])) <= JOINT_TOLERANCE_RAD
            for joint, state in zip(self._joints, states, strict=True)
        )

    def _moving_watched(self) -> bool:
        for body in self._watched:
            linear, angular = pb.getBaseVelocity(body, physicsClientId=self._client)
            if max(map(abs, (*linear, *angular))) > SETTLED_M_S:
                return True
        return False

    def _nearest(self, distance: float) -> float:
        """Metres from any robot link to the nearest obstacle, ``distance`` if none nearer."""
        client = self._client
        low, high = pb.getAABB(self.robot, -1, physicsClientId=client)
        reach = ARM_REACH_M + distance
        overlapping: Any = pb.getOverlappingObjects(
            [low[0] - reach, low[1] - reach, low[2] - reach],
            [high[0] + reach, high[1] + reach, high[2] + reach],
            physicsClientId=client,
        )
        obstacles = self._obstacles()
        if len(obstacles) != len(self._obstacle_set):  # bodies are only ever added
            self._obstacle_set = frozenset(obstacles)
        nearest = distance
        for body in {body for body, _ in overlapping or ()} & self._obstacle_set:
            for point in pb.getClosestPoints(self.robot, body, nearest, physicsClientId=client):
                nearest = min(nearest, point[8])
        return nearest


def glide(
    client: int,
    robot: int,
    dt: float,
    before: tuple[tuple[float, ...], tuple[float, ...]],
    span: int,
) -> None:
    """Move the robot's base rigidly over ``dt`` s at the velocity its drive just set.

    What bullet's steps do to the base's centre of mass (position += velocity dt, turned by
    wz dt about world z), without gravity and the floor's reaction: height, roll and pitch
    stay; joints and their velocities stay as they are (at rest). ``before`` is the centre
    of mass's (linear, angular) velocity before this step's ramp, ``span`` the physics steps
    the glide stands for. The move is what those steps would integrate: the velocity
    ``before + (span + 1) / (2 span) (set point - before)`` (a linear ramp summed step by
    step), along the chord of the arc the centre of mass turns through (the velocity turned
    by half the glide's turn). Over the smoke drive this stays within 1.3 mm and 0.1 mrad of
    physics-rate steps (tests/test_sim_stepping.py checks 5 mm and 2 mrad).
    """
    position, orientation = pb.getBasePositionAndOrientation(robot, physicsClientId=client)
    linear, angular = pb.getBaseVelocity(robot, physicsClientId=client)
    weight = (span + 1) / (2 * span)
    vx = before[0][0] + weight * (linear[0] - before[0][0])
    vy = before[0][1] + weight * (linear[1] - before[0][1])
    wz = before[1][2] + weight * (angular[2] - before[1][2])
    half = 0.5 * wz * dt
    sz, cz = math.sin(half), math.cos(half)
    vx, vy = cz * vx - sz * vy, sz * vx + cz * vy  # along the chord
    qx, qy, qz, qw = orientation  # (0, 0, sz, cz) * q, the turn in the world frame
    turned = (cz * qx - sz * qy, cz * qy + sz * qx, cz * qz + sz * qw, cz * qw - sz * qz)
    pb.resetBasePositionAndOrientation(
        robot,
        [position[0] + vx * dt, position[1] + vy * dt, position[2]],
        turned,
        physicsClientId=client,
    )
    pb.resetBaseVelocity(robot, linear, angular, physicsClientId=client)  # the reset zeroed it


def closing_speed(
    max_speed: float, max_turn: float, people_speeds: Iterable[float]
) -> float:
    """The fastest a robot link and anything else can approach each other, m/s: the base's
    top speed, a stretched arm swung at the top turn rate, and the fastest person."""
    person = max((float(speed) for speed in people_speeds), default=0.0)
    return max_speed + max_turn * ARM_REACH_M + person

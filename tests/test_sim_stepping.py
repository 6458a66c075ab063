"""Adaptive physics steps (sim/stepping.py): gliding the base between driver ticks must not
change what a run sees -- walls still stop it, contacts are still counted, people still push,
and a glided drive follows the same path as one stepped at the physics rate."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from robocog.scenario import Scenario, parse_scenario
from sim.world import SimWorld

SCENARIO_PATH = Path(__file__).resolve().parent.parent / "scenarios" / "smoke.toml"
ROOM = [[0.0, 0.0, 6.0, 0.0], [6.0, 0.0, 6.0, 4.0], [6.0, 4.0, 0.0, 4.0], [0.0, 4.0, 0.0, 0.0]]
WALL_FACE_EAST = 5.95  # x of the inner face of the wall on x = 6 (thickness 0.1)
BASE_RADIUS = 0.28  # m, the URDF's base cylinder
TICK = 4  # physics steps per driver tick (240 / 60 Hz)


def scenario(
    start: tuple[float, float, float], *, adaptive: bool = True, people: Any = ()
) -> Scenario:
    return parse_scenario(
        {
            "name": "stepping_test",
            "map": {"segments": ROOM},
            "world": {"people": list(people)},
            "robot": {"start": list(start)},
            "sim": {"adaptive_steps": adaptive},
            "tasks": [{"kind": "drive", "commands": [{"vx": 0.0, "duration_s": 1.0}]}],
        }
    )


def ticks(world: SimWorld, seconds: float) -> None:
    """Step as the sim actor does: one driver tick of TICK physics steps at a time."""
    for _ in range(round(seconds / (TICK * world.physics_dt))):
        world.step(TICK)


def drive(adaptive: bool) -> tuple[np.ndarray, tuple[int, int]]:
    """The smoke drive's kinds of motion; the true poses (T, 3) after every tick."""
    commands = [(0.4, 0.0, 0.0, 3.0), (0.3, 0.0, 0.6, 2.6), (0.0, 0.3, 0.0, 1.5),
                (0.0, 0.0, -1.0, 2.0), (0.0, 0.0, 0.0, 0.5)]
    poses = []
    with SimWorld(scenario((1.5, 1.5, 0.0), adaptive=adaptive), SCENARIO_PATH,
                  rng=np.random.default_rng(0)) as world:
        for vx, vy, wz, seconds in commands:
            world.set_base_command(vx, vy, wz)
            for _ in range(round(seconds * 60)):
                world.step(TICK)
                poses.append(world.true_pose())
        assert abs(world.true_base_transform()[2, 3] - 0.001) < 0.0005  # on the floor
        return np.array(poses), world.step_counts


def test_a_glided_drive_follows_the_path_of_one_stepped_at_the_physics_rate() -> None:
    fine, fine_counts = drive(adaptive=False)
    glided, glided_counts = drive(adaptive=True)
    assert fine_counts[0] == 0
    assert glided_counts[0] > 0.9 * len(glided)  # nearly every tick glided
    gap = np.hypot(*(fine[:, :2] - glided[:, :2]).T)
    assert gap.max() < 0.005
    assert np.abs(fine[:, 2] - glided[:, 2]).max() < 0.002


def test_the_base_still_stops_at_a_wall_with_one_contact_after_gliding_toward_it() -> None:
    with SimWorld(scenario((WALL_FACE_EAST - 1.5, 2.0, 0.0)), SCENARIO_PATH,
                  rng=np.random.default_rng(0)) as world:
        world.set_base_command(0.5, 0.0, 0.0)
        ticks(world, 5.0)
        glides, fine = world.step_counts
        assert glides > 60  # most of the approach glided ...
        assert fine > 100  # ... the last centimetres and the contact did not
        x, y, yaw = world.true_pose()
        assert x == pytest.approx(WALL_FACE_EAST - BASE_RADIUS, abs=0.01)
        assert abs(y - 2.0) < 0.01 and abs(yaw) < 0.01
        assert world.collision_count == 1
        assert world.new_contacts() == ["wall_1"]
        assert world.min_clearance() < 0.005
        world.set_base_command(-0.5, 0.0, 0.0)  # back off and hit again: a second contact
        ticks(world, 1.0)
        world.set_base_command(0.5, 0.0, 0.0)
        ticks(world, 2.0)
        assert world.new_contacts() == ["wall_1"]
        assert world.collision_count == 2


def test_no_glide_comes_within_reach_of_a_wall() -> None:
    """Every glide starts with nothing the robot could reach in it: closest approach during
    glides stays above what one tick can close at the top speeds."""
    with SimWorld(scenario((WALL_FACE_EAST - 1.0, 2.0, 0.0)), SCENARIO_PATH,
                  rng=np.random.default_rng(0)) as world:
        world.set_base_command(0.6, 0.0, 0.0)
        nearest_after_glide = np.inf
        for _ in range(150):
            glides = world.step_counts[0]
            world.step(TICK)
            if world.step_counts[0] > glides:
                nearest_after_glide = min(nearest_after_glide, world.min_clearance())
        assert world.collision_count == 1
        assert nearest_after_glide > 0.03


def test_a_person_who_does_not_yield_pushes_the_standing_robot_and_is_counted() -> None:
    person = {"path": [[5.0, 2.0], [1.0, 2.0]], "speed": 0.6, "radius": 0.25, "yields": False}
    with SimWorld(scenario((3.0, 2.05, 0.0), people=[person]), SCENARIO_PATH,
                  rng=np.random.default_rng(0)) as world:
        start = world.true_pose()
        ticks(world, 4.0)
        assert world.step_counts[0] > 0  # it glided while the person was far
        assert world.collision_count >= 1
        assert "person_0" in world.new_contacts()
        moved = np.hypot(*(world.true_pose()[:2] - start[:2]))
        assert moved > 0.05  # pushed out of the way by bullet's solver
        assert world.collisions_at_fault == 0  # it stood still


def test_a_moving_arm_is_stepped_at_the_physics_rate_and_gliding_resumes_at_rest() -> None:
    with SimWorld(scenario((3.0, 2.0, 0.0)), SCENARIO_PATH,
                  rng=np.random.default_rng(0)) as world:
        ticks(world, 0.5)
        world.set_joint_targets({"arm_joint_2": 0.5, "arm_joint_4": 1.0})
        before = world.step_counts
        ticks(world, 0.3)  # on its way (1.5-2 rad/s): every step at the physics rate
        during = world.step_counts
        assert during[0] == before[0]
        ticks(world, 2.0)
        states = world.joint_states()
        assert states["arm_joint_2"][0] == pytest.approx(0.5, abs=0.01)
        assert states["arm_joint_4"][0] == pytest.approx(1.0, abs=0.01)
        assert world.step_counts[0] > during[0]  # at rest again: glides
        true = world.true_joint_positions()  # and no glide froze a joint short of its target
        assert abs(true["arm_joint_2"] - 0.5) < 1e-4 and abs(true["arm_joint_4"] - 1.0) < 1e-4


def test_an_arm_knocked_off_its_target_gets_the_physics_rate_until_it_is_back() -> None:
    """Physics may move a held joint that no command moved (crowded_flat's robot, crushed
    into a door jamb, had its arm knocked 1-2 rad): no glide may freeze it there; the motors
    bring it back at the physics rate first. (The arm's motors are too stiff for a test's
    shove -- 1 kN on the hand moves the base, not the joints -- so the knock is set.)"""
    import pybullet as pb

    with SimWorld(scenario((3.0, 2.0, 0.0)), SCENARIO_PATH,
                  rng=np.random.default_rng(0)) as world:
        ticks(world, 1.0)
        assert world.step_counts[0] > 0  # at rest: gliding
        joint = world._joint_index["arm_joint_1"]
        pb.resetJointState(world.robot, joint, 0.3, 0.0, physicsClientId=world._client)
        glided_while_off = 0
        for _ in range(120):  # 2 s
            off = abs(world.true_joint_positions()["arm_joint_1"])
            glides = world.step_counts[0]
            world.step(TICK)
            if off > 1e-3 and world.step_counts[0] > glides:
                glided_while_off += 1
        assert glided_while_off == 0
        assert abs(world.true_joint_positions()["arm_joint_1"]) < 1e-4  # back on target ...
        glides = world.step_counts[0]
        ticks(world, 0.5)
        assert world.step_counts[0] > glides  # ... and gliding again


def test_a_person_who_does_not_yield_stops_pushing_a_robot_pinned_in_a_corner() -> None:
    """Walking into a robot that stands in a corner, a person stops once the robot touches
    the walls (a kinematic cylinder walked on would crush it into the corner until bullet's
    solver throws it up onto the wall): the robot stays upright on the floor."""
    import pybullet as pb

    corner = WALL_FACE_EAST - BASE_RADIUS - 0.03  # x = y of the robot, 3 cm from both walls
    start_pose = (corner, 3.95 - BASE_RADIUS - 0.03, 0.0)  # the room's NE corner: (5.95, 3.95)
    person = {"path": [[3.0, start_pose[1] - (corner - 3.0)],  # diagonally into the corner
                       [5.95, start_pose[1] + (5.95 - corner)]],
              "speed": 0.5, "radius": 0.25, "yields": False}
    with SimWorld(scenario(start_pose, people=[person]), SCENARIO_PATH,
                  rng=np.random.default_rng(0)) as world:
        worst_tilt, highest = 0.0, 0.0
        waited = False
        for _ in range(10 * 60):
            world.step(TICK)
            position, orientation = pb.getBasePositionAndOrientation(
                world.robot, physicsClientId=world._client)
            qx, qy = orientation[0], orientation[1]
            worst_tilt = max(worst_tilt, np.degrees(np.arccos(1.0 - 2.0 * (qx * qx + qy * qy))))
            highest = max(highest, position[2])
            waited = waited or world.people_waiting()[0]
        assert world.collision_count >= 2  # the person, then the walls
        assert "person_0" in world.new_contacts()
        assert waited
        assert worst_tilt < 3.0  # degrees: upright (crushed, it was thrown onto the wall)
        assert highest < 0.12  # metres, its centre of mass on the floor (~0.10)
        x, y, _ = world.true_pose()
        assert x < WALL_FACE_EAST and y < 3.95  # still in the room

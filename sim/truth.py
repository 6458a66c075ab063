"""The simulated world's ground truth: contacts (collisions), true poses of the base and
of links, and the clearance to the nearest obstacle. Only the simulator driver publishes
these, under ``truth/``; no algorithm reads them.
"""

from __future__ import annotations

import math

import numpy as np
import pybullet as pb
from numpy.typing import NDArray

from robocog.geometry import (
    Mat4,
    wrap_angle,
)
from robocog.perception.tags import BLACK_FRACTION

from sim.scene import (
    CLEARANCE_RANGE,
    CONTACT_OFF,
    CONTACT_ON,
    GRASP_FRAME,
    HAND_TAG_LINK,
    HAND_TAG_PLATE,
    _pose_matrix,
    wall_tag_pose,
)

Array = NDArray[np.float64]



class TruthMixin:
    """Part of :class:`sim.world.SimWorld` (a mixin: it uses the world's pybullet client
    and bodies)."""

    def true_joint_positions(self) -> dict[str, float]:
        """The joints' true angles (rad) by name: what the links do, not what encoders say."""
        indices = [self._joint_index[name] for name in self.joint_names]
        states = self._call(pb.getJointStates, self.robot, indices)
        return {name: state[0] for name, state in zip(self.joint_names, states, strict=True)}

    # ---- arm calibration errors (issue #5, paper 3.2) -----------------------------------

    def _record_contacts(self) -> None:
        """Contact bookkeeping after a physics step: rising edges and blocking normals."""
        closest: dict[int, float] = {}
        normals: list[tuple[float, float]] = []
        for point in self._call(pb.getContactPoints, bodyA=self.robot):
            other, distance = point[2], point[8]
            if other == self._floor:
                continue
            closest[other] = min(distance, closest.get(other, math.inf))
            normal_x, normal_y = point[7][0], point[7][1]  # on the obstacle, toward the robot
            horizontal = math.hypot(normal_x, normal_y)
            if distance <= CONTACT_OFF and horizontal > 0.3:
                normals.append((normal_x / horizontal, normal_y / horizontal))
        self._blocking_normals = normals
        tracker = self._contacts
        started = {body for body, distance in closest.items() if distance <= CONTACT_ON}
        held = {body for body in tracker.touching if closest.get(body, math.inf) <= CONTACT_OFF}
        for body in sorted(started - tracker.touching):
            tracker.pending.append(self._body_names.get(body, f"body_{body}"))
            tracker.count += 1
        tracker.touching = started | held

    def new_contacts(self) -> list[str]:
        """Names of bodies the robot started touching since the last call (floor excluded).

        Names are ``wall_<i>`` (map segment i), ``box_<i>``, ``person_<i>``, in the order
        the contacts began; a body touched, released and touched again appears twice.
        """
        contacts, self._contacts.pending = self._contacts.pending, []
        return contacts

    @property
    def collision_count(self) -> int:
        """Contacts begun since construction (every rising edge, floor excluded)."""
        return self._contacts.count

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
        for body in self._obstacles:
            for point in self._call(
                pb.getClosestPoints, self.robot, body, CLEARANCE_RANGE, linkIndexA=-1
            ):
                nearest = min(nearest, point[8])
        return float(nearest)

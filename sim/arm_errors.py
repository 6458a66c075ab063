"""The errors injected into the simulated arm only, and the experiment's target markers.

The calibration level moves every joint origin in the URDF that pybullet loads and offsets
every encoder; pinocchio (the robot's own model) keeps the nominal URDF.
"""

from __future__ import annotations

from pathlib import Path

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
)
from robocog.perception.tags import BLACK_FRACTION

from sim.scene import (
    HIDDEN,
    TAG_QUAD,
    _matrix_to_quaternion,
)

Array = NDArray[np.float64]


class ArmErrorsMixin:
    """Part of :class:`sim.world.SimWorld` (a mixin: it uses the world's pybullet client
    and bodies)."""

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

"""Fill the blackboard's InnerModel from the scenario and the robot's URDF.

The tree is ``world -> base_link -> (links, joints, laser, camera ...)``. A movable URDF
joint becomes a ``Joint`` node whose transform is its origin times its motion; the child
link hangs under it with the identity. The world -> base_link edge is the *belief* (the
localizer owns it); the joint edges follow measured joint angles (the sim driver owns them).
The map is a node too, so the page and the planner find the segments in one place.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from blackboard import Blackboard
from robocog.geometry import make_transform, pose2_to_matrix, rot_axis
from robocog.messages import frozen_array
from robocog.scenario import Knowledge
from robocog.urdf import robot_frames

ROOT = "world"
BASE = "base_link"


@dataclass(frozen=True)
class RobotFrames:
    """The robot's frames from its URDF, in parent-before-child order."""

    urdf_path: Path
    frames: tuple[Any, ...]
    joint_nodes: tuple[str, ...]  # movable joints, whose transforms change
    origins: Mapping[str, np.ndarray]  # joint node -> parent_T_joint at zero angle
    axes: Mapping[str, np.ndarray]  # joint node -> unit axis in the joint frame
    prismatic: frozenset[str]


def load_robot_frames(urdf_path: str | Path) -> RobotFrames:
    frames = tuple(robot_frames(urdf_path))
    movable = [f for f in frames if f.joint_type in ("revolute", "continuous", "prismatic")]
    return RobotFrames(
        urdf_path=Path(urdf_path),
        frames=frames,
        joint_nodes=tuple(f.name for f in movable),
        origins={f.name: np.asarray(f.parent_T_child, dtype=float) for f in movable},
        axes={f.name: np.asarray(f.axis, dtype=float) for f in movable},
        prismatic=frozenset(f.name for f in movable if f.joint_type == "prismatic"),
    )


def joint_node_transforms(
    frames: RobotFrames, positions: Mapping[str, float]
) -> dict[str, np.ndarray]:
    """parent_T_joint of the given movable joints at their angles (rad) or offsets (m)."""
    result: dict[str, np.ndarray] = {}
    for name, q in positions.items():
        if name not in frames.origins:
            continue
        axis = frames.axes[name]
        if name in frames.prismatic:
            motion = make_transform(translation=axis * q)
        else:
            motion = make_transform(rotation=rot_axis(axis, q))
        result[name] = frozen_array(frames.origins[name] @ motion)
    return result


def build_innermodel(bb: Blackboard, scenario: Knowledge, frames: RobotFrames) -> None:
    """Add the map, the robot at its initial belief and its URDF frames to ``bb``."""
    bb.add_node(
        "map",
        "Object",
        ROOT,
        np.eye(4),
        {
            "segments": frozen_array(scenario.map.known_segments()),
            "wall_thickness": scenario.map.wall_thickness,
            "wall_height": scenario.map.wall_height,
        },
        writer="world",
    )
    bb.add_node(
        BASE,
        "Robot",
        ROOT,
        pose2_to_matrix(np.asarray(scenario.robot.belief)),
        {"radius": scenario.robot.radius, "urdf": str(frames.urdf_path)},
        writer="localizer",
    )
    for frame in frames.frames:
        if frame.name == BASE:
            continue
        writer = "sim" if frame.name in frames.joint_nodes else "robot_model"
        attributes: dict[str, Any] = {}
        if frame.name in frames.joint_nodes:
            attributes = {
                "axis": tuple(float(v) for v in frame.axis),
                "joint_type": frame.joint_type,
                "limits": (frame.limits.lower, frame.limits.upper),
            }
        bb.add_node(
            frame.name,
            frame.node_type,
            frame.parent,
            np.asarray(frame.parent_T_child, dtype=float),
            attributes,
            writer=writer,
        )

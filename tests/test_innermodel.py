"""The InnerModel built from the scenario and the robot's URDF."""

from __future__ import annotations

import numpy as np
import pytest

from blackboard import Blackboard
from robocog.geometry import pose2_to_matrix
from robocog.innermodel import build_innermodel, joint_node_transforms, load_robot_frames
from robocog.scenario import bundled_scenarios_dir, load_scenario, resolve_asset

SMOKE = bundled_scenarios_dir() / "smoke.toml"


@pytest.fixture
def built() -> tuple:
    scenario = load_scenario(SMOKE)
    frames = load_robot_frames(resolve_asset(SMOKE, scenario.robot.urdf))
    bb = Blackboard()
    build_innermodel(bb, scenario.knowledge(), frames)
    return bb, scenario, frames


def test_the_robots_sensors_and_joints_are_typed_nodes(built: tuple) -> None:
    bb, _, frames = built
    assert bb.node("base_link").type == "Robot"
    assert bb.node("laser_link").type == "Laser"
    assert bb.node("camera_link").type == "RGBD"
    assert bb.node("arm_joint_1").type == "Joint"
    assert len(frames.joint_nodes) == 11  # head 2, arm 7, fingers 2


def test_the_laser_sits_in_the_world_where_the_belief_puts_the_base(built: tuple) -> None:
    bb, scenario, _ = built
    world_T_base = pose2_to_matrix(np.asarray(scenario.knowledge().robot.belief))
    expected = world_T_base @ np.array([0.22, 0.0, 0.20, 1.0])
    laser_origin = bb.transform("world", "laser_link", np.zeros((1, 3)))[0]
    np.testing.assert_allclose(laser_origin, expected[:3], atol=1e-9)


def test_a_joint_transform_turns_the_child_frames(built: tuple) -> None:
    bb, _, frames = built
    before = bb.transform("base_link", "camera_optical_frame")
    sim = bb.client("sim", writes=[f"tf/{n}" for n in frames.joint_nodes])
    for node, transform in joint_node_transforms(frames, {"head_pan_joint": 0.5}).items():
        sim.set_transform(node, transform)
    after = bb.transform("base_link", "camera_optical_frame")
    optical_axis_before, optical_axis_after = before[:3, 2], after[:3, 2]
    turned = np.arctan2(optical_axis_after[1], optical_axis_after[0]) - np.arctan2(
        optical_axis_before[1], optical_axis_before[0]
    )
    assert turned == pytest.approx(0.5, abs=1e-6)


def test_the_map_segments_are_an_attribute_of_the_map_node(built: tuple) -> None:
    bb, scenario, _ = built
    segments = bb.node("map").attributes["segments"]
    np.testing.assert_array_equal(segments, scenario.map.array())

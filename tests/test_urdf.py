"""The robot's URDF: one file that pybullet, pinocchio and robocog.urdf read the same way."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pinocchio as pin
import pybullet as pb
import pytest

from robocog.geometry import make_transform, rot_axis
from robocog.urdf import UrdfError, parse_urdf, robot_frames

URDF = Path(__file__).resolve().parent.parent / "scenarios" / "robots" / "ursus.urdf"
ARM = [f"arm_joint_{i}" for i in range(1, 8)]
FINGERS = ["finger_left_joint", "finger_right_joint"]
MOVABLE = ["head_pan_joint", "head_tilt_joint", *ARM, *FINGERS]


@pytest.fixture(scope="module")
def bullet():
    """A DIRECT client with the robot loaded: (client, body, {link name: link index})."""
    client = pb.connect(pb.DIRECT)
    body = pb.loadURDF(str(URDF), flags=pb.URDF_USE_INERTIA_FROM_FILE, physicsClientId=client)
    links = {
        pb.getJointInfo(body, j, physicsClientId=client)[12].decode(): j
        for j in range(pb.getNumJoints(body, physicsClientId=client))
    }
    yield client, body, links
    pb.disconnect(physicsClientId=client)


@pytest.fixture(scope="module")
def pinocchio_model():
    model = pin.buildModelFromUrdf(str(URDF))
    return model, model.createData()


def bullet_link_pose(bullet, link: str) -> np.ndarray:
    client, body, links = bullet
    state = pb.getLinkState(
        body, links[link], computeForwardKinematics=True, physicsClientId=client
    )
    rotation = np.asarray(pb.getMatrixFromQuaternion(state[5])).reshape(3, 3)
    return make_transform(rotation, np.asarray(state[4]))


def set_bullet_joints(bullet, positions: dict[str, float]) -> None:
    client, body, _ = bullet
    for j in range(pb.getNumJoints(body, physicsClientId=client)):
        name = pb.getJointInfo(body, j, physicsClientId=client)[1].decode()
        if name in positions:
            pb.resetJointState(body, j, positions[name], physicsClientId=client)


def pinocchio_frame_pose(pinocchio_model, frame: str, positions: dict[str, float]) -> np.ndarray:
    model, data = pinocchio_model
    q = pin.neutral(model)
    for name, value in positions.items():
        q[model.joints[model.getJointId(name)].idx_q] = value
    pin.framesForwardKinematics(model, data, q)
    return data.oMf[model.getFrameId(frame)].homogeneous


def test_the_urdf_has_head_arm_and_two_prismatic_finger_joints():
    model = parse_urdf(URDF)
    assert model.root == "base_link"
    assert sorted(j.name for j in model.movable_joints) == sorted(MOVABLE)
    assert all(j.type == "revolute" for j in model.movable_joints if j.name not in FINGERS)
    fingers = [j for j in model.movable_joints if j.name in FINGERS]
    assert [j.type for j in fingers] == ["prismatic", "prismatic"]
    assert all(j.limits.lower == 0.0 and j.limits.upper == 0.05 for j in fingers)


def test_pybullet_and_pinocchio_agree_on_the_movable_joints(bullet, pinocchio_model):
    client, body, _ = bullet
    movable = [
        pb.getJointInfo(body, j, physicsClientId=client)[1].decode()
        for j in range(pb.getNumJoints(body, physicsClientId=client))
        if pb.getJointInfo(body, j, physicsClientId=client)[2] != pb.JOINT_FIXED
    ]
    model, _ = pinocchio_model
    assert model.nq == model.nv == len(movable) == 11
    assert sorted(model.names[1:]) == sorted(movable) == sorted(MOVABLE)


def test_pybullet_pinocchio_and_the_parser_place_the_camera_alike_at_zero(bullet, pinocchio_model):
    set_bullet_joints(bullet, dict.fromkeys(MOVABLE, 0.0))
    from_bullet = bullet_link_pose(bullet, "camera_optical_frame")
    from_pinocchio = pinocchio_frame_pose(pinocchio_model, "camera_optical_frame", {})
    from_parser = parse_urdf(URDF).link_pose("camera_optical_frame")
    np.testing.assert_allclose(from_bullet, from_pinocchio, atol=1e-6)
    np.testing.assert_allclose(from_parser, from_pinocchio, atol=1e-9)
    assert 1.3 < from_pinocchio[2, 3] < 1.4  # head height about 1.35 m


@pytest.mark.parametrize("frame", ["grasp_frame", "hand_tag_link", "camera_optical_frame"])
def test_all_three_readers_agree_at_a_bent_configuration(bullet, pinocchio_model, frame):
    rng = np.random.default_rng(3)
    positions = {name: float(rng.uniform(-1.0, 1.0)) for name in MOVABLE}
    positions.update({name: float(rng.uniform(0.0, 0.05)) for name in FINGERS})
    set_bullet_joints(bullet, positions)
    expected = pinocchio_frame_pose(pinocchio_model, frame, positions)
    np.testing.assert_allclose(bullet_link_pose(bullet, frame), expected, atol=1e-6)
    np.testing.assert_allclose(parse_urdf(URDF).link_pose(frame, positions), expected, atol=1e-9)


def test_the_optical_frame_looks_forward_with_x_right_and_y_down():
    base_T_optical = parse_urdf(URDF).link_pose("camera_optical_frame")
    np.testing.assert_allclose(base_T_optical[:3, 2], [1, 0, 0], atol=1e-9)  # z forward
    np.testing.assert_allclose(base_T_optical[:3, 0], [0, -1, 0], atol=1e-9)  # x right
    np.testing.assert_allclose(base_T_optical[:3, 1], [0, 0, -1], atol=1e-9)  # y down


def test_the_laser_sits_low_at_the_front_and_the_shoulder_front_right():
    model = parse_urdf(URDF)
    np.testing.assert_allclose(model.link_pose("laser_link")[:3, 3], [0.22, 0.0, 0.20])
    shoulder = model.link_pose("arm_base_link")[:3, 3]
    assert shoulder[0] > 0.0 and shoulder[1] < 0.0 and 0.95 < shoulder[2] < 1.1


def test_the_arm_reaches_about_seven_tenths_of_a_metre_when_stretched():
    model = parse_urdf(URDF)
    stretched = {"arm_joint_2": np.pi / 2}  # arm straight forward
    shoulder = model.link_pose("arm_link_2", stretched)[:3, 3]
    grasp = model.link_pose("grasp_frame", stretched)[:3, 3]
    assert 0.6 < np.linalg.norm(grasp - shoulder) < 0.75
    assert grasp[0] > 0.6  # in front of the robot


def test_collision_geometry_is_primitives_that_pinocchio_loads():
    model = pin.buildModelFromUrdf(str(URDF))
    geometry = pin.buildGeomFromUrdf(
        model, str(URDF), pin.COLLISION, package_dirs=[str(URDF.parent)]
    )
    assert geometry.ngeoms >= 10
    assert all(not obj.meshPath or obj.meshPath.isupper() for obj in geometry.geometryObjects)
    visual = pin.buildGeomFromUrdf(model, str(URDF), pin.VISUAL, package_dirs=[str(URDF.parent)])
    assert any(obj.meshPath.endswith("tag_plate.obj") for obj in visual.geometryObjects)


def test_every_inertia_is_positive_definite_and_physically_possible(pinocchio_model):
    model, _ = pinocchio_model
    for inertia in model.inertias[1:]:
        assert inertia.mass > 0.0
        principal = np.linalg.eigvalsh(inertia.inertia)
        assert principal.min() > 0.0
        assert principal[0] + principal[1] >= principal[2] - 1e-12  # triangle inequality


def test_robot_frames_lists_parents_first_with_innermodel_node_types():
    frames = robot_frames(URDF)
    names = [frame.name for frame in frames]
    seen: set[str] = set()
    for frame in frames:
        assert frame.parent is None or frame.parent in seen
        seen.add(frame.name)
    types = {frame.name: frame.node_type for frame in frames}
    assert types["base_link"] == "Robot"
    assert types["laser_link"] == "Laser"
    assert types["camera_link"] == "RGBD"
    assert types["camera_optical_frame"] == "Transform"
    assert types["hand_link"] == "Link"
    assert {name for name, kind in types.items() if kind == "Joint"} == set(MOVABLE)
    assert len(names) == len(set(names))


def test_composing_robot_frames_at_given_angles_gives_the_link_pose():
    frames = {frame.name: frame for frame in robot_frames(URDF)}
    positions = {"head_pan_joint": 0.3, "head_tilt_joint": 0.5}

    def root_T(name: str) -> np.ndarray:
        frame = frames[name]
        local = frame.parent_T_child
        if frame.node_type == "Joint":
            local = local @ make_transform(rot_axis(frame.axis, positions.get(name, 0.0)))
        return local if frame.parent is None else root_T(frame.parent) @ local

    expected = parse_urdf(URDF).link_pose("camera_optical_frame", positions)
    np.testing.assert_allclose(root_T("camera_optical_frame"), expected, atol=1e-12)


def test_joint_nodes_carry_axis_and_limits():
    frame = next(f for f in robot_frames(URDF) if f.name == "arm_joint_4")
    np.testing.assert_allclose(frame.axis, [0.0, 1.0, 0.0])
    assert frame.joint_type == "revolute"
    assert frame.limits.lower < 0.0 < frame.limits.upper
    assert frame.limits.effort > 0.0 and frame.limits.velocity > 0.0


def test_a_urdf_naming_an_unknown_link_is_an_error_naming_it(tmp_path):
    broken = tmp_path / "broken.urdf"
    broken.write_text(
        '<robot name="r"><link name="a"/>'
        '<joint name="j" type="fixed"><parent link="a"/><child link="ghost"/></joint></robot>'
    )
    with pytest.raises(UrdfError, match="ghost"):
        parse_urdf(broken)

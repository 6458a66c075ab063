"""The markerless cup detector on rendered head-camera images (issue #10)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from actors.head import look_at_angles
from robocog.geometry import invert_transform
from robocog.perception.objects import detect_object
from robocog.scenario import parse_scenario
from robocog.urdf import parse_urdf
from sim.world import SimWorld

ROOT = Path(__file__).resolve().parent.parent
URDF = ROOT / "scenarios" / "robots" / "ursus.urdf"
RED = (0.85, 0.1, 0.1)

SCENE = {
    "name": "cup_scene",
    "map": {
        "segments": [[-3, -3, 3, -3], [3, -3, 3, 3], [3, 3, -3, 3], [-3, 3, -3, -3]],
        "tables": [{"name": "table", "center": [1.0, 0.0], "size": [1.0, 0.8], "height": 0.8}],
    },
    "world": {
        "objects": [
            {"name": "cup", "on": "table", "position": [0.8, -0.2], "radius": 0.035,
             "height": 0.1, "color": list(RED)},
            {"name": "tin", "on": "table", "position": [1.2, 0.3], "radius": 0.03,
             "height": 0.12, "color": [0.1, 0.3, 0.85]},
        ]
    },
    "robot": {"start": [0.0, 0.0, 0.0]},
    "tasks": [{"kind": "idle", "duration_s": 1}],
}


@pytest.fixture(scope="module")
def world():
    scenario = parse_scenario(SCENE)
    with SimWorld(scenario, ROOT / "scenarios" / "x.toml", rng=np.random.default_rng(0)) as sim:
        sim.step(120)
        yield sim


def _look_and_render(world: SimWorld, point: np.ndarray):
    pan, tilt = look_at_angles(parse_urdf(URDF), point)
    world.set_joint_targets({"head_pan_joint": pan, "head_tilt_joint": tilt})
    world.step(240)
    rgb, depth = world.render_camera(640, 480, 60.0)
    base_T_camera = invert_transform(world.true_base_transform()) @ world.true_link_pose(
        "camera_optical_frame"
    )
    return rgb, depth, world.camera_intrinsics(640, 480, 60.0), base_T_camera


@pytest.mark.parametrize("spot", [(0.62, -0.15), (0.9, -0.25), (1.15, 0.1)])
def test_a_rendered_cup_is_found_within_a_centimetre_at_0_6_to_1_2_m(world, spot) -> None:
    world.place_object("cup", spot)
    world.step(60)
    truth = (invert_transform(world.true_base_transform()) @ world.true_object_pose("cup"))[:3, 3]
    assert 0.6 <= np.linalg.norm(truth[:2]) <= 1.2
    rgb, depth, K, base_T_camera = _look_and_render(world, truth)
    found = detect_object(rgb, depth, K, base_T_camera, radius=0.035, height=0.1, color=RED,
                          table_height=0.8)
    assert found is not None
    assert np.linalg.norm(found.position - truth) < 0.01
    assert found.confidence > 0.5
    assert abs(found.plane_z - 0.8) < 0.005
    assert found.bottom_m < 0.02  # standing on the table, not lifted


def test_an_object_of_another_colour_or_size_is_not_taken_for_the_cup(world) -> None:
    world.place_object("cup", (0.8, -0.2))
    world.step(60)
    tin = (invert_transform(world.true_base_transform()) @ world.true_object_pose("tin"))[:3, 3]
    rgb, depth, K, base_T_camera = _look_and_render(world, tin)
    # near the tin, with the cup's colour: nothing there is red
    assert detect_object(rgb, depth, K, base_T_camera, radius=0.035, height=0.1, color=RED,
                         table_height=0.8, near=tin, near_radius_m=0.2) is None
    blue = detect_object(rgb, depth, K, base_T_camera, radius=0.03, height=0.12,
                         color=(0.1, 0.3, 0.85), table_height=0.8)
    assert blue is not None and np.linalg.norm(blue.position - tin) < 0.01
    # the tin's colour but the cup's (shorter, wider) size: a poor match
    wrong = detect_object(rgb, depth, K, base_T_camera, radius=0.035, height=0.05,
                          color=(0.1, 0.3, 0.85), table_height=0.8)
    assert wrong is None or wrong.confidence < 0.3


def test_scenario_keys_for_tables_objects_and_bring_are_checked() -> None:
    from robocog.scenario import ScenarioError

    good = {**SCENE, "tasks": [{"kind": "bring", "object": "cup", "from": "table",
                                "to": "table", "place": [1.2, -0.1], "trials": 2}]}
    scenario = parse_scenario(good)
    assert scenario.tasks[0].from_ == "table"
    # the table's edges join what the laser sees and what the planner keeps clear of: its
    # outline inset by half a wall, which the planner grows by half a wall again
    table = scenario.map.tables[0]
    faces, (lines, offset) = scenario.map.faces(), scenario.map.obstacles()
    assert len(faces) == 4 * len(scenario.map.segments) + 4
    assert len(lines) == len(scenario.map.segments) + 4
    edge = np.array([table.center[0] + 0.5 * table.size[0], table.center[1]])
    from robocog.geometry import point_segment_distance

    assert point_segment_distance(edge[None], faces[-4:]).min() < 1e-9
    assert abs(point_segment_distance(edge[None], lines[-4:]).min() - offset) < 1e-9
    bad_on = {**SCENE, "world": {"objects": [{**SCENE["world"]["objects"][0], "on": "sofa"}]}}
    with pytest.raises(ScenarioError, match=r"world.objects\[0\].on: no table named 'sofa'"):
        parse_scenario(bad_on, "s.toml")
    off_table = {**SCENE, "world": {"objects": [{**SCENE["world"]["objects"][0],
                                                  "position": [2.0, 0.0]}]}}
    with pytest.raises(ScenarioError, match="is not on table 'table'"):
        parse_scenario(off_table, "s.toml")
    bad_place = {**good, "tasks": [{**good["tasks"][0], "place": [3.0, 3.0]}]}
    with pytest.raises(ScenarioError, match=r"tasks\[0\].place"):
        parse_scenario(bad_place, "s.toml")
    unknown = {**good, "tasks": [{**good["tasks"][0], "colour": "red"}]}
    with pytest.raises(ScenarioError, match=r"tasks\[0\].colour: unknown key"):
        parse_scenario(unknown, "s.toml")

"""The simulated laser after the speed work: bullet still casts every ray, against the same
walls (their ray-only triangle mesh), and what it measures is the map's geometry."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from robocog.localization.cgr import wall_faces
from robocog.localization.raycast import raycast
from robocog.scenario import load_scenario
from sim.world import LASER_LINK, SimWorld

SCENARIOS = Path(__file__).resolve().parent.parent / "scenarios"


def test_wall_ranges_equal_the_maps_exact_ray_cast_while_driving_and_turning() -> None:
    path = SCENARIOS / "smoke.toml"
    spec = load_scenario(path)
    laser = spec.robot.laser.model_copy(update={"noise_std_m": 0.0})
    spec = spec.model_copy(update={"robot": spec.robot.model_copy(update={"laser": laser})})
    faces = wall_faces(spec.map.array(), spec.map.wall_thickness)
    on_walls = 0
    with SimWorld(spec, path, rng=np.random.default_rng(0)) as world:
        world.set_base_command(0.2, 0.0, 0.4)
        for _ in range(20):
            world.step(24)
            world_T_laser = world.true_link_pose(LASER_LINK)
            ranges, angles = world.scan()
            yaw = np.arctan2(world_T_laser[1, 0], world_T_laser[0, 0])
            expected = raycast(world_T_laser[:2, 3], yaw + angles, faces, laser.max_range_m)
            assert np.all(np.isfinite(ranges))  # a closed room: every ray returns
            wall = np.abs(ranges - expected) < 0.05  # the others hit the box or the person
            assert wall.mean() > 0.8
            assert np.abs(ranges - expected)[wall].max() < 1e-4
            assert np.all(ranges[~wall] < expected[~wall])  # in front of the wall, never behind
            on_walls += int(wall.sum())
        assert world.collision_count == 0
    assert on_walls > 8000

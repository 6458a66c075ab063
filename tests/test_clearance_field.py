"""The clearance field's proofs and the shortcut's sight memory never change an answer."""

from __future__ import annotations

import numpy as np
import pytest

from robocog.navigation.clearance_field import ClearanceField
from robocog.navigation.freespace import GRID_MIN_SEGMENTS, MapCollision
from robocog.navigation.shortcut import SightMemory, shortcut_path


def shelves(rows: int = 12, cols: int = 12) -> np.ndarray:
    """A hall of small square shelves: enough segments to be indexed like a building."""
    segs = [[0.0, 0.0, 30.0, 0.0], [30.0, 0.0, 30.0, 30.0], [30.0, 30.0, 0.0, 30.0],
            [0.0, 30.0, 0.0, 0.0]]  # fmt: skip
    for i in range(rows):
        for j in range(cols):
            x, y = 1.5 + 2.3 * i, 1.5 + 2.3 * j
            s = 0.6 + 0.3 * ((i * 7 + j * 3) % 4)
            segs += [[x, y, x + s, y], [x + s, y, x + s, y + s], [x + s, y + s, x, y + s],
                     [x, y + s, x, y]]  # fmt: skip
    return np.array(segs)


@pytest.fixture(scope="module")
def hall() -> MapCollision:
    collision = MapCollision(shelves(), robot_radius=0.3, margin=0.05)
    assert collision.grid is not None and len(collision.segments) > GRID_MIN_SEGMENTS
    return collision


def exact_free(collision: MapCollision, a: np.ndarray, b: np.ndarray, need: np.ndarray):
    return collision.edges_clearance(a, b) >= need


def test_the_fields_proofs_agree_with_the_exact_sweep(hall: MapCollision) -> None:
    rng = np.random.default_rng(3)
    a = rng.uniform(0.2, 29.8, (3000, 2))
    b = a + rng.normal(0.0, 2.0, (3000, 2)).clip(-6, 6)
    b = b.clip(0.2, 29.8)
    need = rng.uniform(0.1, hall.clearance, 3000)
    exact = exact_free(hall, a, b, need)
    field = hall.clearance_field()
    for step in (0.5, 0.1):
        free, blocked = field.classify(a, b, need, step)
        assert not (free & blocked).any()
        assert exact[free].all(), "a motion proven free is not"
        assert not exact[blocked].any(), "a motion proven blocked is free"
    # and it decides most of them: that is its point
    assert (free | blocked).mean() > 0.8


def test_edges_free_on_an_indexed_map_is_the_exact_answer(hall: MapCollision) -> None:
    rng = np.random.default_rng(5)
    a = rng.uniform(0.2, 29.8, (2000, 2))
    b = (a + rng.normal(0.0, 1.5, (2000, 2))).clip(0.2, 29.8)
    need = np.where(rng.random(2000) < 0.3, hall.robot_radius, hall.clearance)
    np.testing.assert_array_equal(hall.edges_free(a, b, need), exact_free(hall, a, b, need))
    points = rng.uniform(0.2, 29.8, (2000, 2))
    exact_points = hall.distance(points) >= hall.clearance
    np.testing.assert_array_equal(hall.points_free(points), exact_points)


def test_a_clearance_beyond_the_fields_reach_is_refused() -> None:
    field = ClearanceField(shelves(2, 2), np.array([0.0, 0.0, 30.0, 30.0]), reach=0.4)
    with pytest.raises(ValueError, match="reach"):
        field.classify(np.zeros((1, 2)), np.ones((1, 2)), np.array([0.35]), step=0.5)


def test_the_sight_memory_gives_the_same_path_with_fewer_checks(hall: MapCollision) -> None:
    rng = np.random.default_rng(7)
    # a wandering path through the hall's aisles (its own hops need not be checked)
    path = np.cumsum(rng.normal(0.0, 0.4, (40, 2)), axis=0) + [15.0, 15.0]
    path = path.clip(0.5, 29.5)
    rows = np.arange(len(path))
    rows[0] = rows[-1] = -1  # the start and goal are not nodes
    memory = SightMemory(len(path), owner=hall)
    plain = shortcut_path(hall, path, max_points=16)
    first = shortcut_path(hall, path, max_points=16, rows=rows, memory=memory)
    asked = memory.misses
    second = shortcut_path(hall, path, max_points=16, rows=rows, memory=memory)
    np.testing.assert_array_equal(first, plain)
    np.testing.assert_array_equal(second, plain)
    assert asked > 0 and memory.misses == asked  # the second pass measured nothing new
    assert memory.hits > 0


def test_the_sight_memory_stays_within_its_capacity() -> None:
    memory = SightMemory(1000, capacity=500)
    for lo in range(0, 5000, 100):
        keys = memory.keys(np.arange(lo, lo + 100) % 1000, np.arange(lo, lo + 100) % 997 + 1)
        memory.remember(keys[keys >= 0], np.ones((keys >= 0).sum(), dtype=bool))
        assert len(memory) <= 500

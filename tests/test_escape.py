"""Stepping a blocked base out (robocog.navigation.escape): room, direction, memory."""

from __future__ import annotations

import math

import numpy as np
import pytest

from robocog.navigation.controller import front_distance
from robocog.navigation.escape import ObstacleMemory, choose_escape, escape_room, in_blind_sector

FOV, MARGIN = math.radians(270.0), math.radians(20.0)


def test_something_beside_the_disc_does_not_stop_a_step_past_it() -> None:
    # 0.29 m to the left, a hair ahead: inside the 0.3 m disc, not touching a 0.28 m body
    beside = np.array([[0.02, 0.29]])
    assert front_distance(beside, 0.3) == 0.0  # the plain check counts it as touching
    assert escape_room(beside, 0.3) == math.inf


def test_something_inside_the_disc_ahead_stops_the_step() -> None:
    assert escape_room(np.array([[0.2, 0.1]]), 0.3) == 0.0


def test_outside_the_disc_the_room_is_the_plain_free_travel() -> None:
    points = np.array([[1.0, 0.1], [2.0, -0.2], [0.5, 0.5]])
    assert escape_room(points, 0.3) == pytest.approx(front_distance(points, 0.3))


def test_wedged_between_a_box_and_a_person_the_base_steps_out_the_open_side() -> None:
    # a box's face along the left side and behind (where the laser is blind: remembered), a
    # person just ahead-right; the way straight back is closed by the box
    box = np.array([[-0.2 + 0.02 * k, 0.25] for k in range(-10, 3)])
    person = np.array([[0.25, -0.1 - 0.02 * k] for k in range(8)])
    seen = np.vstack([person])
    choice = choose_escape(seen, box, math.pi, 0.3, FOV, MARGIN, min_room=0.35)
    assert choice is not None
    angle, room = choice
    way = np.array([math.cos(angle), math.sin(angle)])
    assert room >= 0.35
    # the step moves away from both: neither comes closer than it is
    for points in (box, person):
        now = np.hypot(points[:, 0], points[:, 1]).min()
        after = np.hypot(*(points - 0.2 * way).T).min()
        assert after >= now - 0.01


def test_with_no_way_out_there_is_no_escape() -> None:
    ring = np.array([[0.33 * math.cos(a), 0.33 * math.sin(a)] for a in np.linspace(0, 2 * math.pi, 90)])
    assert choose_escape(ring, np.zeros((0, 2)), math.pi, 0.3, FOV, MARGIN, min_room=0.35) is None


def test_straight_back_wins_when_it_has_room() -> None:
    ahead = np.array([[0.4, 0.0]])
    angle, _ = choose_escape(ahead, np.zeros((0, 2)), math.pi, 0.3, FOV, MARGIN, min_room=0.35)
    assert abs(math.atan2(math.sin(angle - math.pi), math.cos(angle - math.pi))) < 1e-9


def test_the_blind_sector_is_behind() -> None:
    assert in_blind_sector(math.pi, FOV, MARGIN) and not in_blind_sector(0.0, FOV, MARGIN)
    assert not in_blind_sector(math.radians(110.0), FOV, MARGIN)
    assert in_blind_sector(math.radians(120.0), FOV, MARGIN)


def test_the_memory_forgets_the_old_and_the_far() -> None:
    memory = ObstacleMemory(keep_s=10.0, cell_m=0.05, reach_m=1.5)
    memory.add(np.array([[1.0, 0.0], [1.01, 0.01]]), 0.0, np.zeros(2))  # one cell
    assert len(memory) == 1
    memory.add(np.array([[0.0, 1.0]]), 5.0, np.zeros(2))
    assert len(memory.recent(5.0)) == 2
    memory.add(np.zeros((0, 2)), 10.5, np.zeros(2))  # the first is 10.5 s old
    assert memory.recent(10.5).tolist() == [[0.0, 1.0]]
    memory.add(np.zeros((0, 2)), 11.0, np.array([3.0, 3.0]))  # the robot moved away
    assert len(memory) == 0

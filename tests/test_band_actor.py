"""The band actor on a bare blackboard: laser through the InnerModel, blocked, deformed, cleared."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from actors.band import BandActor
from actors.runtime import ActorContext
from blackboard import Blackboard, Event, NodeType
from robocog.geometry import make_transform, pose2_to_matrix, rot_z
from robocog.messages import PoseEstimate, Scan, frozen_array
from robocog.scenario import Scenario, parse_scenario

LASER_X = 0.22  # laser_link ahead of base_link, metres
EMPTY_POINTS = np.empty((0, 2))


def corridor(**band: Any) -> Scenario:
    """A 10 x 3 m room; walls at y = 0 and y = 3."""
    return parse_scenario(
        {
            "name": "room",
            "map": {"segments": [[0, 0, 10, 0], [10, 0, 10, 3], [10, 3, 0, 3], [0, 3, 0, 0]]},
            "robot": {"start": [1.0, 1.5, 0.0]},
            "band": band,
            "tasks": [{"kind": "navigate", "goals": [[9.0, 1.5]]}],
        }
    )


class FakeRuntime:
    def __init__(self) -> None:
        self.now = 0.0

    def pull(self, success: bool, reason: str, source: str = "") -> None:
        raise AssertionError("the band never stops the run")


class Harness:
    """Blackboard with the robot (world -> base_link -> laser_link), a planner and a sim."""

    def __init__(self, scenario: Scenario | None = None) -> None:
        self.bb = Blackboard()
        self.runtime = FakeRuntime()
        self.actor = BandActor((scenario or corridor()).knowledge())
        client = self.bb.client("band", writes=self.actor.writes)
        runtime: Any = self.runtime  # stands in for the clock view and the stop switch
        self.ctx = ActorContext(self.actor.name, client, np.random.default_rng(0), runtime, runtime)
        self.bb.add_node("base_link", NodeType.ROBOT, None, np.eye(4), writer="localizer")
        self.bb.add_node(
            "laser_link",
            NodeType.LASER,
            "base_link",
            make_transform(translation=np.array([LASER_X, 0.0, 0.2])),
            writer="robot_model",
        )
        self.localizer = self.bb.client("localizer", writes=["belief/*"])
        self.planner = self.bb.client("planner", writes=["path/*", "goal_x"])
        self.sim = self.bb.client("sim", writes=["laser/*"])
        self.events: list[Event] = []
        self.bb.subscribe(None, self.events.append)
        self.pose = np.array([1.0, 1.5, 0.0])
        self.actor.setup(self.ctx)

    def at(self, t: float) -> Harness:
        self.runtime.now = t
        self.bb.set_time(t)
        return self

    def robot(self, x: float, y: float, yaw: float = 0.0) -> None:
        self.pose = np.array([x, y, yaw])
        self.localizer.set_transform("base_link", pose2_to_matrix(self.pose))
        self.localizer.set(
            "belief/pose",
            PoseEstimate(self.runtime.now, frozen_array(self.pose), frozen_array(np.eye(3) * 1e-4)),
        )

    def path(self, points: list[list[float]], path_id: int = 1) -> None:
        self.planner.update({"path/points": np.asarray(points, dtype=float), "path/id": path_id})

    def scan(self, world_points: np.ndarray) -> None:
        """A scan whose returns are the given world points (K, 2), as the laser sees them."""
        world_T_laser = pose2_to_matrix(self.pose) @ make_transform(
            translation=np.array([LASER_X, 0.0, 0.2])
        )
        local = (np.asarray(world_points, dtype=float) - world_T_laser[:2, 3]) @ rot_z(
            self.pose[2]
        )[:2, :2]
        ranges, angles = np.hypot(local[:, 0], local[:, 1]), np.arctan2(local[:, 1], local[:, 0])
        order = np.argsort(angles)
        self.sim.set(
            "laser/scan",
            Scan(self.runtime.now, frozen_array(ranges[order]), frozen_array(angles[order])),
        )

    def step(self) -> None:
        self.actor.step(self.ctx)

    def of(self, kind: str) -> list[Event]:
        return [event for event in self.events if event.type == kind]


@pytest.fixture
def harness() -> Harness:
    h = Harness()
    h.robot(1.0, 1.5)
    h.path([[1.0, 1.5], [9.0, 1.5]])
    return h


def test_the_band_starts_at_the_robot_and_follows_the_path(harness: Harness) -> None:
    harness.step()
    nodes = harness.bb.get("band/nodes")
    assert np.allclose(nodes[0], [1.0, 1.5]) and np.allclose(nodes[-1], [9.0, 1.5])
    assert harness.bb.get("band/length") == pytest.approx(8.0, abs=0.01)
    assert harness.bb.get("band/state")["active"] and harness.bb.get("band/state")["path_id"] == 1


def test_laser_points_go_to_the_world_through_the_innermodel(harness: Harness) -> None:
    # The robot faces +y; a post 0.45 m beside the path must push the band, whatever the yaw.
    harness.robot(1.0, 1.5, np.pi / 2)
    harness.scan(np.array([[4.0, 1.05]]))
    for step in range(10):
        harness.at(0.05 * step).step()
    nodes = harness.bb.get("band/nodes")
    near = nodes[np.abs(nodes[:, 0] - 4.0) < 0.3]
    assert near[:, 1].min() > 1.55  # pushed away from the post, to +y


def test_a_stale_scan_is_not_used(harness: Harness) -> None:
    harness.scan(np.array([[4.0, 1.5]]))
    harness.at(5.0).step()
    assert not harness.bb.get("band/state")["blocked"]
    assert harness.bb.get("band/state")["deformation_m"] < 1e-6


def test_an_unmapped_wall_across_the_band_posts_path_blocked_with_its_points(
    harness: Harness,
) -> None:
    box = np.column_stack([np.full(40, 4.0), np.linspace(0.1, 2.9, 40)])
    harness.scan(box)
    harness.step()
    assert not harness.of("path_blocked")  # blocked, but not for a whole second yet
    harness.at(1.0).scan(box)
    harness.step()
    (blocked,) = harness.of("path_blocked")
    points = np.asarray(blocked.data["points"])
    assert blocked.data["path_id"] == 1 and blocked.data["reason"] == "clearance"
    assert blocked.data["kind"] == "obstacle"
    assert np.allclose(points[:, 0], 4.0, atol=1e-3) and len(points) > 2
    harness.at(5.0).scan(box)
    harness.step()
    assert len(harness.of("path_blocked")) == 1  # once per path
    harness.path([[1.0, 1.5], [9.0, 1.5]], path_id=2)
    harness.at(5.05).scan(box)
    harness.step()
    assert len(harness.of("path_blocked")) == 1  # the same place, told 4 s ago: not again
    harness.at(11.5).scan(box)
    harness.step()
    assert len(harness.of("path_blocked")) == 2
    assert harness.actor.stats()["blocked_events"] == 2


def test_someone_walking_across_the_band_is_not_a_blocked_path(harness: Harness) -> None:
    person = np.array([4.0, 1.5])
    ring = person + 0.25 * np.column_stack(
        [np.cos(np.linspace(0, 2 * np.pi, 30)), np.sin(np.linspace(0, 2 * np.pi, 30))]
    )
    track = {"id": 7, "x": 4.0, "y": 1.5, "vx": 0.0, "vy": 0.6, "speed": 0.6, "moving": True,
             "moved": True, "static_s": 0.0, "width": 0.5, "age_s": 3.0}
    tracker = harness.bb.client("tracker", writes=["people/*"])
    for step in range(40):
        t = 0.05 * step
        tracker.set("people/tracks", [track])
        harness.at(t).scan(ring)
        harness.step()
    # the band is not bent round them (nor blocked): the controller waits for them to cross
    state = harness.bb.get("band/state")
    assert not state["blocked"] and state["deformation_m"] < 0.05
    assert not harness.of("path_blocked")


def test_someone_walking_along_the_band_still_bends_it(harness: Harness) -> None:
    # off the plan's line by 0.2 m, walking at the robot along it: the band goes round them
    person = np.array([4.0, 1.7])
    ring = person + 0.25 * np.column_stack(
        [np.cos(np.linspace(0, 2 * np.pi, 30)), np.sin(np.linspace(0, 2 * np.pi, 30))]
    )
    track = {"id": 7, "x": 4.0, "y": 1.7, "vx": -0.6, "vy": 0.0, "speed": 0.6, "moving": True,
             "moved": True, "static_s": 0.0, "width": 0.5, "age_s": 3.0}
    tracker = harness.bb.client("tracker", writes=["people/*"])
    for step in range(40):
        tracker.set("people/tracks", [track])
        harness.at(0.05 * step).scan(ring)
        harness.step()
    nodes = np.asarray(harness.bb.get("band/nodes"))
    near = nodes[np.abs(nodes[:, 0] - 4.0) < 0.5]
    assert len(near) and np.all(np.hypot(near[:, 0] - 4.0, near[:, 1] - 1.7) > 0.3)


def test_a_squeeze_by_mapped_walls_alone_is_not_posted() -> None:
    h = Harness()
    h.robot(1.0, 0.35)
    h.path([[1.0, 0.35], [9.0, 0.35]])  # hugging the mapped wall at y = 0
    wall = np.column_stack([np.linspace(0.5, 9.5, 80), np.full(80, 0.05)])
    h.scan(wall)
    h.step()
    assert h.bb.get("band/state")["blocked"]
    assert not h.of("path_blocked")


def test_a_push_beyond_the_threshold_posts_band_deformed_once(harness: Harness) -> None:
    harness.scan(np.array([[5.0, 1.3]]))
    for step in range(20):
        harness.at(0.05 * step).step()
    deformed = harness.of("band_deformed")
    assert len(deformed) == 1 and deformed[0].data["deformation_m"] > 0.25
    assert harness.actor.stats()["deformations"] == 1


def test_goal_reached_drops_the_band(harness: Harness) -> None:
    harness.step()
    harness.planner.post("goal_reached", {"goal_id": "ev1"})
    harness.step()
    assert len(harness.bb.get("band/nodes")) == 0
    assert not harness.bb.get("band/state")["active"]


def test_the_band_shrinks_to_nothing_as_the_robot_arrives(harness: Harness) -> None:
    for step, x in enumerate(np.linspace(1.0, 9.0, 60)):
        harness.at(0.05 * step).robot(x, 1.5)
        harness.step()
    assert len(harness.bb.get("band/nodes")) == 0
    assert harness.bb.get("band/state")["done"]


def test_an_empty_path_clears_the_band(harness: Harness) -> None:
    harness.step()
    harness.planner.set("path/points", np.empty((0, 2)))
    harness.step()
    assert len(harness.bb.get("band/nodes")) == 0


def test_what_the_laser_saw_before_the_robot_turned_away_still_bends_the_band() -> None:
    # facing west the laser sees a post beside the way; turned east (the post now in its blind
    # sector, no returns there) the band must still keep off it: relaxed without it, the band
    # cut through where a person stood and the robot turned back and forth for minutes
    h = Harness()
    post = np.array([1.4, 1.75])
    ring = post + 0.15 * np.column_stack(
        [np.cos(np.linspace(0, 2 * np.pi, 24)), np.sin(np.linspace(0, 2 * np.pi, 24))]
    )
    h.robot(2.0, 1.5, np.pi)
    h.path([[2.0, 1.5], [0.5, 1.5]])
    for step in range(10):
        h.at(0.05 * step).scan(ring)
        h.step()
    h.robot(2.0, 1.5, 0.0)  # turned round: the post is behind, out of the laser's view
    for step in range(10, 40):
        h.at(0.05 * step).scan(np.array([[6.0, 1.5]]))  # a return far ahead, nothing behind
        h.step()
    nodes = np.asarray(h.bb.get("band/nodes"))
    assert np.hypot(nodes[:, 0] - post[0], nodes[:, 1] - post[1]).min() > 0.4
    # facing the post's place again, with nothing there now, the memory of it is dropped
    h.robot(2.0, 1.5, np.pi)
    h.at(2.5).scan(np.array([[0.2, 1.5]]))
    h.step()
    faces = h.actor._faces_near(h.pose[:2])
    assert len(h.actor._remembered_behind(h.ctx, h.pose, EMPTY_POINTS, [], faces)) == 0


def test_a_post_just_outside_the_lasers_view_from_the_laser_is_still_remembered() -> None:
    # 125 deg round from the base's centre, 0.56 m away, is 140 deg round from the laser 0.22 m
    # ahead of it: out of the laser's 270 deg. Judged from the centre it counted as seen, so
    # forgotten, while the scan had no return there; the band cut through the person again
    h = Harness()
    bearing = np.radians(125.0)
    post = np.array([2.0, 1.5]) + 0.56 * np.array([np.cos(bearing), np.sin(bearing)])
    ring = post + 0.03 * np.column_stack(
        [np.cos(np.linspace(0, 2 * np.pi, 24)), np.sin(np.linspace(0, 2 * np.pi, 24))]
    )
    h.robot(2.0, 1.5, bearing)  # facing it
    h.path([[2.0, 1.5], [post[0] - 0.1, post[1] + 1.0]])
    for step in range(5):
        h.at(0.05 * step).scan(ring)
        h.step()
    h.robot(2.0, 1.5, 0.0)  # turned: the post at 125 deg from the centre, unseen by the laser
    for step in range(5, 10):
        h.at(0.05 * step).scan(np.array([[6.0, 1.5]]))
        h.step()
    faces = h.actor._faces_near(h.pose[:2])
    behind = h.actor._remembered_behind(h.ctx, h.pose, EMPTY_POINTS, [], faces)
    assert len(behind) and np.hypot(*(behind.mean(axis=0) - post)) < 0.15

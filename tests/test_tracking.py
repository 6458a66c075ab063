"""The people tracker on synthetic laser scans of cylinders and boxes."""

from __future__ import annotations

import math

import numpy as np

from robocog.navigation.tracking import PeopleTracker, TrackerConfig, clusters, unexplained

ANGLES = np.radians(np.arange(-180.0, 180.0, 0.5))


def scan(sensor: np.ndarray, circles: list[tuple[np.ndarray, float]],
         boxes: list[tuple[np.ndarray, np.ndarray]] = (), noise: float = 0.01,
         rng: np.random.Generator | None = None) -> np.ndarray:
    """World points a 0.5-degree laser at ``sensor`` sees of circles (centre, r) and
    axis-aligned boxes (low corner, high corner)."""
    rng = rng or np.random.default_rng(0)
    d = np.column_stack([np.cos(ANGLES), np.sin(ANGLES)])
    best = np.full(len(ANGLES), np.inf)
    for centre, radius in circles:
        oc = sensor - centre
        b = d @ oc
        disc = b**2 - (oc @ oc - radius**2)
        t = -b - np.sqrt(np.maximum(disc, 0.0))
        best = np.where((disc > 0) & (t > 0), np.minimum(best, t), best)
    for low, high in boxes:
        with np.errstate(divide="ignore", invalid="ignore"):
            t1 = (low - sensor) / d
            t2 = (high - sensor) / d
        near = np.nanmax(np.minimum(t1, t2), axis=1)
        far = np.nanmin(np.maximum(t1, t2), axis=1)
        hit = (near <= far) & (near > 0)
        best = np.where(hit, np.minimum(best, near), best)
    ok = np.isfinite(best) & (best < 8.0)
    ranges = best[ok] + rng.normal(0.0, noise, int(ok.sum()))
    return sensor + ranges[:, None] * d[ok]


def test_a_walking_cylinder_gets_its_velocity_within_0_1_m_s() -> None:
    tracker = PeopleTracker()
    rng = np.random.default_rng(3)
    velocity = np.array([0.6, -0.3])
    sensor = np.array([0.0, 0.0])
    for k in range(40):  # 4 s at 10 Hz; the robot drives too, so the viewpoint changes
        now = 0.1 * k
        sensor = np.array([0.2 * now, 0.1 * now])
        person = np.array([1.0, 3.0]) + velocity * now
        tracks = tracker.update(scan(sensor, [(person, 0.25)], rng=rng), sensor, now)
    assert len(tracks) == 1
    track = tracks[0]
    assert np.linalg.norm(track.velocity - velocity) < 0.1
    assert np.linalg.norm(track.position - person) < 0.1
    assert track.moving and track.moved


def test_two_people_crossing_keep_their_identities() -> None:
    tracker = PeopleTracker()
    rng = np.random.default_rng(4)
    sensor = np.array([0.0, 0.0])
    a0, va = np.array([1.0, 2.0]), np.array([0.6, 0.0])
    # b's path crosses a's; at 3 s they pass 0.6 m apart (centres), near (3, 2.3)
    b0, vb = np.array([3.99, 1.02]), np.array([-0.3, 0.5])
    ids: dict[str, int] = {}
    for k in range(60):
        now = 0.1 * k
        a, b = a0 + va * now, b0 + vb * now
        tracks = tracker.update(scan(sensor, [(a, 0.25), (b, 0.25)], rng=rng), sensor, now)
        if k == 10:  # before they meet: name the tracks by who they follow
            for track in tracks:
                ids["a" if np.linalg.norm(track.position - a) < 0.3 else "b"] = track.id
    assert set(ids) == {"a", "b"}
    by_id = {track.id: track for track in tracks}
    assert min(np.linalg.norm((a0 + va * t) - (b0 + vb * t)) for t in np.linspace(0, 6, 61)) < 0.65
    assert np.linalg.norm(by_id[ids["a"]].position - a) < 0.3
    assert np.linalg.norm(by_id[ids["b"]].position - b) < 0.3
    assert np.linalg.norm(by_id[ids["a"]].velocity - va) < 0.2
    assert np.linalg.norm(by_id[ids["b"]].velocity - vb) < 0.2


def test_a_box_passed_by_the_robot_stays_static() -> None:
    tracker = PeopleTracker()
    rng = np.random.default_rng(5)
    box = (np.array([2.0, 1.5]), np.array([2.6, 2.1]))
    for k in range(80):  # the robot drives past the box at 0.5 m/s
        now = 0.1 * k
        sensor = np.array([0.5 * now - 0.5, 0.0])
        tracks = tracker.update(scan(sensor, [], [box], rng=rng), sensor, now)
        assert all(not track.moving for track in tracks), tracks
    assert len(tracks) == 1
    assert tracks[0].static_s(now) > 7.0 and not tracks[0].moved
    assert tracks[0].speed < 0.12


def test_a_person_who_stops_becomes_static_but_is_remembered_as_a_person() -> None:
    tracker = PeopleTracker()
    rng = np.random.default_rng(6)
    sensor = np.array([0.0, 0.0])
    for k in range(80):
        now = 0.1 * k
        person = np.array([1.0 + 0.5 * min(now, 3.0), 2.0])  # walks 3 s, then stands
        tracks = tracker.update(scan(sensor, [(person, 0.25)], rng=rng), sensor, now)
    (track,) = tracks
    assert track.moved and not track.moving
    assert 3.0 < track.static_s(now) < 5.0


def test_clusters_and_unexplained_returns() -> None:
    faces = np.array([[-5.0, -1.0, 5.0, -1.0]])
    points = np.array([[0.0, -1.0], [1.0, -0.98], [0.0, 1.0], [0.05, 1.02], [0.1, 1.0],
                       [3.0, 3.0]])
    left = unexplained(points, faces, 0.12)
    assert len(left) == 4
    found = clusters(left, np.zeros(2), TrackerConfig())
    assert len(found) == 1  # the lone point at (3, 3) is noise
    centre = found[0].centre
    assert centre[1] > 1.0  # pushed behind the arc, away from the sensor
    assert math.isclose(centre[0], 0.05, abs_tol=0.05)


def test_a_person_lost_for_a_moment_and_found_standing_is_still_a_person() -> None:
    tracker = PeopleTracker()
    rng = np.random.default_rng(7)
    sensor = np.array([0.0, 0.0])
    for k in range(30):  # walks 3 s
        person = np.array([1.0 + 0.5 * 0.1 * k, 2.0])
        tracker.update(scan(sensor, [(person, 0.25)], rng=rng), sensor, 0.1 * k)
    for k in range(30, 50):  # hidden for 2 s (the track is dropped)
        tracker.update(np.empty((0, 2)), sensor, 0.1 * k)
    assert not tracker.confirmed()
    for k in range(50, 90):  # seen again standing where it stopped
        tracks = tracker.update(scan(sensor, [(person, 0.25)], rng=rng), sensor, 0.1 * k)
    (track,) = tracks
    assert track.moved and not track.moving


def test_a_paused_person_lost_and_found_again_keeps_standing_time_and_walk() -> None:
    # a robot turning on the spot loses a paused person from view and finds them again; the
    # new track must say how long they have really stood there (and which way they walked),
    # or the crossing policy waits for someone who "just stopped" for ever
    tracker = PeopleTracker()
    rng = np.random.default_rng(9)
    sensor = np.array([0.0, 0.0])
    person = np.array([1.0, 2.0])
    for k in range(30):  # walks 3 s east, then stands at (2.45, 2.0)
        person = np.array([1.0 + 0.5 * 0.1 * k, 2.0])
        tracker.update(scan(sensor, [(person, 0.25)], rng=rng), sensor, 0.1 * k)
    now = 3.0
    for _ in range(3):  # stands; seen 2 s, hidden 1.5 s (the track is dropped), three times
        for _ in range(20):
            now += 0.1
            tracks = tracker.update(scan(sensor, [(person, 0.25)], rng=rng), sensor, now)
        for _ in range(15):
            now += 0.1
            tracker.update(np.empty((0, 2)), sensor, now)
        assert not tracker.confirmed()
    for _ in range(10):
        now += 0.1
        tracks = tracker.update(scan(sensor, [(person, 0.25)], rng=rng), sensor, now)
    (track,) = tracks
    assert track.moved and not track.moving
    assert track.static_s(now) > 8.0  # stood since about t = 3 s, through three re-births
    assert track.walk[0] > 0.3 and abs(track.walk[1]) < 0.15  # the walk east is kept


def test_a_box_that_takes_over_a_persons_walk_is_a_box_again_after_standing() -> None:
    tracker = PeopleTracker()
    rng = np.random.default_rng(8)
    sensor = np.array([0.0, 0.0])
    box = (np.array([2.3, 1.8]), np.array([2.7, 2.2]))
    for k in range(30):  # a person walks up to the box and is lost behind it
        person = np.array([1.0 + 0.4 * 0.1 * k, 2.6])
        tracker.update(scan(sensor, [(person, 0.25)], rng=rng), sensor, 0.1 * k)
    t = 3.0
    for k in range(5):
        tracker.update(np.empty((0, 2)), sensor, t + 0.1 * k)
    t += 0.5
    for k in range(40):  # the box comes into view where the person vanished
        tracks = tracker.update(scan(sensor, [], [box], rng=rng), sensor, t + 0.1 * k)
    assert any(track.moved for track in tracks)  # taken for the person again, for now
    t += 4.0
    for k in range(160):  # it stands for 16 s more and never walks
        tracks = tracker.update(scan(sensor, [], [box], rng=rng), sensor, t + 0.1 * k)
    assert tracks and not any(track.moved or track.moving for track in tracks)


def test_a_person_half_cut_off_by_the_edge_of_the_field_of_view_is_placed_right() -> None:
    sensor = np.array([5.0, 3.72])
    person = np.array([3.57, 3.58])
    points = scan(sensor, [(person, 0.25)], rng=np.random.default_rng(5))
    for cut in (person[1], person[1] + 0.1):  # only the arc's upper part is in view
        visible = points[points[:, 1] > cut]
        (cluster,) = clusters(visible, sensor, TrackerConfig())
        assert np.linalg.norm(cluster.centre - person) < 0.05


def test_the_indexed_unexplained_test_gives_the_full_tests_answer() -> None:
    from robocog.mapping.segment_grid import SegmentGrid

    rng = np.random.default_rng(6)
    faces = rng.uniform(0.0, 10.0, (60, 4))
    points = rng.uniform(-1.0, 11.0, (500, 2))
    on_faces = faces[:50, :2] + rng.random((50, 1)) * (faces[:50, 2:] - faces[:50, :2])
    points = np.vstack([points, on_faces + rng.normal(0.0, 0.05, (50, 2))])
    full = unexplained(points, faces, 0.12)
    indexed = unexplained(points, faces, 0.12, SegmentGrid(faces, cell_m=0.5))
    assert 0 < len(full) < len(points)
    np.testing.assert_array_equal(indexed, full)


def test_a_box_seen_through_a_door_as_the_robot_drives_by_does_not_walk() -> None:
    # a wall along y = 0, a wall x 7.95..8.05 across it with a door at y 1.0..1.9, and a
    # 0.6 x 0.5 m box in the room beyond it; the robot drives west past the door at 0.6 m/s.
    # The box comes out from behind the jamb as a growing straight edge, whose centre slid
    # at 0.3 m/s: no person's circle fits a box's face, so it is never a walker
    walls = [((0.0, -0.05), (12.0, 0.05)), ((7.95, 0.0), (8.05, 1.0)), ((7.95, 1.9), (8.05, 3.2))]
    faces = np.array([
        face for (x0, y0), (x1, y1) in walls
        for face in ([x0, y0, x1, y0], [x1, y0, x1, y1], [x1, y1, x0, y1], [x0, y1, x0, y0])
    ])
    solids = [(np.array(low), np.array(high)) for low, high in walls]
    box = (np.array([7.1, 0.15]), np.array([7.7, 0.65]))
    tracker = PeopleTracker()
    rng = np.random.default_rng(5)
    seen = False
    for k in range(60):
        now = 0.1 * k
        sensor = np.array([9.5 - 0.6 * now, 1.44])
        points = scan(sensor, [], [box, *solids], rng=rng)
        bearing = np.arctan2(points[:, 1] - sensor[1], points[:, 0] - sensor[0])
        points = points[np.cos(bearing - math.pi) >= math.cos(math.radians(135.0))]  # 270 deg
        tracks = tracker.update(unexplained(points, faces, 0.12), sensor, now)
        seen = seen or bool(tracks)
        assert all(not track.moving and not track.moved for track in tracks), tracks
    assert seen


def test_something_too_wide_to_walk_that_moves_is_not_standing() -> None:
    # a 1 m wide cart pushed at 0.5 m/s (or two people whose returns merge into one cluster):
    # wider than a person, so it does not count as walking; but it has not stood still
    # either (what blocks a path is what stands)
    tracker = PeopleTracker()
    rng = np.random.default_rng(8)
    sensor = np.array([0.0, 0.0])
    for k in range(50):
        now = 0.1 * k
        low = np.array([0.5 + 0.5 * now, 1.5])
        tracks = tracker.update(scan(sensor, [], [(low, low + [1.0, 0.4])], rng=rng), sensor, now)
    assert tracks and all(not track.moving for track in tracks)
    assert all(track.static_s(now) < 1.0 for track in tracks)

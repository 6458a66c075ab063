"""Tests of the blackboard: the InnerModel maths, versions, snapshots, access and events."""

from __future__ import annotations

import asyncio
import json
import logging
from typing import Any

import numpy as np
import pytest

from blackboard import (
    AccessError,
    Blackboard,
    Client,
    Event,
    NodeType,
    OwnershipError,
    UnknownNodeError,
)


def pose(yaw: float = 0.0, x: float = 0.0, y: float = 0.0, z: float = 0.0) -> np.ndarray:
    """``parent_T_child`` for a rotation ``yaw`` (rad) about z and a translation (m)."""
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0, x], [s, c, 0, y], [0, 0, 1, z], [0, 0, 0, 1.0]])


@pytest.fixture
def bb() -> Blackboard:
    board = Blackboard()
    board.set_time(10.0)
    return board


@pytest.fixture
def sim(bb: Blackboard) -> Client:
    """The robot of the brief: world -> base (yaw 90°, t=(1,2,0)) -> laser (t=(0.2,0,0.3)),
    and a camera beside the laser on the base."""
    client = bb.client("sim", writes=["odom/*", "truth/*"])
    client.add_node("base", NodeType.ROBOT, "world", pose(np.pi / 2, 1, 2, 0))
    client.add_node("laser", NodeType.LASER, "base", pose(0, 0.2, 0, 0.3))
    client.add_node("camera", NodeType.RGBD, "base", pose(0, 0, 0.1, 0.5))
    return client


def capture_events(bb: Blackboard, types: list[str] | None = None) -> list[Event]:
    events: list[Event] = []
    bb.subscribe(types, events.append)
    return events


# -- transforms -----------------------------------------------------------------------


def test_a_fresh_blackboard_holds_only_the_world_node(bb: Blackboard) -> None:
    assert bb.nodes() == ["world"]
    assert bb.node("world").type == NodeType.TRANSFORM


def test_the_laser_origin_is_at_1_2p2_0p3_in_world(bb: Blackboard, sim: Client) -> None:
    origin = bb.transform("world", "laser", np.zeros((1, 3)))
    np.testing.assert_allclose(origin, [[1.0, 2.2, 0.3]], atol=1e-12)


def test_world_T_laser_is_world_T_base_times_base_T_laser(bb: Blackboard, sim: Client) -> None:
    expected = pose(np.pi / 2, 1, 2, 0) @ pose(0, 0.2, 0, 0.3)
    np.testing.assert_allclose(bb.transform("world", "laser"), expected, atol=1e-12)


def test_transform_between_siblings_composes_through_their_parent(
    bb: Blackboard, sim: Client
) -> None:
    laser_origin_in_camera = bb.transform("camera", "laser", [0.0, 0.0, 0.0])
    np.testing.assert_allclose(laser_origin_in_camera, [0.2, -0.1, -0.2], atol=1e-12)


def test_transform_back_and_forth_is_the_identity(bb: Blackboard, sim: Client) -> None:
    round_trip = bb.transform("laser", "world") @ bb.transform("world", "laser")
    np.testing.assert_allclose(round_trip, np.eye(4), atol=1e-12)


def test_transform_of_a_node_to_itself_is_the_identity(bb: Blackboard, sim: Client) -> None:
    np.testing.assert_array_equal(bb.transform("laser", "laser"), np.eye(4))


def test_mapping_many_points_equals_mapping_each_point(bb: Blackboard, sim: Client) -> None:
    points = np.random.default_rng(0).normal(size=(50, 3))
    each = [bb.transform("camera", "laser") @ np.append(p, 1.0) for p in points]
    np.testing.assert_allclose(bb.transform("camera", "laser", points), np.array(each)[:, :3])


def test_transform_follows_a_changed_edge(bb: Blackboard, sim: Client) -> None:
    bb.transform("world", "laser")
    sim.set_transform("base", pose(0, 5, 0, 0))
    np.testing.assert_allclose(bb.transform("world", "laser", [0, 0, 0]), [5.2, 0, 0.3])


def test_a_returned_transform_is_read_only(bb: Blackboard, sim: Client) -> None:
    with pytest.raises(ValueError):
        bb.transform("world", "laser")[0, 3] = 1.0


def test_transform_of_an_unknown_node_raises(bb: Blackboard, sim: Client) -> None:
    with pytest.raises(UnknownNodeError):
        bb.transform("world", "gripper")


def test_set_transform_rejects_a_matrix_that_is_not_homogeneous(
    bb: Blackboard, sim: Client
) -> None:
    with pytest.raises(ValueError):
        sim.set_transform("base", np.ones((4, 4)))


def test_the_root_transform_cannot_be_written(bb: Blackboard) -> None:
    god = bb.client("god", writes=["tf/*"])
    with pytest.raises(ValueError):
        god.set_transform("world", pose(0, 1, 0, 0))


# -- versions and stamps --------------------------------------------------------------


def test_each_write_bumps_the_global_version_by_one(bb: Blackboard, sim: Client) -> None:
    before = bb.version
    assert sim.set("odom/x", 1.0) == before + 1
    assert bb.version == before + 1


def test_a_key_remembers_the_version_stamp_and_writer_of_its_last_write(
    bb: Blackboard, sim: Client
) -> None:
    bb.set_time(12.5)
    version = sim.set("odom/x", 1.0)
    sim.set("odom/y", 2.0)
    entry = bb.entry("odom/x")
    assert (entry.version, entry.stamp, entry.writer) == (version, 12.5, "sim")
    assert bb.key_version("odom/x") == version


def test_key_version_of_a_key_never_written_is_zero(bb: Blackboard) -> None:
    assert bb.key_version("odom/x") == 0


def test_an_equal_write_refreshes_the_stamp_but_not_the_version(
    bb: Blackboard, sim: Client
) -> None:
    version = sim.set("odom/x", (1.0, 2.0))
    bb.set_time(11.0)
    assert sim.set("odom/x", (1.0, 2.0)) == version
    assert bb.entry("odom/x").version == version
    assert bb.entry("odom/x").stamp == 11.0


def test_an_equal_array_write_does_not_bump_the_version(bb: Blackboard, sim: Client) -> None:
    version = sim.set("odom/scan", np.arange(5.0))
    assert sim.set("odom/scan", np.arange(5.0)) == version


def test_a_value_of_another_type_is_a_change(bb: Blackboard, sim: Client) -> None:
    version = sim.set("odom/x", 1)
    assert sim.set("odom/x", 1.0) == version + 1


def test_update_commits_all_its_keys_as_one_version(bb: Blackboard, sim: Client) -> None:
    version = sim.update({"odom/x": 1.0, "odom/y": 2.0, "odom/theta": 0.5})
    assert version == bb.version
    assert {bb.key_version(k) for k in ("odom/x", "odom/y", "odom/theta")} == {version}


def test_update_writes_nothing_when_one_key_is_not_owned(bb: Blackboard, sim: Client) -> None:
    version = bb.version
    with pytest.raises(OwnershipError):
        sim.update({"odom/x": 1.0, "plan/path": []})
    assert bb.version == version
    assert not bb.has("odom/x")


def test_an_array_is_stored_as_a_read_only_copy(bb: Blackboard, sim: Client) -> None:
    scan = np.zeros(3)
    sim.set("odom/scan", scan)
    scan[0] = 7.0
    stored = bb.get("odom/scan")
    assert stored[0] == 0.0
    assert not stored.flags.writeable


# -- snapshots ------------------------------------------------------------------------


def test_a_snapshot_does_not_see_later_writes(bb: Blackboard, sim: Client) -> None:
    sim.set("odom/x", 1.0)
    snapshot = bb.snapshot()
    sim.set("odom/x", 2.0)
    sim.set("odom/y", 3.0)
    assert snapshot.get("odom/x") == 1.0
    assert not snapshot.has("odom/y")
    assert snapshot.version == bb.version - 2


def test_a_snapshot_transform_uses_the_edges_of_its_time(bb: Blackboard, sim: Client) -> None:
    snapshot = bb.snapshot()
    sim.set_transform("base", pose(0, 5, 0, 0))
    np.testing.assert_allclose(snapshot.transform("world", "laser", [0, 0, 0]), [1, 2.2, 0.3])
    np.testing.assert_allclose(bb.transform("world", "laser", [0, 0, 0]), [5.2, 0, 0.3])


def test_a_snapshot_does_not_know_nodes_added_after_it(bb: Blackboard, sim: Client) -> None:
    snapshot = bb.snapshot()
    sim.add_node("imu", NodeType.IMU, "base")
    with pytest.raises(UnknownNodeError):
        snapshot.transform("world", "imu")


# -- ownership ------------------------------------------------------------------------


def test_declaring_a_key_another_client_owns_raises(bb: Blackboard) -> None:
    bb.client("planner", writes=["plan/path"])
    with pytest.raises(OwnershipError, match="planner"):
        bb.client("band", writes=["plan/path"])


def test_declaring_a_key_under_another_clients_prefix_raises(bb: Blackboard) -> None:
    bb.client("planner", writes=["plan/*"])
    with pytest.raises(OwnershipError):
        bb.client("band", writes=["plan/band"])


def test_a_client_may_declare_its_own_keys_again_after_a_restart(bb: Blackboard) -> None:
    bb.client("planner", writes=["plan/*"])
    again = bb.client("planner", writes=["plan/*"])
    assert again.set("plan/path", [(0.0, 0.0)]) == bb.version


def test_writing_another_clients_key_raises_naming_key_owner_and_writer(
    bb: Blackboard, sim: Client
) -> None:
    band = bb.client("band", writes=["band/*"])
    with pytest.raises(OwnershipError) as error:
        band.set("odom/x", 1.0)
    assert all(word in str(error.value) for word in ("odom/x", "sim", "band"))


def test_writing_an_undeclared_key_raises(bb: Blackboard) -> None:
    with pytest.raises(OwnershipError):
        bb.client("band").set("band/path", [])


def test_the_adding_client_owns_the_nodes_transform_and_attributes(
    bb: Blackboard, sim: Client
) -> None:
    sim.set_attribute("laser", "max_range", 30.0)
    other = bb.client("other")
    with pytest.raises(OwnershipError):
        other.set_transform("laser", np.eye(4))
    with pytest.raises(OwnershipError):
        other.set_attribute("laser", "max_range", 5.0)
    assert bb.get("attr/laser/max_range") == 30.0


def test_adding_a_node_whose_keys_another_client_owns_raises(bb: Blackboard) -> None:
    bb.client("joints", writes=["tf/*"])
    with pytest.raises(OwnershipError):
        bb.client("sim").add_node("base", NodeType.ROBOT, "world")
    assert "base" not in bb.nodes()


def test_adding_a_duplicate_node_raises(bb: Blackboard, sim: Client) -> None:
    with pytest.raises(ValueError):
        sim.add_node("laser", NodeType.LASER, "base")


def test_adding_a_node_under_an_unknown_parent_raises(bb: Blackboard, sim: Client) -> None:
    with pytest.raises(UnknownNodeError):
        sim.add_node("finger", NodeType.LINK, "hand")


def test_adding_a_node_bumps_the_version_once(bb: Blackboard, sim: Client) -> None:
    before = bb.version
    sim.add_node("mug", NodeType.OBJECT, None, pose(0, 3, 0, 0.8), {"color": "red"})
    assert bb.version == before + 1
    assert bb.node("mug").parent == "world"


def test_node_keys_cannot_be_declared_by_clients(bb: Blackboard) -> None:
    with pytest.raises(OwnershipError, match="blackboard"):
        bb.client("rogue", writes=["node/*"])


# -- restricted reads -----------------------------------------------------------------


def test_reading_a_restricted_key_without_declaring_it_raises(bb: Blackboard, sim: Client) -> None:
    sim.set("truth/pose", (1.0, 2.0, 0.0))
    with pytest.raises(AccessError, match="truth/pose"):
        bb.client("localizer").get("truth/pose")


def test_a_declared_reader_may_read_a_restricted_key(bb: Blackboard, sim: Client) -> None:
    sim.set("truth/pose", (1.0, 2.0, 0.0))
    assert bb.client("evaluator", reads=["truth/*"]).get("truth/pose") == (1.0, 2.0, 0.0)


def test_the_raw_store_reads_restricted_keys_freely(bb: Blackboard, sim: Client) -> None:
    sim.set("truth/pose", (1.0, 2.0, 0.0))
    assert bb.get("truth/pose") == (1.0, 2.0, 0.0)


def test_a_client_snapshot_applies_the_clients_restrictions(bb: Blackboard, sim: Client) -> None:
    sim.set("truth/pose", (1.0, 2.0, 0.0))
    with pytest.raises(AccessError):
        bb.client("localizer").snapshot().get("truth/pose")


def test_readers_of_truth_are_the_clients_that_read_it(bb: Blackboard, sim: Client) -> None:
    sim.update({"truth/pose": (1.0, 2.0, 0.0), "odom/x": 1.0})
    bb.client("evaluator", reads=["truth/*"]).get("truth/pose")
    bb.client("localizer").get("odom/x")
    assert bb.readers_of("truth/") == {"evaluator"}
    assert bb.readers_of("odom/") == {"localizer"}


def test_a_refused_read_does_not_count_as_a_read(bb: Blackboard, sim: Client) -> None:
    sim.set("truth/pose", (1.0, 2.0, 0.0))
    with pytest.raises(AccessError):
        bb.client("localizer").get("truth/pose")
    assert "localizer" not in bb.readers_of("truth/")


def test_activity_records_writes_and_restricted_reads(bb: Blackboard, sim: Client) -> None:
    sim.set("truth/pose", (1.0, 2.0, 0.0))
    evaluator = bb.client("evaluator", reads=["truth/*", "odom/*"])
    evaluator.get("truth/pose")
    evaluator.get("odom/x", None)
    assert bb.activity()[-2:] == [
        (10.0, "sim", "write", "truth/pose"),
        (10.0, "evaluator", "read", "truth/pose"),
    ]


# -- declared reads: every read path is checked ---------------------------------------


def _declared_board() -> tuple[Blackboard, Client]:
    board = Blackboard()
    writer = board.client("sim", writes=["laser/*", "odom/*", "truth/*", "tf/*"])
    writer.set("laser/scan", 1)
    writer.set("odom/pose", 2)
    writer.set("truth/pose", 3)
    board.add_node("base", "Robot", None, writer="sim")
    board.add_node("laser", "Laser", "base", writer="sim")
    return board, board.client("localizer", writes=["belief/*"], reads=["laser/*"])


@pytest.mark.parametrize(
    "read",
    [
        lambda c: c.get("odom/pose"),
        lambda c: c.entry("odom/pose"),
        lambda c: c.has("odom/pose"),
        lambda c: c.key_version("odom/pose"),
        lambda c: c.transform("base", "laser"),
        lambda c: c.node("laser"),
        lambda c: c.snapshot().get("odom/pose"),
        lambda c: c.snapshot().has("odom/pose"),
        lambda c: c.snapshot().key_version("odom/pose"),
        lambda c: c.snapshot().transform("base", "laser"),
        lambda c: c.snapshot().keys("odom/"),
        lambda c: c.snapshot().node("laser"),
        lambda c: asyncio.run(c.changed(["odom/pose"], since=0, timeout=0.01)),
        lambda c: asyncio.run(c.changed("odom/*", since=0, timeout=0.01)),
        lambda c: c.get("truth/pose"),
    ],
    ids=[
        "get", "entry", "has", "key_version", "transform", "node", "snapshot.get",
        "snapshot.has", "snapshot.key_version", "snapshot.transform", "snapshot.keys",
        "snapshot.node", "changed", "changed-prefix", "truth",
    ],
)
def test_every_read_path_refuses_an_undeclared_key(read: Any) -> None:
    board, localizer = _declared_board()
    with pytest.raises(AccessError, match="localizer"):
        read(localizer)
    assert not (board.readers_of("odom/") | board.readers_of("truth/")) & {"localizer"}


def test_declared_reads_and_own_writes_are_readable_and_recorded() -> None:
    board, _ = _declared_board()
    localizer = board.client(
        "localizer", writes=["belief/*"], reads=["laser/*", "odom/pose", "node/*", "tf/*", "attr/*"]
    )
    localizer.set("belief/pose", 4)
    assert localizer.get("belief/pose") == 4
    assert localizer.get("laser/scan") == 1 and localizer.has("odom/pose")
    assert localizer.transform("base", "laser").shape == (4, 4)
    assert localizer.node("laser").parent == "base"
    assert {"laser/scan", "odom/pose", "tf/laser", "node/base"} <= board._reads["localizer"]
    assert board.readers_of("odom/") == {"localizer"}
    with pytest.raises(AccessError, match="truth/pose"):
        localizer.snapshot().get("truth/pose")


def test_the_activity_stream_is_bounded() -> None:
    board = Blackboard(activity_len=3)
    writer = board.client("w", writes=["k/*"])
    for i in range(10):
        writer.set(f"k/{i}", i)
    assert [key for *_, key in board.activity()] == ["k/7", "k/8", "k/9"]


def test_access_map_lists_declared_writers_and_readers(bb: Blackboard) -> None:
    bb.client("planner", writes=["plan/*"])
    bb.client("evaluator", reads=["truth/*"])
    access = bb.access_map()
    assert access["writers"]["plan/*"] == ["planner"]
    assert access["readers"]["truth/*"] == ["evaluator"]


# -- waiting on change ----------------------------------------------------------------


async def test_changed_wakes_on_a_write_to_a_watched_key(bb: Blackboard, sim: Client) -> None:
    since = bb.version
    waiting = asyncio.create_task(bb.changed(["odom/x"], since))
    await asyncio.sleep(0)
    version = sim.set("odom/x", 1.0)
    assert await asyncio.wait_for(waiting, 1.0) == version


async def test_changed_wakes_on_a_write_under_a_watched_prefix(bb: Blackboard, sim: Client) -> None:
    waiting = asyncio.create_task(bb.changed(["odom/*"], bb.version))
    await asyncio.sleep(0)
    version = sim.set("odom/pose/x", 1.0)
    assert await asyncio.wait_for(waiting, 1.0) == version


async def test_changed_does_not_wake_on_other_keys(bb: Blackboard, sim: Client) -> None:
    waiting = asyncio.create_task(bb.changed(["odom/x"], bb.version))
    await asyncio.sleep(0)
    sim.set("odom/y", 1.0)
    sim.set("truth/x", 1.0)
    await asyncio.sleep(0.01)
    assert not waiting.done()
    waiting.cancel()


async def test_changed_does_not_wake_on_an_equal_write(bb: Blackboard, sim: Client) -> None:
    sim.set("odom/x", 1.0)
    waiting = asyncio.create_task(bb.changed(["odom/x"], bb.version))
    await asyncio.sleep(0)
    sim.set("odom/x", 1.0)
    await asyncio.sleep(0.01)
    assert not waiting.done()
    waiting.cancel()


async def test_changed_returns_at_once_when_a_key_already_changed(
    bb: Blackboard, sim: Client
) -> None:
    since = bb.version
    version = sim.set("odom/x", 1.0)
    sim.set("odom/y", 1.0)
    assert await bb.changed(["odom/x"], since) == version + 1


async def test_changed_raises_timeout_error_when_nothing_changes(bb: Blackboard) -> None:
    with pytest.raises(TimeoutError):
        await bb.changed(["odom/x"], bb.version, timeout=0.01)


async def test_a_waiter_is_forgotten_after_its_timeout(bb: Blackboard) -> None:
    with pytest.raises(TimeoutError):
        await bb.changed(["odom/x"], bb.version, timeout=0.001)
    assert not bb._waiters


async def test_changed_wakes_on_a_node_transform(bb: Blackboard, sim: Client) -> None:
    waiting = asyncio.create_task(sim.changed("tf/base", bb.version))
    await asyncio.sleep(0)
    version = sim.set_transform("base", pose(0, 3, 3, 0))
    assert await asyncio.wait_for(waiting, 1.0) == version


# -- events ---------------------------------------------------------------------------


def test_a_subscriber_receives_events_of_its_types_only(bb: Blackboard, sim: Client) -> None:
    events = capture_events(bb, ["path_blocked"])
    sim.post("goal_reached")
    blocked = sim.post("path_blocked", {"at": 3})
    assert events == [blocked]


def test_a_subscriber_to_no_types_receives_every_event(bb: Blackboard, sim: Client) -> None:
    events = capture_events(bb, None)
    posted = [sim.post("goal_reached"), sim.post("path_blocked")]
    assert events == posted


def test_an_event_carries_source_stamp_version_and_data(bb: Blackboard, sim: Client) -> None:
    event = sim.post("collision", {"with": "table"})
    assert (event.source, event.stamp, event.version) == ("sim", 10.0, bb.version)
    assert event.data == {"with": "table"}


def test_event_data_is_a_read_only_copy(bb: Blackboard, sim: Client) -> None:
    data = {"with": "table"}
    event = sim.post("collision", data)
    data["with"] = "chair"
    assert event.data["with"] == "table"
    with pytest.raises(TypeError):
        event.data["with"] = "chair"  # type: ignore[index]


def test_unsubscribe_stops_delivery(bb: Blackboard, sim: Client) -> None:
    events: list[Event] = []
    unsubscribe = bb.subscribe(None, events.append)
    unsubscribe()
    sim.post("goal_reached")
    assert events == []


def test_a_failing_subscriber_is_logged_and_the_others_still_receive(
    bb: Blackboard, sim: Client, caplog: pytest.LogCaptureFixture
) -> None:
    def broken(event: Event) -> None:
        raise RuntimeError("boom")

    bb.subscribe(None, broken)
    events = capture_events(bb)
    with caplog.at_level(logging.ERROR):
        event = sim.post("goal_reached")
    assert events == [event]
    assert "boom" in caplog.text


def test_a_queue_buffers_events_until_drained(bb: Blackboard, sim: Client) -> None:
    queue = sim.queue(["path_blocked"])
    posted = [sim.post("path_blocked"), sim.post("goal_reached"), sim.post("path_blocked")]
    assert queue.drain() == [posted[0], posted[2]]
    assert queue.drain() == []


def test_a_full_queue_drops_the_oldest_events_and_counts_them(bb: Blackboard, sim: Client) -> None:
    queue = sim.queue(None, maxlen=2)
    posted = [sim.post("tick", {"i": i}) for i in range(5)]
    assert queue.drain() == posted[3:]
    assert queue.dropped == 3


def test_a_closed_queue_receives_no_more_events(bb: Blackboard, sim: Client) -> None:
    queue = sim.queue(None)
    queue.close()
    sim.post("goal_reached")
    assert len(queue) == 0


def test_a_reaction_carries_the_id_of_the_event_it_reacts_to(bb: Blackboard) -> None:
    band, planner = bb.client("band"), bb.client("planner")
    replans: list[Event] = []

    def replan(event: Event) -> None:
        replans.append(planner.post("replan", parent=event))

    bb.subscribe(["path_blocked"], replan)
    blocked = band.post("path_blocked")
    assert blocked.parent_id is None
    assert replans[0].parent_id == blocked.id != replans[0].id


def test_recent_events_returns_the_last_n_oldest_first(bb: Blackboard, sim: Client) -> None:
    posted = [sim.post("tick", {"i": i}) for i in range(5)]
    assert bb.recent_events(2) == posted[3:]


# -- nodes and export -----------------------------------------------------------------


def test_a_node_view_shows_type_parent_children_transform_and_attributes(
    bb: Blackboard, sim: Client
) -> None:
    sim.set_attributes("laser", {"max_range": 30.0, "fov": 4.7})
    base, laser = bb.node("base"), bb.node("laser")
    assert (base.type, base.parent, base.children) == (NodeType.ROBOT, "world", ("laser", "camera"))
    np.testing.assert_array_equal(laser.parent_T_node, pose(0, 0.2, 0, 0.3))
    assert dict(laser.attributes) == {"max_range": 30.0, "fov": 4.7}


def test_a_node_version_is_the_latest_version_of_its_keys(bb: Blackboard, sim: Client) -> None:
    version = sim.set_attribute("laser", "max_range", 30.0)
    assert bb.node("laser").version == version
    assert bb.node("camera").version < version


def test_a_node_type_may_be_any_string(bb: Blackboard, sim: Client) -> None:
    sim.add_node("door", "Door", "world")
    assert bb.node("door").type == "Door"


def test_to_dict_is_json_serialisable(bb: Blackboard, sim: Client) -> None:
    sim.set_attributes("laser", {"angles": np.linspace(0, 1, 3), "bad": float("nan")})
    exported = json.loads(json.dumps(bb.to_dict(), allow_nan=False))
    laser = exported["nodes"]["laser"]
    assert (laser["type"], laser["parent"]) == ("Laser", "base")
    assert laser["attributes"] == {"angles": [0.0, 0.5, 1.0], "bad": None}
    assert laser["transform"][0][3] == pytest.approx(0.2)


def test_a_blackboard_is_built_without_an_event_loop() -> None:
    with pytest.raises(RuntimeError):
        asyncio.get_running_loop()
    assert Blackboard().version == 1

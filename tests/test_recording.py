"""``--record FILE.mcap``: a short apartment run read back with ``mcap`` as a user's viewer would.

The run is the apartment tour cut short (the first two route legs, then a 4 m tour), so it
has every navigation channel (roadmap, path, band, goal), AprilLoc's camera images and
people, in a few seconds. Messages are decoded with protobuf from the schemas in the file
itself when protobuf is importable (it ships with the ``cluster`` extra).
"""

from __future__ import annotations

import asyncio
import collections
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mcap.reader import make_reader

from robocog.app import RunOptions, run_loaded
from robocog.recording import TOPICS, Recorder
from robocog.scenario import Scenario, bundled_scenarios_dir, load_scenario

TOUR = bundled_scenarios_dir() / "apartment_tour.toml"


def short_tour() -> Scenario:
    data = load_scenario(TOUR).model_dump()
    data["tasks"][0]["waypoints"] = data["tasks"][0]["waypoints"][:3]
    data["tasks"][1]["distance_m"] = 4.0
    data["expect"]["min_distance_m"] = 0.0
    data["duration_s"] = 120.0
    return Scenario.model_validate(data)


def read(path: Path) -> dict[str, list[Any]]:
    messages: dict[str, list[Any]] = collections.defaultdict(list)
    with open(path, "rb") as stream:
        for schema, channel, message in make_reader(stream).iter_messages():
            messages[channel.topic].append((schema, channel, message))
    return messages


def decoder() -> Any:
    """schema -> (bytes -> protobuf message), built from the file's FileDescriptorSets."""
    pytest.importorskip("google.protobuf", reason="decoding needs protobuf (extra 'cluster')")
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    pool = descriptor_pool.DescriptorPool()
    classes: dict[str, Any] = {}

    def decode(schema: Any, data: bytes) -> Any:
        if schema.name not in classes:
            files = descriptor_pb2.FileDescriptorSet.FromString(schema.data)
            for file in files.file:
                try:
                    pool.Add(file)
                except TypeError:
                    pass  # already added by another schema
            classes[schema.name] = message_factory.GetMessageClass(
                pool.FindMessageTypeByName(schema.name))
        return classes[schema.name].FromString(data)

    return decode


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> tuple[dict[str, Any], dict[str, list]]:
    folder = tmp_path_factory.mktemp("record")
    path = folder / "run.mcap"
    scenario = short_tour()
    output = asyncio.run(run_loaded(scenario, TOUR, RunOptions(record=path, data_dir=folder)))
    assert path.exists() and not path.with_name("run.mcap.part").exists()
    return output.report, read(path)


def test_every_channel_is_in_the_file(recorded) -> None:
    report, messages = recorded
    assert report["success"], report["reason"]
    assert report["actors"]["recorder"]["restarts"] == 0
    missing = [t for t in TOPICS if t != "/arm_grid" and not messages.get(t)]
    assert not missing, f"channels without messages: {missing}"


def test_scans_come_at_the_laser_rate_and_tf_at_the_driver_rate(recorded) -> None:
    report, messages = recorded
    sim = report["sim_time_s"]
    scans, tfs = len(messages["/scan"]), len(messages["/tf"])
    assert abs(scans - sim * 10.0) <= 2, (scans, sim)
    assert abs(tfs - sim * 60.0) <= 2, (tfs, sim)
    images = len(messages["/camera/image"])
    assert images == len(messages["/camera/calibration"])
    assert abs(images - sim * 1.0) <= 2, (images, sim)


def test_log_times_are_sim_time(recorded) -> None:
    report, messages = recorded
    sim_ns = round(report["sim_time_s"] * 1e9)
    (_, _, final), = messages["/report"]
    assert final.log_time == sim_ns
    assert json.loads(final.data)["success"] == report["success"]
    for topic, rows in messages.items():
        times = [m.log_time for _, _, m in rows]
        assert min(times) >= 0 and max(times) <= sim_ns, topic
        assert times == sorted(times), topic
    # the driver's steps are on a 1/60 s grid
    tf_times = np.array([m.log_time for _, _, m in messages["/tf"]]) / 1e9
    assert np.allclose(tf_times * 60.0, np.round(tf_times * 60.0), atol=1e-6)


def test_headers_carry_the_same_sim_time(recorded) -> None:
    decode = decoder()
    _, messages = recorded
    for topic in ("/scan", "/belief", "/camera/image"):
        for schema, _, message in messages[topic][:20]:
            decoded = decode(schema, message.data)
            header_ns = decoded.timestamp.seconds * 1_000_000_000 + decoded.timestamp.nanos
            assert header_ns == message.log_time, topic


def test_the_tf_tree_follows_ros_conventions(recorded) -> None:
    decode = decoder()
    _, messages = recorded
    parent: dict[str, str] = {}
    last: dict[str, Any] = {}
    for schema, _, message in messages["/tf"]:
        for tf in decode(schema, message.data).transforms:
            parent[tf.child_frame_id] = tf.parent_frame_id
            last[tf.child_frame_id] = tf
    assert parent["odom"] == "map" and parent["base_link"] == "odom"
    assert parent["truth/base_link"] == "map"
    for frame in ("laser_link", "camera_optical_frame", "arm_link_3", "hand_link"):
        chain, node = [], frame
        while node in parent:
            node = parent[node]
            chain.append(node)
        assert chain[-3:] == ["base_link", "odom", "map"], (frame, chain)
    # map -> odom -> base_link lands near the truth (the belief is good to centimetres)
    odom, base, truth = last["odom"], last["base_link"], last["truth/base_link"]

    def planar(tf: Any) -> tuple[float, float, float]:
        q = tf.rotation
        return tf.translation.x, tf.translation.y, 2 * math.atan2(q.z, q.w)

    (ox, oy, oyaw), (bx, by, _), (tx, ty, _) = planar(odom), planar(base), planar(truth)
    x = ox + math.cos(oyaw) * bx - math.sin(oyaw) * by
    y = oy + math.sin(oyaw) * bx + math.cos(oyaw) * by
    assert math.hypot(x - tx, y - ty) < 0.05


def test_the_belief_carries_its_covariance(recorded) -> None:
    decode = decoder()
    _, messages = recorded
    schema, _, message = messages["/belief"][-1]
    belief = decode(schema, message.data)
    cov = np.asarray(belief.pose_covariance).reshape(6, 6)
    assert cov[0, 0] > 0 and cov[1, 1] > 0 and cov[5, 5] > 0
    assert belief.frame_id == "map" and belief.body_frame_id == "base_link"


def test_the_arm_grid_is_a_point_cloud_in_base_link(tmp_path: Path) -> None:
    decode_needed = pytest.importorskip("google.protobuf")
    assert decode_needed
    path = tmp_path / "grid.mcap"
    recorder = Recorder(record=path)
    nodes = np.array([[0.3, -0.5, 0.7], [0.35, -0.5, 0.7], [0.4, -0.45, 0.75]])
    recorder.grid(2.5, nodes)
    recorder.close()
    (schema, _, message), = read(path)["/arm_grid"]
    cloud = decoder()(schema, message.data)
    assert cloud.frame_id == "base_link" and message.log_time == 2_500_000_000
    assert np.allclose(np.frombuffer(cloud.data, dtype=np.float32).reshape(-1, 3), nodes)


def test_a_non_loopback_live_address_needs_the_explicit_opt_in() -> None:
    from robocog.recording import RecordingError

    with pytest.raises(RecordingError, match="--foxglove-public"):
        Recorder(serve=("0.0.0.0", 0))


async def test_the_live_server_advertises_the_channels_and_streams_scans() -> None:
    import io

    import aiohttp

    stdout = io.StringIO()
    options = RunOptions(foxglove=("127.0.0.1", 0), speed=4.0, duration_s=8.0, stdout=stdout)
    smoke = bundled_scenarios_dir() / "smoke.toml"
    run = asyncio.ensure_future(run_loaded(load_scenario(smoke), smoke, options))
    for _ in range(200):
        if "ws://" in stdout.getvalue() or run.done():
            break
        await asyncio.sleep(0.05)
    url = stdout.getvalue().split()[2]
    assert url.startswith("ws://127.0.0.1:")
    topics: dict[str, int] = {}
    binary = 0
    async with aiohttp.ClientSession() as session:
        async with session.ws_connect(url, protocols=("foxglove.sdk.v1",
                                                      "foxglove.websocket.v1")) as ws:
            async for message in ws:
                if message.type == aiohttp.WSMsgType.TEXT:
                    data = json.loads(message.data)
                    if data.get("op") == "advertise":
                        topics.update({c["topic"]: c["id"] for c in data["channels"]})
                        if "/scan" in topics and not binary:
                            await ws.send_json({"op": "subscribe", "subscriptions": [
                                {"id": 1, "channelId": topics["/scan"]}]})
                elif message.type == aiohttp.WSMsgType.BINARY:
                    binary += 1
                    if binary >= 3:
                        break
    await run
    assert {"/tf", "/scan", "/belief", "/particles", "/events"} <= set(topics)
    assert binary >= 3


def test_people_are_recorded_as_the_truth_and_as_the_tracker_sees_them(recorded) -> None:
    decode = decoder()
    _, messages = recorded
    kinds = collections.Counter(
        entity.id.split("/")[0]
        for schema, _, message in messages["/people"]
        for entity in decode(schema, message.data).entities
    )
    assert kinds["truth"] > 0 and kinds["tracked"] > 0, kinds

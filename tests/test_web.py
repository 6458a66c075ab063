"""The status/control endpoint (web/): every route with aiohttp's test client.

The run is a real Blackboard with the smoke scenario's InnerModel, filled by hand with what
the actors would write; no simulator. Control is checked down to the events it posts.
"""

from __future__ import annotations

import asyncio
import contextlib
import io
import json
import math
import socket
import time
from collections.abc import AsyncIterator
from typing import Any

import numpy as np
import pytest
from aiohttp import WSCloseCode, WSMsgType, web
from aiohttp.test_utils import TestClient, TestServer

from robocog.app import run_info
from actors.controller import ControllerActor
from actors.runtime import Runtime, SimClock
from blackboard import Blackboard
from robocog.geometry import pose2_to_matrix
from robocog.innermodel import RobotFrames, build_innermodel, load_robot_frames
from robocog.messages import PoseEstimate, Scan, Twist, frozen_array
from robocog.scenario import Scenario, bundled_scenarios_dir, load_scenario, resolve_asset
from web.schemas import MAX_BODY_BYTES
from web.port import Bridge, WebPort
from web.server import STATE, ServeError, create_app, is_loopback_host, serve

TOKEN = "test-token-0123456789abcdef"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
SMOKE = bundled_scenarios_dir() / "smoke.toml"
BELIEF = np.array([2.0, 1.5, math.pi / 2])


@pytest.fixture(scope="module")
def smoke() -> tuple[Scenario, RobotFrames]:
    scenario = load_scenario(SMOKE)
    return scenario, load_robot_frames(resolve_asset(SMOKE, scenario.robot.urdf))


def populate(bb: Blackboard) -> None:
    """Write what the actors of a running smoke scenario would have written by t = 12.5 s."""
    bb.set_time(12.5)
    localizer = bb.client("localizer", writes=("belief/*", "tf/base_link"))
    localizer.update({
        "belief/pose": PoseEstimate(
            12.5, frozen_array(BELIEF), frozen_array(np.diag([0.04, 0.01, 0.0025]))
        ),
        "tf/base_link": frozen_array(pose2_to_matrix(BELIEF)),
    })
    angles = np.linspace(-0.75 * math.pi, 0.75 * math.pi, 541)
    ranges = np.full(541, 2.0)
    ranges[::10] = np.inf
    sim = bb.client("sim", writes=("laser/scan", "truth/*"))
    sim.update({
        "laser/scan": Scan(12.5, frozen_array(ranges), frozen_array(angles)),
        "truth/pose": frozen_array([2.05, 1.5, math.pi / 2 + 0.01]),
        "truth/people": frozen_array([[4.8, 2.0]]),
    })
    bb.client("task", writes=("task/status", "task/outcomes")).update({
        "task/status": {"index": 0, "count": 1, "kind": "drive", "state": "running",
                        "progress": "cmd 3/8"},
        "task/outcomes": [],
    })
    bb.client("controller", writes=("cmd/base", "controller/state")).update(
        {"cmd/base": Twist(0.4, 0.0, 0.1), "controller/state": "teleop"}
    )
    bb.client("runtime").set("stats/actors", {
        "controller": {"ticks": 250, "rate_hz": 20.0, "target_hz": 20.0, "step_ms_p50": 0.01,
                       "step_ms_p99": 0.03, "step_ms_max": 0.05, "overruns": 0, "restarts": 0,
                       "last_error": None},
    })
    bb.client("evaluator", writes=("eval/summary",)).set(
        "eval/summary", {"distance_m": 3.2, "collisions": 0, "min_clearance_m": 0.4}
    )
    sim.post("collision", {"with": "box_0"})


class RunHandle:
    """A run as the web server meets it: the blackboard, and the capability (a WebPort)
    with its bridge. ``sync``: the bridge publishes on every read and posts on every
    submit (the server shares the test's loop); else ``pumping()`` runs it as the
    ``web`` actor would."""

    def __init__(self, scenario: Scenario, bb: Blackboard, evaluation: bool) -> None:
        self.scenario, self.blackboard = scenario, bb
        self.port = WebPort(run_info(scenario, SMOKE, SMOKE.parent / "data", evaluation))
        self.bridge = Bridge(self.port, bb, bb.client("web"))
        self.port.sync = self.bridge

    @contextlib.asynccontextmanager
    async def pumping(self, period_s: float = 0.005) -> AsyncIterator[None]:
        self.port.sync = None

        async def pump() -> None:
            while True:
                self.bridge.step()
                await asyncio.sleep(period_s)

        task = asyncio.create_task(pump())
        try:
            yield
        finally:
            task.cancel()
            self.port.sync = self.bridge


def make_handle(
    smoke: tuple[Scenario, RobotFrames], *, evaluation: bool = True, filled: bool = True
) -> RunHandle:
    scenario, frames = smoke
    bb = Blackboard()
    build_innermodel(bb, scenario.knowledge(), frames)
    Runtime(bb, [], SimClock(scenario.sim.physics_hz))
    if filled:
        populate(bb)
    return RunHandle(scenario, bb, evaluation)


@pytest.fixture
def handle(smoke: tuple[Scenario, RobotFrames]) -> RunHandle:
    return make_handle(smoke)


async def start(app: web.Application) -> TestClient:
    client = TestClient(TestServer(app))
    await client.start_server()
    return client


@pytest.fixture
async def client(handle: RunHandle) -> AsyncIterator[TestClient]:
    test_client = await start(create_app(handle.port, token=TOKEN, push_hz=50.0))
    yield test_client
    await test_client.close()


def events_of(handle: RunHandle, kind: str) -> list[Any]:
    return [e for e in handle.blackboard.recent_events(500) if e.type == kind]


async def receive_json(ws: Any, kind: str, timeout: float = 2.0) -> dict[str, Any]:
    """The next message of type ``kind`` on ``ws`` (skipping others)."""
    async with asyncio.timeout(timeout):
        while True:
            message = await ws.receive()
            assert message.type == WSMsgType.TEXT, message
            data = json.loads(message.data)
            if data["type"] == kind:
                return data


# -- reads ---------------------------------------------------------------------------------


async def test_status_reports_time_belief_task_controller_and_actors(client: TestClient) -> None:
    response = await client.get("/api/status")
    assert response.status == 200
    status = await response.json()
    assert status["time"]["sim_s"] == pytest.approx(12.5)
    assert status["belief"]["pose"] == pytest.approx(BELIEF.tolist(), abs=1e-4)
    assert status["belief"]["sigma"] == pytest.approx([0.2, 0.1, 0.05])
    assert status["belief"]["ellipse_2sigma"]["a"] == pytest.approx(0.4)
    assert status["task"]["progress"] == "cmd 3/8"
    assert status["controller"] == {"state": "teleop", "cmd": {"vx": 0.4, "vy": 0.0, "wz": 0.1}}
    assert status["actors"]["controller"]["health"] == "ok"
    assert status["events"][-1]["type"] == "collision"
    assert status["scenario"]["name"] == "smoke"


async def test_status_shows_ground_truth_when_the_run_is_evaluated(client: TestClient) -> None:
    status = await (await client.get("/api/status")).json()
    assert status["truth"]["pose"] == pytest.approx([2.05, 1.5, math.pi / 2 + 0.01], abs=1e-4)
    assert status["truth"]["people"] == [[4.8, 2.0]]
    assert status["truth"]["error_m"] == pytest.approx(0.05, abs=1e-4)
    assert status["eval"]["distance_m"] == 3.2


async def test_status_hides_ground_truth_without_evaluation(smoke: Any) -> None:
    handle = make_handle(smoke, evaluation=False)
    client = await start(create_app(handle.port, token=TOKEN))
    try:
        status = await (await client.get("/api/status")).json()
    finally:
        await client.close()
    assert "truth" not in status and "eval" not in status
    assert "truth" not in json.dumps(status)


async def test_status_tolerates_an_empty_blackboard(smoke: Any) -> None:
    client = await start(create_app(make_handle(smoke, filled=False).port, token=TOKEN))
    try:
        response = await client.get("/api/status")
        status = await response.json()
    finally:
        await client.close()
    assert response.status == 200
    assert status["belief"] is None and status["task"] is None and status["band"] is None
    assert "errors" not in status


async def test_status_survives_a_key_holding_something_unexpected(
    handle: RunHandle, client: TestClient
) -> None:
    handle.blackboard.client("band", writes=("band/*",)).set("band/nodes", "not an array")
    status = await (await client.get("/api/status")).json()
    assert status["band"] is None
    assert "band" in status["errors"]
    assert status["belief"] is not None


async def test_status_shows_future_keys_when_they_appear(
    handle: RunHandle, client: TestClient
) -> None:
    planner = handle.blackboard.client("planner", writes=("path/*", "goal/*"))
    planner.update({"path/points": frozen_array([[1.0, 1.0], [3.0, 2.0]]),
                    "goal/current": frozen_array([3.0, 2.0])})
    status = await (await client.get("/api/status")).json()
    assert status["path"] == [[1.0, 1.0], [3.0, 2.0]]
    assert status["goal"] == {"x": 3.0, "y": 2.0, "source": "planner"}


async def test_the_goal_is_the_planners_once_a_planner_writes_one(
    handle: RunHandle, client: TestClient
) -> None:
    assert (await client.post("/api/goal", json={"x": 3.0, "y": 2.5}, headers=AUTH)).status == 202
    handle.blackboard.client("planner", writes=("goal/*",)).set("goal/current", None)
    status = await (await client.get("/api/status")).json()
    assert status["goal"] is None  # reached or dropped: the web's goal is not shown forever


async def test_innermodel_lists_nodes_with_parents_transforms_attributes_and_versions(
    client: TestClient,
) -> None:
    response = await client.get("/api/innermodel")
    model = await response.json()
    assert response.status == 200
    base = model["nodes"]["base_link"]
    assert base["type"] == "Robot" and base["parent"] == "world"
    assert np.allclose(base["transform"], pose2_to_matrix(BELIEF))
    assert base["version"] > 0
    assert len(model["nodes"]["map"]["attributes"]["segments"]) == 7
    assert model["access"]["writers"]["tf/base_link"] == ["localizer"]


async def test_innermodel_answers_not_modified_to_its_etag(client: TestClient) -> None:
    first = await client.get("/api/innermodel")
    again = await client.get("/api/innermodel", headers={"If-None-Match": first.headers["ETag"]})
    assert again.status == 304


async def test_freespace_is_404_with_a_reason_until_the_graph_exists(client: TestClient) -> None:
    for which in ("base", "arm"):
        response = await client.get(f"/api/freespace/{which}")
        assert response.status == 404
        body = await response.json()
        assert body["error"] == "not_built" and f"freespace_{which}" in body["reason"]


async def test_freespace_serves_graph_nodes_and_edges(
    handle: RunHandle, client: TestClient
) -> None:
    nodes = np.array([[1.0, 1.0], [2.0, 1.0], [2.0, 2.0]])
    handle.blackboard.add_node(
        "freespace_base", "FreeSpace", None, None,
        {"nodes": nodes, "edges": np.array([[0, 1], [1, 2]])}, writer="planner",
    )
    response = await client.get("/api/freespace/base")
    graph = await response.json()
    assert response.status == 200
    assert graph["nodes"] == nodes.tolist() and graph["edges"] == [[0, 1], [1, 2]]
    assert graph["node_count"] == 3 and graph["frame"] == "world"


async def test_scan_is_mapped_into_the_world_through_the_belief(
    handle: RunHandle, client: TestClient
) -> None:
    scan = await (await client.get("/api/scan")).json()
    raw = handle.blackboard.get("laser/scan")
    expected = handle.blackboard.transform("world", "laser_link", raw.points())[:, :2]
    assert scan["frame"] == "world" and scan["count"] == len(expected) == 486
    assert np.allclose(scan["points"], expected, atol=1e-3)


async def test_events_endpoint_filters_by_sequence_and_type(
    handle: RunHandle, client: TestClient
) -> None:
    web_client = handle.blackboard.client("tester")
    first = web_client.post("path_blocked", {"at": [1.0, 2.0]})
    web_client.post("goal_reached", {})
    body = await (await client.get("/api/events", params={"since": first.seq - 1})).json()
    assert [e["type"] for e in body["events"]] == ["path_blocked", "goal_reached"]
    typed = await (await client.get("/api/events", params={"type": "collision"})).json()
    assert [e["data"] for e in typed["events"]] == [{"with": "box_0"}]
    bad = await client.get("/api/events", params={"limit": "lots"})
    assert bad.status == 422


async def test_schema_serves_the_json_schemas_of_every_body(client: TestClient) -> None:
    schema = await (await client.get("/api/schema")).json()
    goal = schema["requests"]["POST /api/goal"]
    assert set(goal["required"]) == {"x", "y"}
    assert goal["additionalProperties"] is False
    assert {"POST /api/stop", "POST /api/resume", "POST /api/arm/target"} <= set(
        schema["requests"])
    assert schema["websocket"]["client"]["properties"]["type"]["const"] == "ping"


async def test_an_unknown_api_path_is_a_json_404(client: TestClient) -> None:
    response = await client.get("/api/nope")
    assert response.status == 404
    assert (await response.json())["error"] == "not_found"


async def test_the_page_and_its_assets_are_served(client: TestClient) -> None:
    page = await client.get("/")
    assert page.status == 200 and "<canvas" in await page.text()
    assert "script-src 'self'" in page.headers["Content-Security-Policy"]
    for asset in ("app.js", "style.css"):
        assert (await client.get(f"/static/{asset}")).status == 200


# -- security ------------------------------------------------------------------------------


async def test_control_without_a_token_is_401(handle: RunHandle, client: TestClient) -> None:
    response = await client.post("/api/goal", json={"x": 3.0, "y": 2.5})
    assert response.status == 401
    assert response.headers["WWW-Authenticate"].startswith("Bearer")
    assert "bearer token" in (await response.json())["reason"]
    assert events_of(handle, "goal") == []


async def test_control_with_a_wrong_token_is_401(client: TestClient) -> None:
    response = await client.post("/api/stop", headers={"Authorization": "Bearer wrong"})
    assert response.status == 401
    assert (await response.json())["reason"].startswith("wrong bearer token")


async def test_reads_from_a_remote_peer_need_the_token(handle: RunHandle) -> None:
    @web.middleware
    async def from_far_away(request: web.Request, handler: Any) -> web.StreamResponse:
        return await handler(request.clone(remote="192.0.2.7"))

    app = create_app(handle.port, token=TOKEN)
    app.middlewares.insert(0, from_far_away)
    client = await start(app)
    try:
        assert (await client.get("/api/status")).status == 401
        assert (await client.get("/api/status", headers=AUTH)).status == 200
        assert (await client.get("/")).status == 200  # the page itself is not data
    finally:
        await client.close()


async def test_reads_addressed_to_a_foreign_host_name_need_the_token(client: TestClient) -> None:
    response = await client.get("/api/status", headers={"Host": "attacker.example:8080"})
    assert response.status == 401


async def test_a_body_over_the_size_limit_is_413(handle: RunHandle, client: TestClient) -> None:
    body = json.dumps({"reason": "x" * (MAX_BODY_BYTES + 10)})
    response = await client.post("/api/stop", data=body, headers=AUTH)
    assert response.status == 413
    assert (await response.json())["error"] == "body_too_large"
    assert events_of(handle, "stop") == []


async def test_control_requests_are_rate_limited(smoke: Any) -> None:
    client = await start(create_app(make_handle(smoke).port, token=TOKEN, control_per_second=2.0))
    try:
        statuses = [(await client.post("/api/stop", headers=AUTH)).status for _ in range(8)]
    finally:
        await client.close()
    assert statuses[:4] == [202] * 4 and statuses[-1] == 429


@pytest.mark.parametrize(
    ("host", "loopback"),
    [("127.0.0.1", True), ("127.8.0.1", True), ("::1", True), ("[::1]", True),
     ("localhost", True), ("0.0.0.0", False), ("::", False), ("192.168.1.4", False),
     ("robot.lan", False)],
)
def test_loopback_hosts_are_recognised(host: str, loopback: bool) -> None:
    assert is_loopback_host(host) is loopback


# -- control -------------------------------------------------------------------------------


async def test_a_goal_is_posted_as_an_event_from_the_web_client(
    handle: RunHandle, client: TestClient
) -> None:
    response = await client.post("/api/goal", json={"x": 3.0, "y": 2.5}, headers=AUTH)
    assert response.status == 202
    reply = await response.json()
    (event,) = events_of(handle, "goal")
    assert dict(event.data) == {"x": 3.0, "y": 2.5} and event.source == "web"
    assert reply["event"]["id"] == event.id
    status = await (await client.get("/api/status")).json()
    assert status["goal"]["x"] == 3.0 and status["goal"]["source"] == "web"


@pytest.mark.parametrize(
    ("body", "words"),
    [
        ({"x": 7.5, "y": 2.0}, "outside the map"),
        ({"x": 3.0, "y": 0.2}, "from a wall"),  # 0.2 m from the south wall: robot is 0.3 m
        ({"x": 3.1, "y": 4.0}, "from a wall"),  # against the table
        ({"x": 3.0, "y": 2.5, "z": 0.0}, "Extra inputs"),
        ({"x": "3.0", "y": 2.5}, "valid number"),
        ({"x": True, "y": 2.5}, "valid number"),
        ({"x": 3.0}, "Field required"),
        ([3.0, 2.5], "object"),
    ],
)
async def test_an_invalid_goal_is_422_with_a_reason(
    handle: RunHandle, client: TestClient, body: Any, words: str
) -> None:
    response = await client.post("/api/goal", json=body, headers=AUTH)
    assert response.status == 422
    reply = await response.json()
    assert reply["error"] == "invalid_body" and words in reply["reason"]
    assert reply["details"]
    assert events_of(handle, "goal") == []


@pytest.mark.parametrize("number", ["NaN", "Infinity", "-Infinity", "1e999"])
async def test_a_non_finite_goal_is_422(client: TestClient, number: str) -> None:
    body = f'{{"x": {number}, "y": 2.0}}'
    response = await client.post("/api/goal", data=body, headers=AUTH)
    assert response.status == 422
    assert "finite" in (await response.json())["reason"]


async def test_malformed_json_is_400(client: TestClient) -> None:
    response = await client.post("/api/goal", data=b'{"x": 1,', headers=AUTH)
    assert response.status == 400
    assert (await response.json())["error"] == "malformed_json"


async def test_stop_and_resume_post_events_with_or_without_a_body(
    handle: RunHandle, client: TestClient
) -> None:
    assert (await client.post("/api/stop", headers=AUTH)).status == 202
    assert (await client.post("/api/resume", json={"reason": "clear"}, headers=AUTH)).status == 202
    assert [dict(e.data) for e in events_of(handle, "stop")] == [{"reason": "web"}]
    assert [dict(e.data) for e in events_of(handle, "resume")] == [{"reason": "clear"}]


async def test_a_posted_stop_halts_the_controller(smoke: Any) -> None:
    handle = make_handle(smoke, filled=False)
    bb = handle.blackboard
    runtime = Runtime(bb, [ControllerActor()], SimClock(240.0))
    client = await start(create_app(handle.port, token=TOKEN))
    try:
        run = asyncio.create_task(runtime.run(3600.0))
        while bb.get("controller/state", None) is None:
            await asyncio.sleep(0)
        assert (await client.post("/api/stop", headers=AUTH)).status == 202
        version = bb.version
        await bb.changed("controller/state", since=version - 1, timeout=2.0)
        while bb.get("controller/state") != "stopped":
            await asyncio.sleep(0)
        runtime.request_stop(True, "test over")
        await run
    finally:
        await client.close()
    assert bb.get("cmd/base") == Twist()


async def test_an_arm_target_is_posted_in_the_base_frame(
    handle: RunHandle, client: TestClient
) -> None:
    target = {"x": 0.6, "y": 0.1, "z": 0.9, "roll": 0.0, "pitch": 1.2, "yaw": -0.3}
    assert (await client.post("/api/arm/target", json=target, headers=AUTH)).status == 202
    (event,) = events_of(handle, "arm_target")
    assert dict(event.data) == {**target, "frame": "base_link"}
    far = await client.post("/api/arm/target", json={**target, "x": 5.0}, headers=AUTH)
    assert far.status == 422
    other_frame = await client.post(
        "/api/arm/target", json={**target, "frame": "world"}, headers=AUTH
    )
    assert other_frame.status == 422


# -- the WebSocket ---------------------------------------------------------------------------


async def test_the_websocket_says_hello_then_pushes_frames(
    handle: RunHandle, client: TestClient
) -> None:
    async with client.ws_connect("/api/ws") as ws:
        hello = await receive_json(ws, "hello")
        assert hello["map"]["bounds"] == [0.0, 0.0, 6.0, 5.0]
        assert hello["status"]["belief"] is not None
        assert hello["world"]["people_radius_m"] == [0.25]
        frame = await receive_json(ws, "frame")
        assert frame["belief"]["pose"] == pytest.approx(BELIEF.tolist(), abs=1e-4)
        assert len(frame["scan"]) == 486
        assert frame["truth"]["people"] == [[4.8, 2.0]]
        handle.blackboard.client("band").post("path_blocked", {"node": 4})
        while not (frame := await receive_json(ws, "frame"))["events"]:
            pass
        assert [e["type"] for e in frame["events"]] == ["path_blocked"]


async def test_the_websocket_answers_a_ping(client: TestClient) -> None:
    async with client.ws_connect("/api/ws") as ws:
        await ws.send_str(json.dumps({"type": "ping", "id": 42}))
        assert (await receive_json(ws, "pong"))["id"] == 42


@pytest.mark.parametrize(
    "message", ["not json", '{"type": "goal", "x": 1}', '{"type": "ping", "id": -1}', b"\x00\x01"]
)
async def test_a_malformed_websocket_message_gets_an_error_and_the_stream_goes_on(
    handle: RunHandle, client: TestClient, message: str | bytes
) -> None:
    async with client.ws_connect("/api/ws") as ws:
        await receive_json(ws, "hello")
        if isinstance(message, bytes):
            await ws.send_bytes(message)
        else:
            await ws.send_str(message)
        error = await receive_json(ws, "error")
        assert error["reason"]
        await receive_json(ws, "frame")
        assert not ws.closed
    assert len(handle.blackboard.recent_events(500)) == 1  # nothing posted: only the collision


async def test_a_websocket_client_sending_garbage_repeatedly_is_closed(client: TestClient) -> None:
    async with client.ws_connect("/api/ws") as ws:
        for _ in range(25):
            await ws.send_str("garbage")
        async with asyncio.timeout(3.0):
            while (message := await ws.receive()).type == WSMsgType.TEXT:
                pass
    assert message.type in (WSMsgType.CLOSE, WSMsgType.CLOSED)
    assert ws.close_code == WSCloseCode.POLICY_VIOLATION


async def test_a_cross_origin_websocket_is_refused(client: TestClient) -> None:
    response = await client.get(
        "/api/ws", headers={"Origin": "http://evil.example", "Connection": "Upgrade",
                            "Upgrade": "websocket", "Sec-WebSocket-Version": "13",
                            "Sec-WebSocket-Key": "dGhlIHNhbXBsZSBub25jZQ=="},
    )
    assert response.status == 403


async def test_a_slow_websocket_client_is_dropped_without_stalling_anyone(
    handle: RunHandle,
) -> None:
    app = create_app(handle.port, token=TOKEN, push_hz=100.0, ws_backlog=4, ws_send_buffer=8192)
    client = await start(app)
    hub = app[STATE].hub
    lags: list[float] = []

    async def ticker() -> None:
        while True:
            started = time.perf_counter()
            await asyncio.sleep(0.01)
            lags.append(time.perf_counter() - started - 0.01)

    ticking = asyncio.create_task(ticker())
    slow = socket.socket()
    slow.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    slow.connect((client.host, client.port))
    slow.sendall(
        f"GET /api/ws HTTP/1.1\r\nHost: {client.host}:{client.port}\r\nUpgrade: websocket\r\n"
        "Connection: Upgrade\r\nSec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\n"
        "Sec-WebSocket-Version: 13\r\n\r\n".encode()
    )  # ... and never read again
    try:
        async with client.ws_connect("/api/ws") as fast:
            async with asyncio.timeout(10.0):
                while hub.dropped < 1:
                    await receive_json(fast, "frame")
            frames_after_drop = [await receive_json(fast, "frame") for _ in range(10)]
    finally:
        ticking.cancel()
        slow.close()
        await client.close()
    assert hub.dropped == 1
    assert len(frames_after_drop) == 10
    assert max(lags) < 0.25


# -- serve() -------------------------------------------------------------------------------


async def test_serve_refuses_a_network_address_without_a_token(handle: RunHandle) -> None:
    with pytest.raises(ServeError, match="without a token"):
        async with serve(handle.port, "0.0.0.0", 0, token=None):
            pass
    assert issubclass(ServeError, ValueError)


async def test_serve_refuses_a_network_address_with_a_short_token(handle: RunHandle) -> None:
    with pytest.raises(ServeError, match="shorter"):
        async with serve(handle.port, "0.0.0.0", 0, token="abc"):
            pass


async def test_serve_generates_prints_and_enforces_a_token(handle: RunHandle) -> None:
    import aiohttp

    stream = io.StringIO()
    async with (
        handle.pumping(),
        serve(handle.port, "127.0.0.1", 0, stream=stream) as server,
        aiohttp.ClientSession() as session,
    ):
        status = await session.get(server.url + "api/status")
        refused = await session.post(server.url + "api/stop")
        accepted = await session.post(
            server.url + "api/stop", headers={"Authorization": f"Bearer {server.token}"}
        )
    (line,) = stream.getvalue().splitlines()
    assert server.token in line and server.url in line
    assert (status.status, refused.status, accepted.status) == (200, 401, 202)


async def test_serve_reports_a_port_in_use_as_a_serve_error(handle: RunHandle) -> None:
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        with pytest.raises(ServeError, match="cannot listen"):
            async with serve(handle.port, "127.0.0.1", port, token=TOKEN, stream=io.StringIO()):
                pass


async def test_reads_are_rate_limited_too(smoke: Any) -> None:
    client = await start(create_app(make_handle(smoke).port, token=TOKEN, reads_per_second=2.0))
    try:
        statuses = [(await client.get("/api/status")).status for _ in range(8)]
    finally:
        await client.close()
    assert statuses[:4] == [200] * 4 and statuses[-1] == 429


async def test_leaving_serve_closes_the_websockets_promptly(handle: RunHandle) -> None:
    import aiohttp

    async def read_until_closed(ws: Any) -> None:
        while (await ws.receive()).type == WSMsgType.TEXT:
            pass

    async with aiohttp.ClientSession() as session:
        async with handle.pumping(), serve(
            handle.port, "127.0.0.1", 0, token=TOKEN, stream=io.StringIO()
        ) as server:
            ws = await session.ws_connect(server.url + "api/ws")
            await receive_json(ws, "hello")
            reader = asyncio.create_task(read_until_closed(ws))
            started = time.perf_counter()
        elapsed = time.perf_counter() - started
        await asyncio.wait_for(reader, 2.0)
    assert ws.close_code == WSCloseCode.GOING_AWAY
    assert elapsed < 1.5


def test_the_page_gets_tables_objects_the_arm_phase_and_a_camera_thumbnail() -> None:
    """BringMe on the page: the map's tables, the object's truth (ghost) and belief, the arm's
    phase and a head-camera thumbnail renewed at most once per sim second."""
    from robocog.messages import CameraImage
    from web.live import LiveView

    path = bundled_scenarios_dir() / "bringme.toml"
    scenario = load_scenario(path)
    frames = load_robot_frames(resolve_asset(path, scenario.robot.urdf))
    bb = Blackboard()
    build_innermodel(bb, scenario.knowledge(), frames)
    Runtime(bb, [], SimClock(240.0))
    bb.set_time(3.2)
    sim = bb.client("sim", writes=("truth/*", "camera/image"))
    pose = np.eye(4)
    pose[:3, 3] = [7.5, 0.53, 0.9]
    sim.update({
        "truth/objects": {"cup": {"pose": frozen_array(pose), "touches_robot": False}},
        "camera/image": CameraImage(3.0, np.zeros((480, 640, 3), np.uint8),
                                    np.ones((480, 640), np.float32), frozen_array(np.eye(3))),
    })
    bb.client("arm", writes=("arm/*",)).set("arm/state", {"ready": True, "phase": "measuring"})
    bb.client("task", writes=("bring/*",)).set("bring/seen", {"world": [7.51, 0.52],
                                                              "confidence": 0.9})

    def view_of(evaluation: bool) -> tuple[LiveView, WebPort]:
        port = WebPort(run_info(scenario, path, path.parent / "data", evaluation))
        port.sync = Bridge(port, bb, bb.client(f"web{int(evaluation)}"))
        return LiveView(port), port

    view, port = view_of(True)
    status = view.status(port.latest())
    tables = {t["name"]: t for t in view.map_json()["tables"]}
    assert tables["kitchen_counter"]["size"] == [3.0, 0.6]
    # the walls are drawn as walls, the tables as tables: no table outline among the walls
    assert len(view.map_json()["segments"]) == len(scenario.map.segments)
    assert status["objects"] == [{"name": "cup", "x": 7.5, "y": 0.53, "in_hand": False}]
    manipulation = status["manipulation"]
    assert manipulation["arm_phase"] == "measuring"
    assert manipulation["seen"]["world"] == [7.51, 0.52]
    thumbnail = status["camera"]["jpeg_base64"]
    assert thumbnail and thumbnail == view.camera()["jpeg_base64"]
    import base64

    import cv2

    small = cv2.imdecode(np.frombuffer(base64.b64decode(thumbnail), np.uint8), cv2.IMREAD_COLOR)
    assert small.shape == (120, 160, 3)
    # a goal on the counter is refused: the page knows the tables as obstacles
    assert view.map_context().clearance_m > 0
    counter = scenario.map.table("kitchen_counter")
    assert counter is not None
    from robocog.geometry import point_segment_distance

    distance = point_segment_distance(np.array([counter.center]), view.map_context().segments)
    assert distance.min() < view.map_context().clearance_m
    hidden, hidden_port = view_of(False)
    assert "objects" not in hidden.status(hidden_port.latest())  # no truth without evaluation

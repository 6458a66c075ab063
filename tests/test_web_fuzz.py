"""Property-based HTTP fuzzing of the endpoint while a control loop runs at real time.

Hypothesis builds raw requests (random methods, paths over every endpoint and beyond,
headers including the dangerous ones, bodies, framing) and sends each on its own socket to
the real server (its own thread, the connection guard), while a runtime with the
controller (and the web bridge after each instant) runs paced to real time on another thread. Each request
must get an answer below 500, or a closed connection, within its deadline; at the end the
controller has kept its rate without overruns and nothing logged a traceback.

The suite runs ``ROBOCOG_FUZZ_EXAMPLES`` requests (default 200); run a long one with e.g.
``ROBOCOG_FUZZ_EXAMPLES=5000 python -m pytest tests/test_web_fuzz.py -s``.
"""

from __future__ import annotations

import asyncio
import contextlib
import io
import json
import logging
import os
import socket
import threading
import time
from collections import Counter
from typing import Any

import pytest
import structlog
import structlog.testing
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from actors.controller import ControllerActor
from actors.runtime import Runtime, SimClock
from blackboard import Blackboard
from robocog.app import run_info
from robocog.innermodel import build_innermodel, load_robot_frames
from robocog.scenario import bundled_scenarios_dir, load_scenario, resolve_asset
from web.guard import Limits
from web.port import Bridge, WebPort
from web.server import serve

TOKEN = "fuzz-token-0123456789abcdef"
SMOKE = bundled_scenarios_dir() / "smoke.toml"
EXAMPLES = int(os.environ.get("ROBOCOG_FUZZ_EXAMPLES", "200"))
LIMITS = Limits(header_timeout_s=0.5, body_timeout_s=0.5, idle_timeout_s=1.0)
ANSWER_WITHIN_S = 5.0  # far above every deadline: a request still open then has hung


class Robot:
    """A controller and the web bridge at real time, with the endpoint, on a thread."""

    def __init__(self) -> None:
        self.ready = threading.Event()
        self.port = 0
        self.stats: dict[str, Any] = {}
        self.logs: list[dict[str, Any]] = []
        self.tracebacks: list[logging.LogRecord] = []
        self.sim_wall: tuple[float, float] = (0.0, 0.0)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=lambda: asyncio.run(self._main()), daemon=True)

    def __enter__(self) -> Robot:
        self._thread.start()
        assert self.ready.wait(60.0), "the endpoint did not come up"
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(30.0)

    async def _main(self) -> None:
        scenario = load_scenario(SMOKE)
        bb = Blackboard()
        build_innermodel(bb, scenario.knowledge(), load_robot_frames(resolve_asset(SMOKE, scenario.robot.urdf)))
        port = WebPort(run_info(scenario, SMOKE, SMOKE.parent, True))
        bridge = Bridge(port, bb, bb.client("web", reads=()))
        runtime = Runtime(bb, [ControllerActor(scenario.knowledge())], SimClock(240.0, speed=1.0),
                          after_instant=[bridge.step])
        async with serve(port, "127.0.0.1", 0, token=TOKEN, stream=io.StringIO(),
                         limits=LIMITS) as server:
            self.port = server.port
            run = asyncio.create_task(runtime.run(3600.0))
            await asyncio.sleep(0.5)
            self.ready.set()
            started_wall, started_sim = time.perf_counter(), runtime.now
            while not self._stop.is_set():
                await asyncio.sleep(0.05)
            self.sim_wall = (runtime.now - started_sim, time.perf_counter() - started_wall)
            runtime.request_stop(True, "fuzz over")
            result = await run
            bridge.close()
        self.stats = result.stats


class Tracebacks(logging.Handler):
    """Python logging records that carry a traceback (aiohttp's, asyncio's)."""

    def __init__(self) -> None:
        super().__init__(logging.DEBUG)
        self.records: list[logging.LogRecord] = []

    def emit(self, record: logging.LogRecord) -> None:
        if record.exc_info or record.levelno >= logging.ERROR:
            self.records.append(record)


@pytest.fixture(scope="module")
def robot() -> Any:
    tracebacks = Tracebacks()
    logging.getLogger().addHandler(tracebacks)
    try:
        with structlog.testing.capture_logs() as logs, Robot() as running:
            running.logs, running.tracebacks = logs, tracebacks.records
            yield running
    finally:
        logging.getLogger().removeHandler(tracebacks)


PATHS = ["/", "/api/status", "/api/innermodel", "/api/freespace/base", "/api/freespace/arm",
         "/api/scan", "/api/events", "/api/schema", "/api/ws", "/api/goal", "/api/stop",
         "/api/resume", "/api/arm/target", "/static/app.js", "/static/style.css",
         "/static/../server.py", "/static/%2e%2e/server.py", "/../../etc/passwd", "/api/",
         "/api/events?limit=0", "/api/events?since=x&type=goal", "/api/ws?token=" + TOKEN,
         "//api/status", "/api/status?" + "a" * 300, "*", "http://evil.example/api/status"]
METHODS = ["GET", "POST", "HEAD", "PUT", "DELETE", "OPTIONS", "PATCH", "TRACE", "CONNECT",
           "BREW", "get", "G\x00T", ""]
HEADER_VALUES = {
    "Authorization": st.sampled_from([f"Bearer {TOKEN}", "Bearer wrong", "Bearer", "Basic Zm9v",
                                      f"bearer  {TOKEN} ", "Bearer " + "x" * 5000]),
    "Content-Type": st.sampled_from(["application/json", "text/plain", "multipart/form-data",
                                     "application/json; charset=utf-16"]),
    "Content-Encoding": st.sampled_from(["gzip", "br", "zstd", "deflate", "identity", "x-bogus",
                                         "gzip, br"]),
    "Transfer-Encoding": st.sampled_from(["chunked", "gzip, chunked", "identity", "bogus"]),
    "Host": st.sampled_from(["127.0.0.1", "localhost:1", "attacker.example", "", "[::1]:80"]),
    "Origin": st.sampled_from(["http://evil.example", "null", "http://127.0.0.1"]),
    "Upgrade": st.sampled_from(["websocket", "h2c", "WebSocket"]),
    "Connection": st.sampled_from(["Upgrade", "close", "keep-alive", "Upgrade, close"]),
    "Expect": st.sampled_from(["100-continue", "bogus"]),
    "Sec-WebSocket-Key": st.sampled_from(["dGhlIHNhbXBsZSBub25jZQ==", "short", ""]),
    "Sec-WebSocket-Version": st.sampled_from(["13", "8", "x"]),
    "If-None-Match": st.sampled_from(['"v1"', "*", ""]),
}
printable = st.text(st.characters(min_codepoint=32, max_codepoint=126), max_size=40)
header_names = st.sampled_from(list(HEADER_VALUES)) | st.from_regex(r"\A[A-Za-z-]{1,20}\Z")
JSON_BODIES = st.one_of(
    st.fixed_dictionaries({"x": st.floats(allow_nan=True), "y": st.floats(allow_infinity=True)}),
    st.dictionaries(printable, st.one_of(st.none(), st.booleans(), st.integers(), printable),
                    max_size=5),
    st.lists(st.integers(), max_size=5),
).map(lambda value: json.dumps(value).encode())


@st.composite
def requests(draw: st.DrawFn) -> bytes:
    method = draw(st.sampled_from(["GET"] * 8 + ["POST"] * 8 + METHODS + ["?"]))
    if method == "?":
        method = draw(st.from_regex(r"\A[A-Z]{1,8}\Z"))
    path = draw(st.sampled_from(PATHS) | st.sampled_from(PATHS).map(lambda p: p + "/x")
                | printable.map(lambda text: "/" + text.replace(" ", "%20")))
    version = draw(st.sampled_from(["HTTP/1.1"] * 6 + ["HTTP/1.0", "HTTP/2.0", "HTTX"]))
    headers = [("Host", "127.0.0.1")] if draw(st.integers(0, 9)) else []
    taken = {name.lower() for name, _ in headers}
    for name in draw(st.lists(header_names, max_size=6, unique_by=str.lower)):
        if name.lower() in taken and draw(st.integers(0, 9)):
            continue  # a duplicate now and then, not most of the time
        value = draw(HEADER_VALUES[name]) if name in HEADER_VALUES else draw(printable)
        headers.append((name, value))
    body = draw(st.one_of(st.just(b""), JSON_BODIES, st.binary(max_size=300),
                          st.just(b"x" * 5000)))
    framing = draw(st.sampled_from(["length", "length", "chunked", "wrong_length", "none"]))
    if framing == "length" and body:
        headers.append(("Content-Length", str(len(body))))
    elif framing == "wrong_length":
        headers.append(("Content-Length", draw(st.sampled_from(
            [str(len(body) + 1), "-1", "abc", "99999999999999999999", str(max(0, len(body) - 1))]))))
    elif framing == "chunked":
        headers.append(("Transfer-Encoding", "chunked"))
        body = b"".join(b"%x\r\n%s\r\n" % (len(part), part)
                        for part in (body[i : i + 7] for i in range(0, len(body), 7)) if part)
        body += draw(st.sampled_from([b"0\r\n\r\n", b"zz\r\n", b"0\r\n"]))
    head = f"{method} {path} {version}\r\n" + "".join(f"{k}: {v}\r\n" for k, v in headers)
    return head.encode("utf-8", "replace") + b"\r\n" + body


def answer(port: int, raw: bytes) -> tuple[int | None, bool]:
    """(the first response's status or None, whether it came or the connection closed in
    time)."""
    deadline = time.perf_counter() + ANSWER_WITHIN_S
    with socket.create_connection(("127.0.0.1", port), timeout=ANSWER_WITHIN_S) as sock:
        with contextlib.suppress(OSError):
            sock.sendall(raw)
        received = b""
        while time.perf_counter() < deadline:
            sock.settimeout(max(0.01, deadline - time.perf_counter()))
            try:
                chunk = sock.recv(65536)
            except TimeoutError:
                break
            except OSError:
                return _status(received), True
            if not chunk:
                return _status(received), True
            received += chunk
            if b"\r\n\r\n" in received:
                return _status(received), True
        return _status(received), False


def _status(received: bytes) -> int | None:
    line = received.split(b"\r\n", 1)[0].split()
    return int(line[1]) if len(line) >= 2 and line[1].isdigit() else None


STATUSES: Counter[int | None] = Counter()


@settings(max_examples=EXAMPLES, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                 HealthCheck.function_scoped_fixture])
@given(raw=requests())
def test_no_request_gets_a_5xx_or_hangs(robot: Robot, raw: bytes) -> None:
    status, in_time = answer(robot.port, raw)
    STATUSES[status] += 1
    assert in_time, f"no answer and no close within {ANSWER_WITHIN_S} s: {raw[:200]!r}"
    assert status is None or status < 500, raw[:300]


def test_the_control_loop_kept_its_rate_and_nothing_logged_a_traceback(
    robot: Robot,
) -> None:
    """Runs after the fuzz (same module): stop the robot and read its numbers. Run alone,
    it sends a plain GET to every path first, so it still has requests to judge."""
    if not STATUSES:
        for path in PATHS * 2:
            status, in_time = answer(robot.port, f"GET {path} HTTP/1.1\r\nHost: 127.0.0.1"
                                     "\r\n\r\n".encode())
            assert in_time
            STATUSES[status] += 1
    robot.__exit__(None, None, None)
    sim, wall = robot.sim_wall
    controller = robot.stats["controller"]
    print(f"fuzz: {sum(STATUSES.values())} requests, statuses {dict(STATUSES)}; "
          f"sim/wall {sim / wall:.3f}; controller {controller['ticks']} ticks, "
          f"{controller['overruns']} overruns, {controller['rate_hz']} Hz")
    assert sum(STATUSES.values()) >= min(EXAMPLES, 50)
    assert STATUSES[500] == 0
    assert sim / wall > 0.9
    assert controller["overruns"] <= 0.01 * controller["ticks"]
    with_traceback = [e for e in robot.logs if "exc_info" in e or "exception" in e]
    assert with_traceback == [] and robot.tracebacks == []
    refused = [e for e in robot.logs if e["event"] == "web_refused"]
    print(f"fuzz: {len(refused)} refusal log lines for {STATUSES.total()} requests")

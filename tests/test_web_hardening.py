"""The endpoint against clients that misbehave: what an attacker on the same machine tries.

Every test here talks to the real server (``web.server.serve``: its own thread, the
connection guard) over raw sockets, because the attacks are below what an HTTP client
library lets one send: headers that never end, bodies in 1-byte chunks, lying encodings,
unmasked WebSocket frames. Deadlines are shortened (``Limits``) so the suite stays fast;
the README's defaults are 5 s and 10 s.
"""

from __future__ import annotations

import asyncio
import contextlib
import io
import json
import math
import os
import socket
import subprocess
import sys
import threading
import time
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from actors.runtime import Actor, ActorContext
from blackboard import Blackboard
from robocog.app import RunOptions, run_info, run_scenario
from robocog.innermodel import build_innermodel, load_robot_frames
from robocog.scenario import bundled_scenarios_dir, load_scenario, resolve_asset
from web.guard import Limits, MaskGuard
from web.port import Bridge, PathNamer, WebPort, check_token
from web.server import WebServer, serve

TOKEN = "hardening-token-0123456789"
SMOKE = bundled_scenarios_dir() / "smoke.toml"
FAST = Limits(header_timeout_s=1.0, body_timeout_s=1.0, idle_timeout_s=1.5, max_per_client=40,
              max_connections=200)


@pytest.fixture(scope="module")
def smoke_bb() -> tuple[Any, Blackboard]:
    scenario = load_scenario(SMOKE)
    bb = Blackboard()
    build_innermodel(bb, scenario.knowledge(), load_robot_frames(resolve_asset(SMOKE, scenario.robot.urdf)))
    return scenario, bb


@contextlib.asynccontextmanager
async def running_server(smoke_bb: Any, limits: Limits = FAST) -> AsyncIterator[WebServer]:
    """The server on its thread, fed by a bridge stepped on this loop as the web actor is."""
    scenario, bb = smoke_bb
    port = WebPort(run_info(scenario, SMOKE, SMOKE.parent, True))
    bridge = Bridge(port, bb, bb.client("web"))

    async def pump() -> None:
        while True:
            bridge.step()
            await asyncio.sleep(0.005)

    pumping = asyncio.create_task(pump())
    try:
        async with serve(port, "127.0.0.1", 0, token=TOKEN, stream=io.StringIO(),
                         limits=limits) as server:
            yield server
    finally:
        pumping.cancel()


def connect(server: WebServer, timeout: float = 5.0) -> socket.socket:
    sock = socket.create_connection(("127.0.0.1", server.port), timeout=timeout)
    return sock


def read_all(sock: socket.socket, timeout: float = 5.0) -> bytes:
    """Everything until the server closes (or ``timeout``, then what came so far)."""
    sock.settimeout(timeout)
    chunks = []
    with contextlib.suppress(TimeoutError, ConnectionError):
        while chunk := sock.recv(65536):
            chunks.append(chunk)
    return b"".join(chunks)


def parse(raw: bytes) -> tuple[int, dict[str, str], Any]:
    head, _, body = raw.partition(b"\r\n\r\n")
    lines = head.decode("latin-1").split("\r\n")
    status = int(lines[0].split()[1])
    headers = {k.strip().lower(): v.strip() for k, _, v in (l.partition(":") for l in lines[1:])}
    return status, headers, json.loads(body) if body else None


async def in_thread(function: Any, *args: Any) -> Any:
    return await asyncio.to_thread(function, *args)


# -- deadlines ----------------------------------------------------------------------------


async def test_headers_that_never_end_get_a_408_within_the_deadline(smoke_bb: Any) -> None:
    def slowloris(server: WebServer) -> tuple[float, bytes]:
        with connect(server) as sock:
            started = time.perf_counter()
            sock.sendall(b"GET /api/status HTTP/1.1\r\nHost: 127.0.0.1\r\nX-Slow: ")
            sock.settimeout(0.2)
            received = b""
            for i in range(40):  # one header byte every 0.2 s, for up to 8 s
                try:
                    sock.sendall(b"a")  # a header value that never ends
                    received += sock.recv(4096)
                except TimeoutError:
                    continue
                except OSError:
                    break
                if received:
                    break
            received += read_all(sock, 2.0)
            return time.perf_counter() - started, received

    async with running_server(smoke_bb) as server:
        elapsed, raw = await in_thread(slowloris, server)
    status, headers, body = parse(raw)
    assert status == 408 and body["error"] == "request_timeout"
    assert headers["connection"] == "close"
    assert elapsed < FAST.header_timeout_s + FAST.idle_timeout_s + 1.0


async def test_an_idle_socket_is_closed_after_the_idle_timeout(smoke_bb: Any) -> None:
    def idle(server: WebServer) -> tuple[float, bytes]:
        with connect(server) as sock:
            started = time.perf_counter()
            raw = read_all(sock, 10.0)
            return time.perf_counter() - started, raw

    async with running_server(smoke_bb) as server:
        elapsed, raw = await in_thread(idle, server)
    assert raw == b""
    assert FAST.idle_timeout_s - 0.1 < elapsed < FAST.idle_timeout_s + 1.0


async def test_a_slow_authenticated_body_gets_a_408(smoke_bb: Any) -> None:
    def slow_body(server: WebServer) -> bytes:
        with connect(server) as sock:
            sock.sendall(
                f"POST /api/stop HTTP/1.1\r\nHost: 127.0.0.1\r\nAuthorization: Bearer {TOKEN}\r\n"
                "Content-Type: application/json\r\nContent-Length: 40\r\n\r\n{".encode()
            )
            return read_all(sock, 5.0)

    async with running_server(smoke_bb) as server:
        raw = await in_thread(slow_body, server)
    status, _, body = parse(raw)
    assert status == 408 and "body not received" in body["reason"]


async def test_an_unauthenticated_chunked_body_is_refused_from_its_headers(smoke_bb: Any) -> None:
    """The 401 comes at once and the connection closes; the body is never read."""

    def trickle(server: WebServer) -> tuple[float, bytes]:
        with connect(server) as sock:
            sock.sendall(b"POST /api/stop HTTP/1.1\r\nHost: 127.0.0.1\r\n"
                         b"Transfer-Encoding: chunked\r\n\r\n")
            started = time.perf_counter()
            sock.settimeout(0.05)
            received = b""
            with contextlib.suppress(OSError):
                for _ in range(100):
                    sock.sendall(b"1\r\nx\r\n")
                    with contextlib.suppress(TimeoutError):
                        if not (chunk := sock.recv(4096)):
                            break
                        received += chunk
            return time.perf_counter() - started, received + read_all(sock, 1.0)

    async with running_server(smoke_bb) as server:
        elapsed, raw = await in_thread(trickle, server)
    status, headers, _ = parse(raw)
    assert status == 401 and headers["connection"] == "close"
    assert elapsed < 2.0


# -- clean answers ----------------------------------------------------------------------------


def exchange(server: WebServer, raw: bytes) -> tuple[int, dict[str, str], Any]:
    with connect(server) as sock:
        sock.sendall(raw)
        return parse(read_all(sock, 5.0))


@pytest.mark.parametrize("encoding", ["gzip", "br", "zstd", "deflate"])
async def test_a_compressed_or_lying_body_is_a_json_415(smoke_bb: Any, encoding: str) -> None:
    lie = b"this is not gzip at all"
    request = (f"POST /api/stop HTTP/1.1\r\nHost: 127.0.0.1\r\nAuthorization: Bearer {TOKEN}\r\n"
               f"Content-Encoding: {encoding}\r\nContent-Length: {len(lie)}\r\n\r\n").encode() + lie
    async with running_server(smoke_bb) as server:
        status, _, body = await in_thread(exchange, server, request)
    assert status == 415 and body["error"] == "unsupported_encoding"


@pytest.mark.parametrize(
    ("raw", "status"),
    [
        (b"\x16\x03\x01\x02\x00\x01\x00\x01\xfc\x03\x03garbage\r\n\r\n", 400),  # TLS hello
        (b"GET /api/status HTTP/1.1\r\nHost: 127.0.0.1\r\nX-Big: " + b"a" * 9000 + b"\r\n\r\n",
         431),
        (b"GET /" + b"a" * 9000 + b" HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n", 431),
        ((b"POST /api/stop HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Length: 5\r\n"
          b"Transfer-Encoding: chunked\r\n\r\n"), 400),
        (b"GET /api/status HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Length: -1\r\n\r\n", 400),
    ],
)
async def test_a_malformed_request_is_a_json_4xx_and_closed(
    smoke_bb: Any, raw: bytes, status: int
) -> None:
    async with running_server(smoke_bb) as server:
        got, headers, body = await in_thread(exchange, server, raw)
    assert got == status and headers["content-type"].startswith("application/json")
    assert body["error"] and body["reason"]


async def test_an_unmasked_websocket_frame_closes_the_connection_with_1002(smoke_bb: Any) -> None:
    def unmasked(server: WebServer) -> bytes:
        with connect(server) as sock:
            sock.sendall(
                b"GET /api/ws HTTP/1.1\r\nHost: 127.0.0.1\r\nUpgrade: websocket\r\n"
                b"Connection: Upgrade\r\nSec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\n"
                b"Sec-WebSocket-Version: 13\r\n\r\n"
            )
            sock.settimeout(5.0)
            head = b""
            while b"\r\n\r\n" not in head:
                head += sock.recv(65536)
            assert b" 101 " in head.split(b"\r\n")[0]
            ping = b'{"type": "ping", "id": 1}'
            sock.sendall(bytes([0x81, len(ping)]) + ping)  # FIN + text, MASK bit clear
            return read_all(sock, 5.0)

    async with running_server(smoke_bb) as server:
        rest = await in_thread(unmasked, server)
    assert rest.endswith(b"\x88\x02\x03\xea")  # Close, 1002 protocol error
    assert b'"pong"' not in rest


def test_the_mask_guard_follows_frames_across_reads() -> None:
    guard = MaskGuard()
    masked = bytes([0x81, 0x80 | 126]) + (300).to_bytes(2, "big") + b"mask" + b"p" * 300
    for i in range(0, len(masked), 7):
        assert guard.feed(masked[i : i + 7])
    assert guard.feed(bytes([0x88, 0x80]) + b"mask")  # an empty masked Close
    assert not guard.feed(bytes([0x81, 0x05]) + b"hello")


async def test_idle_sockets_do_not_lock_out_a_good_client(smoke_bb: Any) -> None:
    """Twice the per-client cap of idle sockets: the oldest idle ones make way."""

    async with running_server(smoke_bb) as server:
        idle = [await in_thread(connect, server) for _ in range(2 * FAST.max_per_client)]
        try:
            import aiohttp

            async with aiohttp.ClientSession() as session:
                statuses = []
                for _ in range(20):
                    async with session.get(server.url + "api/status") as response:
                        statuses.append(response.status)
            assert server.guard.evicted >= FAST.max_per_client
        finally:
            for sock in idle:
                sock.close()
    assert statuses == [200] * 20


def test_the_connection_cap_leaves_file_descriptors_for_the_agent(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    import resource

    in_use = len(os.listdir("/proc/self/fd"))
    monkeypatch.setattr(resource, "getrlimit", lambda _: (in_use + 70, 4096))
    assert Limits(fd_reserve=64, max_connections=512).connection_cap() <= 6


# -- what responses show ------------------------------------------------------------------------


def test_file_names_are_given_relative_to_the_data_directory(tmp_path: Path) -> None:
    data = tmp_path / "data"
    names = PathNamer(data, [tmp_path / "scenarios"])
    assert names.text(f"{data}/roadmap-abc.npz") == "roadmap-abc.npz"
    assert names.text(f"{tmp_path}/scenarios/robots/ursus.urdf") == "robots/ursus.urdf"
    assert names.text("cannot save /etc/robocog/x.npz: [Errno 13]") == "cannot save x.npz: [Errno 13]"
    assert names.text("truth/pose and m/s stay") == "truth/pose and m/s stay"
    assert names.scrub({"a": [f"{data}/g.npz"], "b": [1.0, 2.0]}) == {"a": ["g.npz"], "b": [1.0, 2.0]}


async def test_no_response_shows_an_absolute_path(smoke_bb: Any) -> None:
    import aiohttp

    async with running_server(smoke_bb) as server, aiohttp.ClientSession() as session:
        texts = []
        for path in ("api/status", "api/innermodel", "api/events"):
            async with session.get(server.url + path) as response:
                assert response.status == 200
                texts.append(await response.text())
    home = str(Path.home())
    for text in texts:
        assert str(SMOKE.parent) not in text and f'"{home}' not in text
        assert '"/' not in text  # no JSON string starts with an absolute path


# -- tokens ----------------------------------------------------------------------------------


@pytest.mark.parametrize("token", ["", "   ", "\t\n", "two words", "tab\tinside"])
def test_a_blank_or_unmatchable_token_is_refused(token: str) -> None:
    with pytest.raises(ValueError, match="control token"):
        check_token(token)


def test_a_token_is_stripped() -> None:
    assert check_token("  abc123  \n") == "abc123"
    assert check_token(None) is None


def test_the_cli_refuses_a_whitespace_token_in_one_line() -> None:
    result = subprocess.run(
        [sys.executable, "-m", "robocog", "run", str(SMOKE), "--http", "127.0.0.1:8080",
         "--token", "   "],
        capture_output=True, text=True, timeout=60, check=False,
        cwd=Path(__file__).resolve().parent.parent,
    )
    assert result.returncode == 2
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and "blank" in lines[0]


# -- the robot never waits ---------------------------------------------------------------------


class Probe(Actor):
    """Records (wall, sim) at 20 Hz."""

    name, rate_hz, priority = "probe", 20.0, 999

    def __init__(self) -> None:
        self.samples: list[tuple[float, float]] = []

    def step(self, ctx: ActorContext) -> None:
        self.samples.append((time.perf_counter(), ctx.now))


def free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return int(probe.getsockname()[1])


def _attack_tools() -> Any:
    """The attack benchmark's clients (a trickling body, a frame watcher), shared, not copied."""
    import importlib.util

    script = Path(__file__).resolve().parent.parent / "benchmarks" / "bench_http_attacks.py"
    spec = importlib.util.spec_from_file_location("bench_http_attacks", script)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


_TOOLS = _attack_tools()
trickle_forever = _TOOLS.trickle  # a 1-byte-chunked body without a token, reconnecting
watch_frames = _TOOLS.watch  # frames' belief poses, (wall, pose), reconnecting


def test_unauthenticated_trickled_bodies_do_not_slow_a_realtime_run() -> None:
    """Two clients stream 1-byte chunks for 10 s while the smoke room runs at real time:
    sim time keeps >= 90 % of wall time and the WebSocket keeps showing the robot move."""
    port, probe = free_port(), Probe()
    counts = [0, 0]
    poses: list[tuple[float, list[float]]] = []
    window: dict[str, float] = {}

    def attack() -> None:
        deadline = time.perf_counter() + 60.0
        while time.perf_counter() < deadline:  # until the endpoint listens
            with contextlib.suppress(OSError):
                socket.create_connection(("127.0.0.1", port), timeout=0.5).close()
                break
            time.sleep(0.05)
        time.sleep(1.0)
        window["start"] = time.perf_counter()
        until = window["start"] + 10.0
        threads = [
            threading.Thread(target=trickle_forever, args=(port, p, until, counts, i))
            for i, p in enumerate((b"/api/stop", b"/api/goal"))
        ]
        threads.append(threading.Thread(target=watch_frames, args=(port, until, poses)))
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join()
        window["end"] = time.perf_counter()

    attacker = threading.Thread(target=attack)
    attacker.start()
    options = RunOptions(speed=1.0, http=("127.0.0.1", port), token=TOKEN, duration_s=16.0,
                         extra_actors=[probe])
    asyncio.run(run_scenario(SMOKE, options))
    attacker.join()
    inside = [(w, s) for w, s in probe.samples if window["start"] <= w <= window["end"]]
    (wall0, sim0), (wall1, sim1) = inside[0], inside[-1]
    assert wall1 - wall0 > 9.0
    ratio = (sim1 - sim0) / (wall1 - wall0)
    print(f"sim/wall under attack {ratio:.3f}, {counts} connections, load {os.getloadavg()}")
    assert ratio >= 0.9
    assert min(counts) >= 1
    pose = np.array([p for _, p in poses])
    assert len(pose) >= 50  # about 10 Hz for 10 s
    moved = [  # metres driven plus radians turned over each ten frames (about a second)
        float(np.linalg.norm(pose[i + 10, :2] - pose[i, :2]))
        + abs(math.remainder(pose[i + 10, 2] - pose[i, 2], math.tau))
        for i in range(0, len(pose) - 10, 10)
    ]
    assert sum(m > 0.05 for m in moved) >= len(moved) - 1  # moving in (nearly) every second
    assert not math.isnan(sim1)


"""What an attacker on the same machine can do to a run at real time, measured.

    python benchmarks/bench_http_attacks.py [--seconds 10] [--idle 1000]

The agent runs in a child process (``bench_http.py``'s: the smoke room driving back and
forth, ``--speed realtime``, ``--http`` on a free loopback port, the endpoint's default
limits). This process then, one after the other:

0. **Baseline**: sim time / wall time over ``--seconds`` with no client at all (on a
   shared machine the run may not keep real time by itself).
1. **Trickles**: two clients stream unauthenticated 1-byte-chunked bodies (``POST
   /api/stop`` and ``/api/goal``, reconnecting whenever the server closes) for
   ``--seconds``, while a WebSocket client watches the frames. Prints sim time / wall time
   over that window (from ``/api/status``) and how far the robot moved per second in the
   frames.
2. **Slowloris**: a request whose headers never end (one byte every 0.5 s); prints when the
   server dropped it.
3. **Idle sockets**: ``--idle`` connections that send nothing, then 400 ``GET /api/status``
   from a well-behaved client (one connection each, 50 per second); prints the latency
   percentiles and errors.

Targets (issue 16): sim/wall >= 0.95 with the robot moving; the slowloris dropped within
30 s; the good client's p99 <= 50 ms. Exit status 0 when all three are met.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import math
import os
import resource
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent


def free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return int(probe.getsockname()[1])


def get_json(port: int, path: str, timeout: float = 5.0) -> tuple[int, Any, float]:
    """(status, body, seconds) of ``GET path`` on a fresh connection."""
    started = time.perf_counter()
    with socket.create_connection(("127.0.0.1", port), timeout=timeout) as sock:
        sock.sendall(f"GET {path} HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\n\r\n"
                     .encode())
        data = b""
        while chunk := sock.recv(65536):
            data += chunk
    elapsed = time.perf_counter() - started
    head, _, body = data.partition(b"\r\n\r\n")
    return int(head.split()[1]), json.loads(body), elapsed


def trickle(port: int, path: bytes, until: float, counts: list[int], i: int) -> None:
    while time.perf_counter() < until:
        try:
            with socket.create_connection(("127.0.0.1", port), timeout=1.0) as sock:
                sock.sendall(b"POST " + path + b" HTTP/1.1\r\nHost: 127.0.0.1\r\n"
                             b"Transfer-Encoding: chunked\r\n\r\n")
                counts[i] += 1
                while time.perf_counter() < until:
                    sock.sendall(b"1\r\nx\r\n")
                    time.sleep(0.0005)
        except OSError:
            time.sleep(0.01)


def watch(port: int, until: float, poses: list[tuple[float, list[float]]]) -> None:
    """Frames' belief poses, (wall, pose); reconnects after any error until ``until``."""

    async def main() -> None:
        import aiohttp

        async with aiohttp.ClientSession() as session:
            while time.perf_counter() < until:
                try:
                    async with session.ws_connect(f"ws://127.0.0.1:{port}/api/ws",
                                                  max_msg_size=2**24) as ws:
                        while time.perf_counter() < until:
                            message = await ws.receive(timeout=5.0)
                            if message.type != aiohttp.WSMsgType.TEXT:
                                break
                            data = json.loads(message.data)
                            if data["type"] == "frame" and data.get("belief"):
                                poses.append((time.perf_counter(), data["belief"]["pose"]))
                except (aiohttp.ClientError, TimeoutError, OSError):
                    await asyncio.sleep(0.1)

    asyncio.run(main())


def trickles(port: int, seconds: float) -> dict[str, Any]:
    counts = [0, 0]
    poses: list[tuple[float, list[float]]] = []
    _, before, _ = get_json(port, "/api/status")
    wall0 = time.perf_counter()
    until = wall0 + seconds
    threads = [threading.Thread(target=trickle, args=(port, p, until, counts, i))
               for i, p in enumerate((b"/api/stop", b"/api/goal"))]
    threads.append(threading.Thread(target=watch, args=(port, until, poses)))
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    _, after, _ = get_json(port, "/api/status")
    wall = time.perf_counter() - wall0
    sim = after["time"]["sim_s"] - before["time"]["sim_s"]
    moved = []
    for second in range(int(seconds)):
        inside = [p for w, p in poses if wall0 + second <= w < wall0 + second + 1]
        if len(inside) >= 2:  # metres driven plus radians turned in that second
            turn = abs(math.remainder(inside[-1][2] - inside[0][2], math.tau))
            moved.append(math.dist(inside[0][:2], inside[-1][:2]) + turn)
    return {"ratio": sim / wall, "sim": sim, "wall": wall, "connections": counts,
            "frames": len(poses), "moved_per_s": moved}


def slowloris(port: int, limit_s: float = 60.0) -> float | None:
    """Seconds until the server dropped a request whose headers never end (None: never)."""
    with socket.create_connection(("127.0.0.1", port), timeout=limit_s) as sock:
        started = time.perf_counter()
        sock.sendall(b"GET /api/status HTTP/1.1\r\nHost: 127.0.0.1\r\nX-Slow: ")
        sock.settimeout(0.5)
        while time.perf_counter() - started < limit_s:
            try:
                sock.sendall(b"a")
                if sock.recv(4096) is not None:
                    return time.perf_counter() - started
            except TimeoutError:
                continue
            except OSError:
                return time.perf_counter() - started
    return None


def idle_sockets(port: int, count: int, requests: int = 400, rate: float = 50.0) -> dict[str, Any]:
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    resource.setrlimit(resource.RLIMIT_NOFILE, (max(soft, min(hard, count + 256)), hard))
    idle = []
    for _ in range(count):
        with contextlib.suppress(OSError):
            idle.append(socket.create_connection(("127.0.0.1", port), timeout=2.0))
    latencies, errors = [], []
    try:
        for i in range(requests):
            started = time.perf_counter()
            try:
                status, _, elapsed = get_json(port, "/api/status")
                (latencies if status == 200 else errors).append(
                    elapsed * 1000 if status == 200 else f"status {status}")
            except OSError as exc:
                errors.append(f"{type(exc).__name__}: {exc}")
            time.sleep(max(0.0, started + 1.0 / rate - time.perf_counter()))
        closed = 0
        for sock in idle:
            sock.setblocking(False)
            try:
                closed += sock.recv(1) == b""
            except BlockingIOError:
                pass
            except OSError:
                closed += 1
    finally:
        for sock in idle:
            sock.close()
    latencies.sort()

    def pct(q: float) -> float:
        return latencies[min(len(latencies) - 1, math.ceil(q / 100 * len(latencies)) - 1)]

    return {"opened": len(idle), "closed_by_server": closed, "ok": len(latencies),
            "errors": errors[:5], "error_count": len(errors),
            "p50": pct(50), "p90": pct(90), "p99": pct(99), "max": latencies[-1]}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=10.0, help="trickle duration, wall s")
    parser.add_argument("--idle", type=int, default=1000, help="idle sockets to open")
    args = parser.parse_args(argv)
    port = free_port()
    with tempfile.TemporaryDirectory() as tmp:
        flag, report = Path(tmp) / "done", Path(tmp) / "report.json"
        env = {**os.environ, "XDG_DATA_HOME": tmp}
        with open(Path(tmp) / "agent.log", "wb") as agent_log:
            child = subprocess.Popen(
                [sys.executable, str(HERE / "bench_http.py"), "--serve", str(port),
                 "--seconds", "120", "--report", str(report), "--flag", str(flag)],
                stdout=agent_log, stderr=subprocess.STDOUT, env=env,
            )
        try:
            deadline = time.perf_counter() + 60.0
            while True:
                with contextlib.suppress(OSError, ValueError, IndexError):
                    if get_json(port, "/api/status")[0] == 200:
                        break
                if time.perf_counter() > deadline or child.poll() is not None:
                    raise SystemExit("the agent did not come up")
                time.sleep(0.2)
            time.sleep(3.0)
            print(f"bench http-attacks: smoke room at --speed realtime; load {os.getloadavg()}")
            _, before, _ = get_json(port, "/api/status")
            quiet_wall = time.perf_counter()
            time.sleep(args.seconds)
            _, after, _ = get_json(port, "/api/status")
            quiet = (after["time"]["sim_s"] - before["time"]["sim_s"]) / (
                time.perf_counter() - quiet_wall)
            print(f"  no attack (baseline on this machine now): sim/wall {quiet:.3f}")
            t = trickles(port, args.seconds)
            moving = sum(m > 0.05 for m in t["moved_per_s"])
            print(f"  trickles: sim/wall {t['ratio']:.3f} (sim {t['sim']:.2f} s over wall "
                  f"{t['wall']:.2f} s), {t['connections']} connections refused with 401, "
                  f"{t['frames']} frames, robot moved in {moving}/{len(t['moved_per_s'])} "
                  f"seconds ({', '.join(f'{m:.2f}' for m in t['moved_per_s'])} m + rad)")
            drop = slowloris(port)
            print(f"  slowloris: dropped after {drop:.2f} s" if drop is not None
                  else "  slowloris: NOT dropped within 60 s")
            idle = idle_sockets(port, args.idle)
            print(f"  idle sockets: {idle['opened']} opened, {idle['closed_by_server']} closed by "
                  f"the server by the end; good client {idle['ok']} ok, {idle['error_count']} "
                  f"errors {idle['errors']}; /api/status ms p50 {idle['p50']:.2f} p90 "
                  f"{idle['p90']:.2f} p99 {idle['p99']:.2f} max {idle['max']:.2f}")
            _, status, _ = get_json(port, "/api/status")
            controller = status["actors"]["controller"]
            print(f"  controller: {controller['ticks']} ticks, {controller['overruns']} overruns; "
                  f"load {os.getloadavg()}")
        finally:
            flag.touch()
            with contextlib.suppress(subprocess.TimeoutExpired):
                child.wait(timeout=30.0)
            if child.poll() is None:
                child.kill()
    met = (t["ratio"] >= 0.95 and moving >= len(t["moved_per_s"]) - 1 and drop is not None
           and drop <= 30.0 and idle["p99"] <= 50.0 and not idle["error_count"])
    print(f"  verdict {'PASS' if met else 'FAIL'}")
    return 0 if met else 1


if __name__ == "__main__":
    sys.exit(main())

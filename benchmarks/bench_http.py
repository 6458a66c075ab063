"""Load on the status/control endpoint while a scenario runs at real time.

    python benchmarks/bench_http.py [--seconds 60] [--clients 50] [--rate 200] [--warmup 3]

The agent runs in a child process (the smoke room, driving back and forth for the whole
benchmark, ``--speed realtime``, ``--http`` on a free loopback port); this process is the
load: ``--clients`` WebSocket clients reading the 10 Hz push and ``--rate`` ``GET
/api/status`` per second, open loop (a request is sent on schedule whether or not the
previous ones have returned), for ``--seconds``. It prints the status latency
percentiles, the WebSocket frame rates and gaps, the client errors, the run's real-time
factor under load and the agent's CPU use, and the per-actor statistics from the run's
report. The verdict: the controller's overruns stay under 1 % of its ticks, the run keeps
real time, and no client saw an error. Exit status 0 on a pass, 1 on a fail.

It measures and judges on this machine; nothing in the test suite depends on its timing.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import os
import socket
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

TOKEN = "bench-http-token-0123456789abcdef"
CONTROL_ACTOR = "controller"


# -- the agent (child process) --------------------------------------------------------------


def serve_scenario(port: int, seconds: float, report: Path, flag: Path) -> int:
    """Run the smoke room at real time with the endpoint on ``port`` until ``flag`` exists."""
    from robocog.app import RunOptions, run_loaded
    from actors.runtime import Actor, ActorContext
    from robocog.scenario import (
        DriveCommand,
        DriveTask,
        ExpectSpec,
        bundled_scenarios_dir,
        load_scenario,
    )

    class StopOnFlag(Actor):
        name, rate_hz, priority = "bench_stop", 2.0, 99

        def step(self, ctx: ActorContext) -> None:
            if flag.exists():
                ctx.request_stop(True, "benchmark over")

    path = bundled_scenarios_dir() / "smoke.toml"
    scenario = load_scenario(path)
    # back and forth along y = 1 m: 1.5 m east, half a turn, 1.5 m west, half a turn, ...
    leg = [DriveCommand(vx=0.3, duration_s=5.0), DriveCommand(wz=0.8, duration_s=math.pi / 0.8)]
    legs = math.ceil((seconds + 60.0) / (5.0 + math.pi / 0.8))
    scenario = scenario.model_copy(
        update={
            "tasks": [DriveTask(kind="drive", commands=leg * legs)],
            "duration_s": seconds + 120.0,
            "expect": ExpectSpec(max_collisions=1000),
        }
    )
    options = RunOptions(
        speed=1.0, http=("127.0.0.1", port), token=TOKEN, report_path=report,
        extra_actors=[StopOnFlag()],
    )
    asyncio.run(run_loaded(scenario, path, options))
    return 0


# -- the load (this process) ----------------------------------------------------------------


@dataclass
class SocketStats:
    frames: int = 0
    bytes: int = 0
    max_gap_s: float = 0.0
    errors: list[str] = field(default_factory=list)


@dataclass
class Load:
    latencies_ms: list[float] = field(default_factory=list)
    http_errors: list[str] = field(default_factory=list)
    sockets: list[SocketStats] = field(default_factory=list)
    max_in_flight: int = 0


async def websocket_client(session: Any, url: str, stats: SocketStats, until: float) -> None:
    import aiohttp

    try:
        async with session.ws_connect(url, max_msg_size=16 * 2**20) as ws:
            last = None
            while time.perf_counter() < until:
                try:
                    message = await ws.receive(timeout=max(0.05, until - time.perf_counter()))
                except TimeoutError:
                    break
                if message.type != aiohttp.WSMsgType.TEXT:
                    stats.errors.append(f"ws {message.type.name} code={ws.close_code}")
                    return
                now = time.perf_counter()
                if last is not None:
                    stats.max_gap_s = max(stats.max_gap_s, now - last)
                last = now
                stats.frames += 1
                stats.bytes += len(message.data)
                if stats.frames % 50 == 1:  # check the content now and then, cheaply
                    kind = json.loads(message.data)["type"]
                    if kind not in ("hello", "frame"):
                        stats.errors.append(f"unexpected message {kind}")
    except Exception as exc:  # noqa: BLE001 - every failure is a client error to report
        stats.errors.append(f"ws {type(exc).__name__}: {exc}")


async def status_load(session: Any, url: str, rate: float, until: float, load: Load) -> None:
    in_flight = 0
    tasks: set[asyncio.Task[None]] = set()

    async def one() -> None:
        nonlocal in_flight
        in_flight += 1
        load.max_in_flight = max(load.max_in_flight, in_flight)
        started = time.perf_counter()
        try:
            async with session.get(url) as response:
                await response.read()
                if response.status != 200:
                    load.http_errors.append(f"status {response.status}")
                else:
                    load.latencies_ms.append((time.perf_counter() - started) * 1000.0)
        except Exception as exc:  # noqa: BLE001
            load.http_errors.append(f"{type(exc).__name__}: {exc}")
        finally:
            in_flight -= 1

    interval = 1.0 / rate
    next_time = time.perf_counter()
    while next_time < until:
        task = asyncio.create_task(one())
        tasks.add(task)
        task.add_done_callback(tasks.discard)
        next_time += interval
        await asyncio.sleep(max(0.0, next_time - time.perf_counter()))
    if tasks:
        await asyncio.wait(tasks, timeout=10.0)


def cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


async def run_load(base: str, args: argparse.Namespace, agent_pid: int) -> dict[str, Any]:
    import aiohttp

    load = Load(sockets=[SocketStats() for _ in range(args.clients)])
    ws_session = aiohttp.ClientSession(connector=aiohttp.TCPConnector(limit=0))
    http_session = aiohttp.ClientSession(connector=aiohttp.TCPConnector(limit=64))
    try:
        before = await (await http_session.get(base + "api/status")).json()
        cpu_before, wall_before = cpu_seconds(agent_pid), time.perf_counter()
        until = time.perf_counter() + args.seconds
        ws_url = base.replace("http://", "ws://") + "api/ws"
        jobs = [websocket_client(ws_session, ws_url, s, until) for s in load.sockets]
        jobs.append(status_load(http_session, base + "api/status", args.rate, until, load))
        await asyncio.gather(*jobs)
        cpu_after, wall_after = cpu_seconds(agent_pid), time.perf_counter()
        after = await (await http_session.get(base + "api/status")).json()
    finally:
        await ws_session.close()
        await http_session.close()
    wall = wall_after - wall_before
    return {
        "load": load,
        "wall_s": wall,
        "sim_s": after["time"]["sim_s"] - before["time"]["sim_s"],
        "agent_cpu": (cpu_after - cpu_before) / wall,
        "frame_bytes": after["web"]["frame_bytes"],
        "dropped": after["web"]["dropped_subscribers"],
    }


def percentile(values: list[float], q: float) -> float:
    if not values:
        return math.nan
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, max(0, math.ceil(q / 100.0 * len(ordered)) - 1))]


def free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return int(probe.getsockname()[1])


async def wait_until_up(base: str, child: subprocess.Popen[bytes], timeout: float) -> None:
    import aiohttp

    deadline = time.perf_counter() + timeout
    async with aiohttp.ClientSession() as session:
        while time.perf_counter() < deadline:
            if child.poll() is not None:
                raise SystemExit(f"the agent exited early with status {child.returncode}")
            try:
                async with session.get(base + "api/status") as response:
                    if response.status == 200:
                        return
            except aiohttp.ClientError:
                pass
            await asyncio.sleep(0.2)
    raise SystemExit(f"the endpoint did not come up within {timeout:g} s")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=60.0, help="load duration, wall s")
    parser.add_argument("--clients", type=int, default=50, help="WebSocket clients")
    parser.add_argument("--rate", type=float, default=200.0, help="GET /api/status per second")
    parser.add_argument("--warmup", type=float, default=3.0,
                        help="wall seconds to let the run settle before the load starts")
    parser.add_argument("--serve", type=int, default=None, help=argparse.SUPPRESS)
    parser.add_argument("--report", type=Path, default=None, help=argparse.SUPPRESS)
    parser.add_argument("--flag", type=Path, default=None, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.serve is not None:
        return serve_scenario(args.serve, args.seconds, args.report, args.flag)

    port = free_port()
    base = f"http://127.0.0.1:{port}/"
    with tempfile.TemporaryDirectory() as tmp:
        report_path, flag = Path(tmp) / "report.json", Path(tmp) / "done"
        log_path = Path(tmp) / "agent.log"
        # the planner's roadmap goes to a throw-away data directory, not the user's
        env = {**os.environ, "XDG_DATA_HOME": tmp}
        with open(log_path, "wb") as agent_log:
            child = subprocess.Popen(
                [sys.executable, __file__, "--serve", str(port), "--seconds", str(args.seconds),
                 "--report", str(report_path), "--flag", str(flag)],
                stdout=agent_log, stderr=subprocess.STDOUT, env=env,
            )
        try:
            asyncio.run(wait_until_up(base, child, 60.0))
            time.sleep(args.warmup)  # past the start-up, when the paced clock catches up
            print(f"bench http: {args.clients} WebSocket clients + {args.rate:g} GET /api/status "
                  f"per second for {args.seconds:g} s, smoke room at --speed realtime", flush=True)
            result = asyncio.run(run_load(base, args, child.pid))
            flag.touch()
            child.wait(timeout=60.0)
        except BaseException:
            status = child.poll()
            state = "is running" if status is None else f"exited with status {status}"
            tail = log_path.read_text(errors="replace")[-3000:]
            print(f"bench http: the agent {state}; the end of its log:\n{tail}", file=sys.stderr)
            raise
        finally:
            if child.poll() is None:
                child.kill()
        report = json.loads(report_path.read_text())
    return print_result(args, result, report)


def print_result(args: argparse.Namespace, result: dict[str, Any], report: dict[str, Any]) -> int:
    load: Load = result["load"]
    latencies = load.latencies_ms
    print(f"  status: {len(latencies)} ok ({len(latencies) / result['wall_s']:.1f}/s), "
          f"{len(load.http_errors)} errors; latency ms p50 {percentile(latencies, 50):.2f}  "
          f"p90 {percentile(latencies, 90):.2f}  p99 {percentile(latencies, 99):.2f}  "
          f"max {max(latencies, default=math.nan):.2f}; max in flight {load.max_in_flight}")
    frames = [s.frames for s in load.sockets]
    ws_errors = [e for s in load.sockets for e in s.errors]
    mean_frames = sum(frames) / max(1, len(frames))
    max_gap_ms = max((s.max_gap_s for s in load.sockets), default=0.0) * 1000
    print(f"  websocket: {len(frames)} clients, frames per client min {min(frames, default=0)} "
          f"mean {mean_frames:.0f} ({mean_frames / result['wall_s']:.2f} Hz), max gap "
          f"{max_gap_ms:.0f} ms, frame {result['frame_bytes'] / 1024:.1f} KiB, "
          f"{len(ws_errors)} errors, {result['dropped']} dropped by the server")
    rtf = result["sim_s"] / result["wall_s"]
    print(f"  agent: real-time factor under load {rtf:.3f} (sim {result['sim_s']:.1f} s over wall "
          f"{result['wall_s']:.1f} s), CPU {result['agent_cpu'] * 100:.0f} % of one core")
    print(f"  {'actor':12s} {'ticks':>7s} {'rate_hz':>8s} {'target':>7s} {'p50_ms':>8s} "
          f"{'p99_ms':>8s} {'overruns':>9s} {'restarts':>8s}")
    for name, stats in report["actors"].items():
        print(f"  {name:12s} {stats['ticks']:7d} {stats['rate_hz']:8.2f} "
              f"{stats.get('target_hz', float('nan')):7.1f} {stats['step_ms_p50']:8.3f} "
              f"{stats['step_ms_p99']:8.3f} {stats['overruns']:9d} {stats['restarts']:8d}")
    control = report["actors"][CONTROL_ACTOR]
    overrun_share = control["overruns"] / max(1, control["ticks"])
    failures = []
    if overrun_share >= 0.01:
        failures.append(f"controller overruns {overrun_share * 100:.2f} % >= 1 %")
    if abs(rtf - 1.0) > 0.02:
        failures.append(f"real-time factor {rtf:.3f} is more than 2 % off")
    if load.http_errors or ws_errors or result["dropped"]:
        failures.append(f"client errors: {(load.http_errors + ws_errors)[:3]}")
    for example in (load.http_errors + ws_errors)[:5]:
        print(f"    error: {example}")
    verdict = "PASS" if not failures else "FAIL: " + "; ".join(failures)
    print(f"  controller overruns {control['overruns']}/{control['ticks']} "
          f"({overrun_share * 100:.2f} %); verdict {verdict}")
    return 0 if not failures else 1


if __name__ == "__main__":
    sys.exit(main())

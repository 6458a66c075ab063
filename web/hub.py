"""The WebSocket broadcaster: one frame per period, the same bytes for every client.

One broadcaster, not one per client: a task on the server's loop samples the latest
publication at ``push_hz`` (10 Hz), serialises one frame and hands the same bytes to every
WebSocket client. Each client has its own sender task and a bounded backlog; a client that
falls behind (a full backlog) is closed with 1013, so its socket can never make the
broadcaster wait, let alone an actor (the actors are on another thread altogether; see
``web.port``). Its socket's send buffer is bounded too.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import time
from collections import deque
from typing import Any

import structlog
from aiohttp import WSCloseCode, WSMsgType, web

from web.live import LiveView

log = structlog.get_logger("robocog.web")


def dumps(value: Any) -> str:
    return json.dumps(value, separators=(",", ":"), allow_nan=False)


def message(value: Any) -> bytes:
    """A WebSocket text message, encoded once however many clients receive it."""
    return dumps(value).encode()


class Subscriber:
    """One WebSocket client: a bounded backlog of messages and the task that sends them."""

    def __init__(self, ws: web.WebSocketResponse, backlog: int, peer: str) -> None:
        self.ws = ws
        self.peer = peer
        self.backlog = backlog
        self.pending: deque[bytes] = deque()  # UTF-8 JSON, encoded once for everyone
        self.wake = asyncio.Event()
        self.closed = False
        self.close_reason: str | None = None
        self.sent = 0
        self.bad_messages = 0
        self._task = asyncio.create_task(self._send_loop(), name=f"ws-send:{peer}")
        self._closer: asyncio.Task[None] | None = None

    def push(self, text: bytes) -> bool:
        """Queue ``text`` (UTF-8 JSON); a client whose backlog is full is dropped. Never waits."""
        if self.closed:
            return False
        if len(self.pending) >= self.backlog:
            self.drop(WSCloseCode.TRY_AGAIN_LATER, "client too slow: dropped")
            return False
        self.pending.append(text)
        self.wake.set()
        return True

    async def _send_loop(self) -> None:
        try:
            while not self.closed:
                await self.wake.wait()
                self.wake.clear()
                while self.pending and not self.closed:
                    await self.ws.send_frame(self.pending.popleft(), WSMsgType.TEXT)
                    self.sent += 1
        except Exception as exc:  # noqa: BLE001 - mostly the peer went away mid-send
            self.closed = True
            log.debug("ws_send_ended", peer=self.peer, error=f"{type(exc).__name__}: {exc}")

    def drop(self, code: int, reason: str) -> asyncio.Task[None] | None:
        """Close from the server side without waiting on the client: the close runs aside,
        for at most 2 s; returns its task (None if already closed)."""
        if self.closed:
            return None
        self.closed, self.close_reason = True, reason
        self.pending.clear()
        self._task.cancel()
        log.info("ws_dropped", peer=self.peer, reason=reason)
        self._closer = asyncio.create_task(self._close(code, reason))
        return self._closer

    async def _close(self, code: int, reason: str) -> None:
        with contextlib.suppress(Exception, asyncio.TimeoutError):
            async with asyncio.timeout(2.0):
                await self.ws.close(code=code, message=reason.encode()[:120])

    def discard(self) -> None:
        self.closed = True
        self._task.cancel()


class Hub:
    """The broadcaster: samples the run at ``push_hz`` and fans one frame out to everyone."""

    def __init__(self, view: LiveView, push_hz: float, backlog: int) -> None:
        self.view = view
        self.period_s = 1.0 / push_hz
        self.backlog = backlog
        self.subscribers: set[Subscriber] = set()
        self.frames = 0
        self.dropped = 0
        self.frame_bytes = 0

    def add(self, ws: web.WebSocketResponse, peer: str) -> Subscriber:
        subscriber = Subscriber(ws, self.backlog, peer)
        self.subscribers.add(subscriber)
        subscriber.push(message(self.view.hello(self.view.port.latest())))
        return subscriber

    def remove(self, subscriber: Subscriber) -> None:
        self.subscribers.discard(subscriber)
        subscriber.discard()

    async def run(self) -> None:
        port = self.view.port
        last_seq = -1
        stats_version = -1
        loop = asyncio.get_running_loop()
        next_time = loop.time()
        while True:
            published = port.latest() if port.ready else None
            if published is not None:
                self.view.sample_clock(published)
                if last_seq < 0:  # the events before the first frame are in the hello
                    last_seq = published.events[-1].seq if published.events else 0
                new_events = [e for e in published.events if e.seq > last_seq]
                if new_events:
                    last_seq = new_events[-1].seq
                if self.subscribers:
                    self._broadcast(published, new_events, stats_version)
                    stats_version = published.snapshot.key_version("stats/actors")
            next_time += self.period_s
            delay = next_time - loop.time()
            if delay < -self.period_s:  # fell behind (a long step): do not burst
                next_time, delay = loop.time(), 0.0
            await asyncio.sleep(max(0.0, delay))

    def _broadcast(self, published: Any, events: list[Any], stats_version: int) -> None:
        try:
            version = published.snapshot.key_version("stats/actors")
            text = message(self.view.frame(published, events, version != stats_version))
        except Exception as exc:  # noqa: BLE001 - the broadcaster must live on
            log.warning("ws_frame_failed", error=f"{type(exc).__name__}: {exc}")
            return
        self.frames += 1
        self.frame_bytes = len(text)
        for subscriber in list(self.subscribers):
            if not subscriber.push(text):
                self.subscribers.discard(subscriber)
                if subscriber.close_reason is not None:
                    self.dropped += 1

    async def close_all(self) -> None:
        """Say goodbye (1001) to every client, waiting at most a second for all of them."""
        closing = [
            subscriber.drop(WSCloseCode.GOING_AWAY, "server shutting down")
            for subscriber in list(self.subscribers)
        ]
        self.subscribers.clear()
        tasks = [task for task in closing if task is not None]
        if tasks:
            await asyncio.wait(tasks, timeout=1.0)


def pong(ping_id: int) -> bytes:
    return message({"type": "pong", "id": ping_id, "wall": time.time()})

"""Connection-level limits of the endpoint: deadlines, caps, clean refusals, masked frames.

aiohttp parses HTTP well but leaves these to the application: it has no deadline for a
request's headers, lingers up to 10 s reading a body nobody wants, answers parse errors in
plain text with a logged traceback, and accepts unmasked WebSocket frames from a client.
Everything here runs on the server's own thread and loop (see ``web.server``), so the worst
a client can do is use its share of that thread.

- **Deadlines** (:class:`Limits`), enforced by one watchdog task scanning the connections
  every quarter second: a connection that sends nothing for ``idle_timeout_s`` (a new one,
  or one between requests) is closed; a request whose headers do not end within
  ``header_timeout_s`` of its first byte gets a JSON 408 and is closed. The body deadline
  (``body_timeout_s``) is the handler's (``web.server.read_body``).
- **Caps.** At most ``max_per_client`` connections per peer address and
  ``max_connections`` in total, the latter lowered at start so that ``fd_reserve`` file
  descriptors stay free for the agent (its saves, its logs) whatever clients do. A new
  connection over a cap closes the oldest *idle* connection in its way (so idle sockets
  cannot lock a well-behaved client out); if every one is busy it is refused with a JSON
  503. Header lines and fields are capped (``max_line_bytes``, ``max_field_bytes``,
  ``max_headers``): 431.
- **Clean answers.** Parse errors become JSON ``{"error", "reason"}`` with the connection
  closed; aiohttp's and asyncio's error logging becomes one rate-limited line
  (:class:`RefusalLog`), never a traceback.
- **RFC 6455 5.1.** Every frame a client sends must be masked: :class:`MaskGuard` follows
  the frames on the raw byte stream and the connection is closed with 1002 at the first
  unmasked one.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import resource
import time
from collections import Counter
from dataclasses import dataclass
from http import HTTPStatus
from typing import Any

import structlog
from aiohttp import web
from aiohttp.http_exceptions import HttpProcessingError, LineTooLong
from aiohttp.web_protocol import RequestHandler

log = structlog.get_logger("robocog.web")


@dataclass(frozen=True)
class Limits:
    """Deadlines (seconds, wall time), caps and sizes (bytes) of the endpoint."""

    header_timeout_s: float = 5.0
    body_timeout_s: float = 5.0
    idle_timeout_s: float = 10.0
    max_connections: int = 512
    max_per_client: int = 128
    max_line_bytes: int = 4096
    max_field_bytes: int = 4096
    max_headers: int = 64
    fd_reserve: int = 64
    accept_backlog: int = 32  # listen() backlog, and how many asyncio accepts in one go

    def connection_cap(self) -> int:
        """``max_connections``, lowered so that ``fd_reserve`` descriptors stay free even
        while a burst of ``accept_backlog`` new connections waits to be admitted."""
        try:
            soft, _ = resource.getrlimit(resource.RLIMIT_NOFILE)
            in_use = len(os.listdir("/proc/self/fd"))
        except (OSError, ValueError):
            return self.max_connections
        if soft == resource.RLIM_INFINITY:
            return self.max_connections
        spare = soft - in_use - self.fd_reserve - self.accept_backlog
        return max(1, min(self.max_connections, spare))


class RefusalLog:
    """One log line per refusal, at most ``per_second`` of them; the rest are counted and
    the count rides on the next line that is written (``suppressed=N``)."""

    def __init__(self, per_second: float = 5.0, burst: int = 20) -> None:
        self.per_second, self.burst = per_second, float(burst)
        self._tokens, self._last = float(burst), time.monotonic()
        self.suppressed = 0
        self.count = 0

    def __call__(self, event: str, **fields: Any) -> None:
        self.count += 1
        now = time.monotonic()
        self._tokens = min(self.burst, self._tokens + (now - self._last) * self.per_second)
        self._last = now
        if self._tokens < 1.0:
            self.suppressed += 1
            return
        self._tokens -= 1.0
        if self.suppressed:
            fields["suppressed"], self.suppressed = self.suppressed, 0
        log.info(event, **fields)


def one_line(text: object, limit: int = 200) -> str:
    """``text`` on one printable line of at most ``limit`` characters."""
    flat = " ".join(str(text).split())
    flat = "".join(c if c.isprintable() else "?" for c in flat)
    return flat if len(flat) <= limit else flat[: limit - 3] + "..."


def canned(status: int, code: str, reason: str) -> bytes:
    """A whole HTTP/1.1 JSON error response that closes the connection, as bytes."""
    body = json.dumps({"error": code, "reason": reason}, separators=(",", ":")).encode()
    phrase = HTTPStatus(status).phrase
    head = (f"HTTP/1.1 {status} {phrase}\r\nContent-Type: application/json\r\n"
            f"Content-Length: {len(body)}\r\nConnection: close\r\n\r\n")
    return head.encode() + body


# -- WebSocket frames -----------------------------------------------------------------------

CLOSE_PROTOCOL_ERROR = b"\x88\x02\x03\xea"  # a server Close frame, status 1002


class MaskGuard:
    """Follows a client's WebSocket frames on the raw byte stream (RFC 6455 5.2): ``feed``
    returns False at the first frame whose MASK bit is clear."""

    def __init__(self) -> None:
        self._header = bytearray()
        self._remaining = 0  # payload bytes of the current frame still to skip

    def feed(self, data: bytes) -> bool:
        i, n = 0, len(data)
        header = self._header
        while i < n:
            if self._remaining:
                skip = min(self._remaining, n - i)
                self._remaining -= skip
                i += skip
                continue
            header.append(data[i])
            i += 1
            if len(header) < 2:
                continue
            if not header[1] & 0x80:
                return False
            code = header[1] & 0x7F
            size = 2 + (2 if code == 126 else 8 if code == 127 else 0) + 4
            if len(header) < size:
                continue
            if code == 126:
                code = int.from_bytes(header[2:4], "big")
            elif code == 127:
                code = int.from_bytes(header[2:10], "big")
            self._remaining = code
            header.clear()
        return True


# -- connections ----------------------------------------------------------------------------

IDLE, HEADERS, BUSY = "idle", "headers", "busy"


class GuardedHandler(RequestHandler):
    """aiohttp's connection protocol with the guard's phases, deadlines and clean errors."""

    guard: ConnectionGuard

    def __init__(self, manager: web.Server, *, guard: ConnectionGuard, **kwargs: Any) -> None:
        super().__init__(manager, **kwargs)
        self.guard = guard
        self.peer = "?"
        self.phase, self.since, self.opened = IDLE, time.monotonic(), time.monotonic()
        self.mask_guard: MaskGuard | None = None

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        peer = transport.get_extra_info("peername")
        self.peer = str(peer[0]) if isinstance(peer, tuple) and peer else "?"
        refusal = self.guard.admit(self)
        super().connection_made(transport)
        if refusal is not None:
            self.refuse(*refusal)

    def connection_lost(self, exc: BaseException | None) -> None:
        self.guard.release(self)
        super().connection_lost(exc)

    def data_received(self, data: bytes) -> None:
        if self.phase == IDLE and data:
            self.phase, self.since = HEADERS, time.monotonic()
        guarded = self._payload_parser is not None and self.mask_guard is not None and data
        if guarded and not self.mask_guard.feed(data):  # type: ignore[union-attr]
            self._unmasked()
            return
        super().data_received(data)

    def set_parser(self, parser: Any, data_received_cb: Any = None) -> None:
        self.mask_guard = MaskGuard()
        if self._message_tail and not self.mask_guard.feed(self._message_tail):
            self._message_tail = b""
            self._unmasked()
            return
        super().set_parser(parser, data_received_cb)

    def _unmasked(self) -> None:
        self.guard.refusals("web_refused", status=1002, error="unmasked_frame", peer=self.peer,
                            reason="a client WebSocket frame was not masked (RFC 6455 5.1)")
        if self.transport is not None:
            with contextlib.suppress(Exception):
                self.transport.write(CLOSE_PROTOCOL_ERROR)
        self.force_close()

    # phases, from the middleware
    def busy(self) -> None:
        self.phase, self.since = BUSY, time.monotonic()

    def idle(self) -> None:
        self.phase, self.since = IDLE, time.monotonic()

    def refuse(self, status: int, code: str, reason: str) -> None:
        """Answer ``status`` (nothing else was written) and close."""
        self.guard.refusals("web_refused", status=status, error=code, peer=self.peer,
                            reason=reason)
        if self.transport is not None:
            with contextlib.suppress(Exception):
                self.transport.write(canned(status, code, reason))
        self.force_close()

    def handle_error(
        self, request: Any, status: int = 500, exc: BaseException | None = None,
        message: str | None = None,
    ) -> web.StreamResponse:
        """Parse errors and anything aiohttp could not handle: JSON, one line, closed."""
        if isinstance(exc, LineTooLong):
            status, code = 431, "headers_too_large"
        elif isinstance(exc, HttpProcessingError) or status < 500:
            code = "bad_request"
        else:
            code = "internal"
        reason = one_line(message or (exc and getattr(exc, "message", None)) or exc
                          or HTTPStatus(status).phrase)
        self.guard.refusals("web_refused", status=status, error=code, peer=self.peer,
                            reason=reason)
        if request.writer.output_size > 0:
            raise ConnectionError("response already started")
        response = web.json_response({"error": code, "reason": reason}, status=status)
        response.force_close()
        return response

    def log_exception(self, *args: Any, **kwargs: Any) -> None:
        exc = kwargs.get("exc_info")
        self.guard.refusals("web_connection_error", peer=self.peer,
                            error=one_line(f"{args[0] if args else ''} {exc!r}"))

    def log_debug(self, *args: Any, **kwargs: Any) -> None:
        pass


class ConnectionGuard:
    """The registry of open connections: admission under the caps, and the watchdog."""

    def __init__(self, limits: Limits, refusals: RefusalLog | None = None) -> None:
        self.limits = limits
        self.cap = limits.connection_cap()
        self.per_client = min(limits.max_per_client, self.cap)
        self.refusals = refusals or RefusalLog()
        self.connections: dict[GuardedHandler, None] = {}  # oldest first
        self.per_peer: Counter[str] = Counter()
        self.evicted = 0
        self.expired = 0
        self.refused = 0

    def admit(self, handler: GuardedHandler) -> tuple[int, str, str] | None:
        """Register ``handler``; None if it may stay, else the refusal to answer."""
        peer = handler.peer
        if self.per_peer[peer] >= self.per_client and not self._evict(peer):
            self.refused += 1
            return 503, "too_many_connections", (
                f"at most {self.per_client} connections per client, all busy")
        if len(self.connections) >= self.cap and not self._evict(None):
            self.refused += 1
            return 503, "too_many_connections", f"at most {self.cap} connections, all busy"
        self.connections[handler] = None
        self.per_peer[peer] += 1
        return None

    def _evict(self, peer: str | None) -> bool:
        """Close the oldest idle connection (of ``peer``, or of anyone); False if none."""
        for handler in self.connections:
            if handler.phase == IDLE and (peer is None or handler.peer == peer):
                self.evicted += 1
                self.release(handler)
                handler.force_close()
                return True
        return False

    def release(self, handler: GuardedHandler) -> None:
        if self.connections.pop(handler, 0) is None:
            self.per_peer[handler.peer] -= 1
            if self.per_peer[handler.peer] <= 0:
                del self.per_peer[handler.peer]

    def check(self, now: float | None = None) -> None:
        """Close the connections past their deadline."""
        now = time.monotonic() if now is None else now
        limits = self.limits
        for handler in list(self.connections):
            age = now - handler.since
            if handler.phase == IDLE and age > limits.idle_timeout_s:
                self.expired += 1
                self.release(handler)
                handler.force_close()
            elif handler.phase == HEADERS and age > limits.header_timeout_s:
                self.expired += 1
                self.release(handler)
                handler.refuse(408, "request_timeout",
                               f"request headers not complete within {limits.header_timeout_s:g} s")

    async def watch(self, period_s: float = 0.25) -> None:
        while True:
            await asyncio.sleep(period_s)
            try:
                self.check()
            except Exception as exc:  # noqa: BLE001 - the watchdog must live on
                self.refusals("web_watchdog_error", error=one_line(repr(exc)))


class GuardedServer(web.Server):
    """aiohttp's low-level server, making GuardedHandler connections."""

    def __init__(self, *args: Any, guard: ConnectionGuard, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.guard = guard

    def __call__(self) -> GuardedHandler:
        return GuardedHandler(self, guard=self.guard, loop=self._loop, **self._kwargs)


class GuardedRunner(web.AppRunner):
    """An AppRunner whose server is a GuardedServer with the guard's header limits, no
    lingering and no automatic body decompression (``Content-Encoding`` is refused)."""

    def __init__(self, app: web.Application, guard: ConnectionGuard, **kwargs: Any) -> None:
        limits = guard.limits
        super().__init__(
            app, max_line_size=limits.max_line_bytes, max_field_size=limits.max_field_bytes,
            max_headers=limits.max_headers, lingering_time=0.0, auto_decompress=False,
            keepalive_timeout=limits.idle_timeout_s + 5.0, **kwargs,
        )
        self.guard = guard

    async def _make_server(self) -> web.Server:  # aiohttp's own, with GuardedServer
        loop = asyncio.get_running_loop()
        app = self._app
        app._set_loop(loop)
        app.on_startup.freeze()
        await app.startup()
        app.freeze()
        return GuardedServer(app._handle, request_factory=app._make_request, loop=loop,
                             guard=self.guard, **self._kwargs)


def loop_exception_handler(refusals: RefusalLog) -> Any:
    """An asyncio exception handler writing one rate-limited line (``accept()`` out of file
    descriptors, a transport error), never a traceback."""

    def handle(loop: asyncio.AbstractEventLoop, context: dict[str, Any]) -> None:
        exc = context.get("exception")
        refusals("web_loop_error", message=one_line(context.get("message", "")),
                 error=one_line(repr(exc)) if exc is not None else None)

    return handle

"""The status/control endpoint and the live page, served while a scenario runs.

``serve(handle, host, port, token=...)`` is entered by ``robocog.app.run_loaded`` for
``--http``; it runs an aiohttp ``AppRunner`` on the agent's own event loop. That shapes
everything here, because the one rule is that no client may crash or stall the agent:

- **Handlers are short and synchronous in between awaits.** They read the blackboard
  through :class:`web.live.LiveView`, which caches the heavy conversions by key version.
- **One broadcaster, not one per client.** A task started by ``cleanup_ctx`` samples the
  run at ``push_hz`` (10 Hz), serialises one frame and hands the same string to every
  WebSocket client. Each client has its own sender task and a bounded backlog; a client
  that falls behind (a full backlog) is closed with 1013, so its socket can never make the
  broadcaster, let alone an actor, wait. Its socket's send buffer is bounded too.
- **Control is events.** ``POST /api/goal``, ``/api/stop``, ``/api/resume`` and
  ``/api/arm/target`` validate the body with the pydantic models of :mod:`web.schemas`
  and post ``goal``, ``stop``, ``resume`` or ``arm_target`` from the client ``web``,
  which writes no key. The planner, the controller and the arm actor decide what to do.
- **Security.** Control needs ``Authorization: Bearer <token>`` (compared in constant
  time). Reads are open to loopback peers that name a loopback host (so a DNS-rebinding
  page cannot read them), and need the token otherwise; the WebSocket also takes
  ``?token=`` because browsers cannot set its headers, and refuses a cross-origin
  ``Origin``. ``serve`` refuses a non-loopback address without a token. Control and reads
  are rate limited (token buckets), which bounds the share of the agent's loop clients
  can take. Bodies are limited to :data:`web.schemas.MAX_BODY_BYTES`. Every error under
  ``/api/`` is JSON: ``{"error": code, "reason": one line, "details": [...]}``.
"""

from __future__ import annotations

import asyncio
import contextlib
import hmac
import ipaddress
import json
import secrets
import socket
import sys
import time
from collections import deque
from collections.abc import AsyncIterator, Awaitable, Callable
from dataclasses import dataclass
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any, TypeVar

import structlog
from aiohttp import WSCloseCode, WSMsgType, web
from pydantic import BaseModel, ValidationError

from blackboard import Client
from web.live import LiveView, event_json
from web.schemas import (
    MAX_BODY_BYTES,
    ArmTargetRequest,
    GoalRequest,
    PingMessage,
    ResumeRequest,
    StopRequest,
    schemas,
)

if TYPE_CHECKING:  # only the type: the web must not depend on how a run is assembled
    from robocog.app import RunHandle

log = structlog.get_logger("robocog.web")

STATIC_DIR = Path(__file__).resolve().parent / "static"
WEB_CLIENT = "web"
LOOPBACK_NAMES = frozenset({"localhost", "localhost.localdomain", "ip6-localhost"})
MIN_TOKEN_CHARS = 16  # for a token that guards a non-loopback address

PAGE_HEADERS = {
    "Content-Security-Policy": (
        "default-src 'self'; connect-src 'self'; img-src 'self' data:; "
        "style-src 'self'; script-src 'self'; frame-ancestors 'none'"
    ),
    "X-Content-Type-Options": "nosniff",
    "Referrer-Policy": "no-referrer",
    "Cache-Control": "no-cache",
}


class ServeError(ValueError):
    """The endpoint cannot be served as asked (an unsafe address, a port in use); the
    message is one line for the CLI to print."""


class ApiError(Exception):
    """An error answered as JSON: ``{"error": code, "reason": ..., "details": [...]}``."""

    def __init__(
        self, status: int, code: str, reason: str, details: list[Any] | None = None,
        headers: dict[str, str] | None = None,
    ) -> None:
        super().__init__(reason)
        self.status, self.code, self.reason = status, code, reason
        self.details, self.headers = details, headers


def is_loopback_host(host: str) -> bool:
    """Whether ``host`` (a name or an address) is this machine only."""
    host = host.strip().strip("[]").lower()
    if host in LOOPBACK_NAMES or host.endswith(".localhost"):
        return True
    try:
        return ipaddress.ip_address(host.split("%")[0]).is_loopback
    except ValueError:
        return False


def _host_name(host_header: str) -> str:
    """``"127.0.0.1:8080"`` -> ``"127.0.0.1"``, ``"[::1]:80"`` -> ``"::1"``."""
    if host_header.startswith("["):
        return host_header[1 : host_header.find("]")] if "]" in host_header else host_header
    return host_header.rsplit(":", 1)[0] if host_header.count(":") == 1 else host_header


# -- application state ----------------------------------------------------------------------


class RateLimit:
    """A token bucket: ``burst`` requests at once, refilled at ``per_second``."""

    def __init__(self, per_second: float, burst: int) -> None:
        self.per_second, self.burst = per_second, float(burst)
        self._tokens, self._last = float(burst), time.monotonic()

    def allow(self) -> bool:
        now = time.monotonic()
        self._tokens = min(self.burst, self._tokens + (now - self._last) * self.per_second)
        self._last = now
        if self._tokens >= 1.0:
            self._tokens -= 1.0
            return True
        return False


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
        subscriber.push(_message(self.view.hello()))
        return subscriber

    def remove(self, subscriber: Subscriber) -> None:
        self.subscribers.discard(subscriber)
        subscriber.discard()

    async def run(self) -> None:
        bb = self.view.bb
        events = bb.queue(None, maxlen=1000)
        stats_version = -1
        loop = asyncio.get_running_loop()
        next_time = loop.time()
        try:
            while True:
                self.view.sample_clock()
                new_events = events.drain()
                if self.subscribers:
                    try:
                        version = bb.key_version("stats/actors")
                        text = _message(self.view.frame(new_events, version != stats_version))
                        stats_version = version
                    except Exception as exc:  # noqa: BLE001 - the broadcaster must live on
                        log.warning("ws_frame_failed", error=f"{type(exc).__name__}: {exc}")
                    else:
                        self.frames += 1
                        self.frame_bytes = len(text)
                        for subscriber in list(self.subscribers):
                            if not subscriber.push(text):
                                self.subscribers.discard(subscriber)
                                if subscriber.close_reason is not None:
                                    self.dropped += 1
                next_time += self.period_s
                delay = next_time - loop.time()
                if delay < -self.period_s:  # fell behind (a long step): do not burst
                    next_time, delay = loop.time(), 0.0
                await asyncio.sleep(max(0.0, delay))
        finally:
            events.close()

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


@dataclass
class WebState:
    """Everything the handlers share (one per application, under the ``STATE`` key)."""

    handle: RunHandle
    token: str
    view: LiveView
    hub: Hub
    client: Client
    control_limit: RateLimit
    max_subscribers: int
    ws_send_buffer: int | None
    read_limit: RateLimit
    innermodel: tuple[float, int, dict[str, Any]] | None = None


STATE = web.AppKey("robocog.web_state", WebState)


# -- helpers ---------------------------------------------------------------------------


def _dumps(value: Any) -> str:
    return json.dumps(value, separators=(",", ":"), allow_nan=False)


def _message(value: Any) -> bytes:
    """A WebSocket text message, encoded once however many clients receive it."""
    return _dumps(value).encode()


def _json(value: Any, status: int = 200, headers: dict[str, str] | None = None) -> web.Response:
    return web.Response(
        text=_dumps(value), status=status, content_type="application/json", headers=headers
    )


def _bearer(request: web.Request) -> str | None:
    scheme, _, value = request.headers.get("Authorization", "").partition(" ")
    return value.strip() if scheme.lower() == "bearer" and value.strip() else None


def _token_ok(presented: str | None, token: str) -> bool:
    return presented is not None and hmac.compare_digest(presented.encode(), token.encode())


def _open_read(request: web.Request) -> bool:
    """A read without a token: from a loopback peer, addressed to a loopback host name."""
    remote = request.remote or ""
    return is_loopback_host(remote) and is_loopback_host(_host_name(request.host))


def _require_token(request: web.Request, token: str, *, query: bool = False) -> None:
    presented = _bearer(request)
    if presented is None and query:
        presented = request.query.get("token")
    if not _token_ok(presented, token):
        reason = "missing bearer token" if presented is None else "wrong bearer token"
        raise ApiError(
            401, "unauthorized",
            f"{reason}: send 'Authorization: Bearer <token>' (printed at start, or --token)",
            headers={"WWW-Authenticate": 'Bearer realm="robocog"'},
        )


def _validation_error(exc: ValidationError) -> ApiError:
    errors = exc.errors(include_url=False, include_context=False, include_input=False)
    if any(error["type"] == "json_invalid" for error in errors):
        return ApiError(400, "malformed_json", f"body is not valid JSON: {errors[0]['msg']}")
    details: list[Any] = [
        {"loc": [str(part) for part in error["loc"]], "msg": error["msg"], "type": error["type"]}
        for error in errors
    ]
    first = errors[0]
    where = ".".join(str(part) for part in first["loc"]) or "body"
    more = f" (and {len(details) - 1} more)" if len(details) > 1 else ""
    reason = f"{where}: {first['msg'].removeprefix('Value error, ')}{more}"
    return ApiError(422, "invalid_body", reason, details)


Body = TypeVar("Body", bound=BaseModel)


def validate(model: type[Body], body: bytes, context: dict[str, Any] | None = None) -> Body:
    """``body`` (JSON bytes; empty means ``{}``) as ``model``, or an ApiError (400 / 422)."""
    try:
        return model.model_validate_json(body.strip() or b"{}", context=context)
    except ValidationError as exc:
        raise _validation_error(exc) from None


async def _control_body(request: web.Request) -> tuple[WebState, bytes]:
    """Authorise, rate-limit and read a control request's body (401, 429, 413)."""
    state = request.app[STATE]
    _require_token(request, state.token)
    if not state.control_limit.allow():
        raise ApiError(429, "rate_limited", "too many control requests; slow down",
                       headers={"Retry-After": "1"})
    length = request.content_length
    if length is not None and length > MAX_BODY_BYTES:
        raise ApiError(413, "body_too_large",
                       f"body of {length} bytes; the limit is {MAX_BODY_BYTES} bytes")
    body = await request.read()  # aiohttp raises 413 past client_max_size (chunked bodies)
    return state, body


def _posted(event: Any) -> web.Response:
    return _json({"accepted": True, "event": event_json(event)}, status=202)


# -- middleware --------------------------------------------------------------------------


@web.middleware
async def api_middleware(
    request: web.Request, handler: Callable[[web.Request], Awaitable[web.StreamResponse]]
) -> web.StreamResponse:
    """Open reads or token for ``/api/`` GETs; every error under ``/api/`` as JSON."""
    api = request.path.startswith("/api/")
    try:
        if api and request.method in ("GET", "HEAD"):
            state = request.app[STATE]
            if not _open_read(request):
                _require_token(request, state.token, query=request.path == "/api/ws")
            if not state.read_limit.allow():
                raise ApiError(429, "rate_limited", "too many requests; slow down",
                               headers={"Retry-After": "1"})
        return await handler(request)
    except ApiError as exc:
        body: dict[str, Any] = {"error": exc.code, "reason": exc.reason}
        if exc.details is not None:
            body["details"] = exc.details
        return _json(body, exc.status, exc.headers)
    except web.HTTPException as exc:
        if not api or exc.status < 400:
            raise
        code = {404: "not_found", 405: "method_not_allowed", 413: "body_too_large"}.get(
            exc.status, "http_error")
        reason = exc.reason
        if exc.status == 413:
            reason = f"body larger than {MAX_BODY_BYTES} bytes"
        elif exc.status == 404:
            reason = f"no endpoint {request.method} {request.path}"
        return _json({"error": code, "reason": reason}, exc.status)
    except (asyncio.CancelledError, ConnectionError):
        raise
    except Exception as exc:
        log.exception("web_handler_failed", path=request.path)
        if not api:
            raise
        return _json({"error": "internal", "reason": f"{type(exc).__name__}: {exc}"}, 500)


# -- handlers ----------------------------------------------------------------------------


async def index(request: web.Request) -> web.StreamResponse:
    return web.FileResponse(STATIC_DIR / "index.html", headers=PAGE_HEADERS)


async def get_status(request: web.Request) -> web.Response:
    state = request.app[STATE]
    status = {**state.view.status()}  # the view's copy is cached: do not add to it
    status["web"] = {
        "subscribers": len(state.hub.subscribers),
        "frames": state.hub.frames,
        "dropped_subscribers": state.hub.dropped,
        "frame_bytes": state.hub.frame_bytes,
        "push_hz": round(1.0 / state.hub.period_s, 3),
    }
    return _json(status)


def _etag_response(request: web.Request, version: int, build: Callable[[], Any]) -> web.Response:
    etag = f'"v{version}"'
    if request.headers.get("If-None-Match") == etag:
        return web.Response(status=304, headers={"ETag": etag})
    return _json(build(), headers={"ETag": etag, "Cache-Control": "no-cache"})


INNERMODEL_MAX_AGE_S = 0.5  # the whole model is rebuilt at most this often


async def get_innermodel(request: web.Request) -> web.Response:
    """The InnerModel at most ``INNERMODEL_MAX_AGE_S`` old: the belief edge changes at the
    localizer's rate, so a version-keyed cache alone would rebuild it for every request."""
    state = request.app[STATE]
    cached = state.innermodel
    now = time.monotonic()
    if cached is None or now - cached[0] > INNERMODEL_MAX_AGE_S:
        bb = state.handle.blackboard
        model = {**bb.to_dict(), "access": bb.access_map()}
        cached = state.innermodel = (now, int(model["version"]), model)
    return _etag_response(request, cached[1], lambda: cached[2])


async def get_freespace(request: web.Request) -> web.Response:
    which = request.match_info["which"]
    found = request.app[STATE].view.freespace(which)
    if found is None:
        raise ApiError(
            404, "not_built",
            f"FreeSpace graph 'freespace_{which}' is not on the blackboard yet "
            "(the planner adds it when it has built or loaded the graph)",
        )
    version, document = found
    return _etag_response(request, version, lambda: document)


async def get_scan(request: web.Request) -> web.Response:
    scan = request.app[STATE].view.scan()
    if scan is None:
        return _json({"stamp": None, "frame": "world", "origin": None, "count": 0, "points": []})
    return _json(scan)


async def get_events(request: web.Request) -> web.Response:
    bb = request.app[STATE].handle.blackboard
    try:
        limit = int(request.query.get("limit", "100"))
        since = int(request.query.get("since", "0"))
    except ValueError:
        raise ApiError(422, "invalid_query", "limit and since must be integers") from None
    if not 1 <= limit <= 500:
        raise ApiError(422, "invalid_query", f"limit must be in 1..500, got {limit}")
    kind = request.query.get("type")
    events = [
        e for e in bb.recent_events(500) if e.seq > since and (kind is None or e.type == kind)
    ][-limit:]
    return _json({
        "events": [event_json(e) for e in events],
        "last_seq": events[-1].seq if events else since,
    })


async def get_schema(request: web.Request) -> web.Response:
    return _json(schemas())


async def post_goal(request: web.Request) -> web.Response:
    state, body = await _control_body(request)
    goal = validate(GoalRequest, body, {"map": state.view.map_context()})
    event = state.client.post("goal", goal.event_data())
    state.view.last_web_goal = {"x": goal.x, "y": goal.y, "source": "web", "event": event.id}
    log.info("web_goal", x=goal.x, y=goal.y, event_id=event.id)
    return _posted(event)


async def post_stop(request: web.Request) -> web.Response:
    state, body = await _control_body(request)
    stop = validate(StopRequest, body)
    return _posted(state.client.post("stop", {"reason": stop.reason}))


async def post_resume(request: web.Request) -> web.Response:
    state, body = await _control_body(request)
    resume = validate(ResumeRequest, body)
    return _posted(state.client.post("resume", {"reason": resume.reason}))


async def post_arm_target(request: web.Request) -> web.Response:
    state, body = await _control_body(request)
    target = validate(ArmTargetRequest, body)
    return _posted(state.client.post("arm_target", target.model_dump()))


def _origin_ok(request: web.Request) -> bool:
    """No ``Origin`` (not a browser) or one naming this very host (the page itself)."""
    origin = request.headers.get("Origin")
    if origin is None:
        return True
    _, _, rest = origin.partition("://")
    return rest.rstrip("/").lower() == request.host.lower()


async def websocket(request: web.Request) -> web.StreamResponse:
    state = request.app[STATE]
    if not _origin_ok(request):
        raise ApiError(403, "bad_origin", "cross-origin WebSocket refused")
    if len(state.hub.subscribers) >= state.max_subscribers:
        raise ApiError(503, "too_many_clients",
                       f"at most {state.max_subscribers} WebSocket clients")
    ws = web.WebSocketResponse(
        compress=False, max_msg_size=MAX_BODY_BYTES, heartbeat=20.0, timeout=2.0
    )
    await ws.prepare(request)
    _bound_send_buffer(request, state.ws_send_buffer)
    subscriber = state.hub.add(ws, request.remote or "?")
    try:
        async for message in ws:
            if message.type == WSMsgType.TEXT:
                _on_client_message(subscriber, message.data)
            elif message.type == WSMsgType.BINARY:
                _reject(subscriber, "binary messages are not accepted; send JSON text")
            elif message.type == WSMsgType.ERROR:
                break
    finally:
        state.hub.remove(subscriber)
    return ws


def _bound_send_buffer(request: web.Request, size: int | None) -> None:
    """Cap the kernel's send buffer, so a client that stops reading is found out quickly."""
    sock = request.transport.get_extra_info("socket") if request.transport else None
    if size and sock is not None:
        with contextlib.suppress(OSError):
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, size)


MAX_BAD_MESSAGES = 20


def _on_client_message(subscriber: Subscriber, text: str) -> None:
    try:
        ping = PingMessage.model_validate_json(text)
    except ValidationError as exc:
        _reject(subscriber, _validation_error(exc).reason)
        return
    subscriber.push(_message({"type": "pong", "id": ping.id, "wall": time.time()}))


def _reject(subscriber: Subscriber, reason: str) -> None:
    subscriber.bad_messages += 1
    subscriber.push(_message({"type": "error", "reason": reason,
                            "accepted": {"ping": '{"type": "ping", "id": 1}'}}))
    if subscriber.bad_messages > MAX_BAD_MESSAGES:
        subscriber.drop(WSCloseCode.POLICY_VIOLATION, "too many malformed messages")


# -- the application -----------------------------------------------------------------------


def create_app(
    handle: RunHandle,
    *,
    token: str,
    push_hz: float = 10.0,
    ws_backlog: int = 20,
    ws_send_buffer: int | None = 256 * 1024,
    max_subscribers: int = 200,
    control_per_second: float = 10.0,
    reads_per_second: float = 1000.0,
) -> web.Application:
    """The aiohttp application for ``handle`` (``serve`` runs it; tests use it directly).

    push_hz: WebSocket frames per second. ws_backlog: frames a client may fall behind
    before it is dropped. ws_send_buffer: the kernel send buffer of a WebSocket, bytes.
    control_per_second, reads_per_second: the rate limits (a burst of twice as many), the
    bound on how much of the agent's loop the clients can take.
    """
    if not token:
        raise ServeError("a control token is required")
    app = web.Application(middlewares=[api_middleware], client_max_size=MAX_BODY_BYTES)
    view = LiveView(handle)
    app[STATE] = WebState(
        handle=handle,
        token=token,
        view=view,
        hub=Hub(view, push_hz, ws_backlog),
        client=handle.blackboard.client(WEB_CLIENT),
        control_limit=RateLimit(control_per_second, burst=int(2 * control_per_second)),
        max_subscribers=max_subscribers,
        ws_send_buffer=ws_send_buffer,
        read_limit=RateLimit(reads_per_second, burst=int(2 * reads_per_second)),
    )
    app.cleanup_ctx.append(_broadcaster)
    app.on_shutdown.append(_close_sockets)
    app.router.add_get("/", index)
    app.router.add_static("/static/", STATIC_DIR, append_version=False)
    app.router.add_get("/api/status", get_status)
    app.router.add_get("/api/innermodel", get_innermodel)
    app.router.add_get("/api/freespace/{which:base|arm}", get_freespace)
    app.router.add_get("/api/scan", get_scan)
    app.router.add_get("/api/events", get_events)
    app.router.add_get("/api/schema", get_schema)
    app.router.add_get("/api/ws", websocket)
    app.router.add_post("/api/goal", post_goal)
    app.router.add_post("/api/stop", post_stop)
    app.router.add_post("/api/resume", post_resume)
    app.router.add_post("/api/arm/target", post_arm_target)
    app.on_response_prepare.append(_security_headers)
    return app


async def _security_headers(request: web.Request, response: web.StreamResponse) -> None:
    response.headers.setdefault("X-Content-Type-Options", "nosniff")
    if request.path.startswith("/static/"):
        response.headers.setdefault("Cache-Control", "no-cache")


async def _broadcaster(app: web.Application) -> AsyncIterator[None]:
    hub = app[STATE].hub
    task = asyncio.create_task(hub.run(), name="web-broadcaster")
    yield
    task.cancel()
    with contextlib.suppress(asyncio.CancelledError):
        await task


async def _close_sockets(app: web.Application) -> None:
    await app[STATE].hub.close_all()


# -- serving -------------------------------------------------------------------------------


@dataclass(frozen=True)
class WebServer:
    """A running endpoint: where it listens and the token control requests need."""

    url: str
    host: str
    port: int
    token: str
    app: web.Application


def _url(host: str, port: int) -> str:
    shown = f"[{host}]" if ":" in host else host
    return f"http://{shown}:{port}/"


@contextlib.asynccontextmanager
async def serve(
    handle: RunHandle,
    host: str,
    port: int,
    *,
    token: str | None = None,
    push_hz: float = 10.0,
    stream: IO[str] | None = None,
) -> AsyncIterator[WebServer]:
    """Serve the endpoint on ``host:port`` (0: any free port) while the block runs.

    Without ``token`` one is generated and printed, with the URL, as one line on stderr.
    Raises ServeError for a non-loopback ``host`` without a token (or with one shorter
    than 16 characters), and when the address cannot be bound.
    """
    loopback = is_loopback_host(host)
    generated = not token
    if generated and not loopback:
        raise ServeError(
            f"refusing to serve {host}:{port} without a token: anyone on the network could "
            "steer the robot; pass --token or set ROBOCOG_TOKEN (or bind 127.0.0.1)"
        )
    if not loopback and len(token or "") < MIN_TOKEN_CHARS:
        raise ServeError(
            f"refusing to serve {host}:{port} with a token shorter than {MIN_TOKEN_CHARS} "
            "characters"
        )
    token = token or secrets.token_urlsafe(18)
    app = create_app(handle, token=token, push_hz=push_hz)
    runner = web.AppRunner(app, access_log=None, handle_signals=False, shutdown_timeout=1.0)
    await runner.setup()
    try:
        site = web.TCPSite(runner, host, port)
        try:
            await site.start()
        except OSError as exc:
            raise ServeError(f"cannot listen on {host}:{port}: {exc.strerror or exc}") from None
        bound_port = int(runner.addresses[0][1]) if runner.addresses else port
        url = _url(host, bound_port)
        if generated:
            line = (f"robocog web: {url}  control token: {token}  "
                    f"(page with token: {url}#token={token})")
        else:
            line = f"robocog web: {url}  (control token from --token / ROBOCOG_TOKEN)"
        print(line, file=stream or sys.stderr, flush=True)
        log.info("web_serving", url=url, loopback=loopback)
        yield WebServer(url=url, host=host, port=bound_port, token=token, app=app)
    finally:
        await runner.cleanup()

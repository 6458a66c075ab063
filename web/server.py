"""The status/control endpoint and the live page, served while a scenario runs.

``serve(port, host, bind_port, token=...)`` is entered by ``robocog.app.run_loaded`` for
``--http``. The one rule is that no client, with or without the token, may stall or blind
the agent, and that shapes everything here:

- **Its own thread, its own loop.** The server runs aiohttp on a thread of its own
  (:class:`ServerThread`). All it holds of the run is a :class:`web.port.WebPort`: the
  snapshots the ``web`` actor publishes at its step, and a bounded queue of control
  requests that the same actor drains. No handler, parser or slow socket can take time
  from the actors' loop, only from this thread.
- **Token before body.** Control needs ``Authorization: Bearer <token>`` (constant-time
  comparison), checked from the headers before a byte of the body is read; a refused
  request is answered and its connection closed, so an unwanted body is never read.
- **Limits** (``web.guard.Limits``): header and body deadlines (5 s each, answered 408),
  an idle timeout (10 s), caps on connections per client and in total (the total leaves
  file descriptors for the agent), header sizes (431), bodies of at most
  :data:`web.schemas.MAX_BODY_BYTES` (413), no ``Content-Encoding`` (415), rate limits
  on reads and control (429), at most 200 WebSocket clients, each with a bounded
  backlog (``web.hub``).
- **Reads** are open to loopback peers that name a loopback host (so a DNS-rebinding page
  cannot read them), and need the token otherwise; the WebSocket also takes ``?token=``
  because browsers cannot set its headers, and refuses a cross-origin ``Origin``.
  ``serve`` refuses a non-loopback address without a token of 16 characters or more.
- **Clean answers.** Every error is JSON ``{"error": code, "reason": one line,
  "details": [...]}`` with a 4xx status (a 500 would be a bug in this file), logged as one
  rate-limited line, never a traceback. Responses never show absolute file names.
"""

from __future__ import annotations

import asyncio
import contextlib
import secrets
import socket
import sys
import time
from collections.abc import AsyncIterator, Awaitable, Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import structlog
from aiohttp import WSCloseCode, WSMsgType, web
from pydantic import ValidationError

from web.guard import ConnectionGuard, GuardedHandler, Limits, RefusalLog, one_line
from web.hub import Hub, Subscriber, message, pong
from web.live import LiveView, event_json
from web.port import ControlRefused, WebPort, check_token, innermodel_dict
from web.requests import (
    ApiError,
    RateLimit,
    ServeError,
    dumps,
    is_loopback_host,
    json_response,
    open_read,
    read_body,
    require_token,
    validate,
    validation_error,
)
from web.schemas import (
    MAX_BODY_BYTES,
    ArmTargetRequest,
    GoalRequest,
    PingMessage,
    ResumeRequest,
    StopRequest,
    schemas,
)
from web.serving import ServerThread

log = structlog.get_logger("robocog.web")

STATIC_DIR = Path(__file__).resolve().parent / "static"
MIN_TOKEN_CHARS = 16  # for a token that guards a non-loopback address
CONTROL_WAIT_S = 2.0  # how long a control request waits for the run to take it

PAGE_HEADERS = {
    "Content-Security-Policy": (
        "default-src 'self'; connect-src 'self'; img-src 'self' data:; "
        "style-src 'self'; script-src 'self'; frame-ancestors 'none'"
    ),
    "X-Content-Type-Options": "nosniff",
    "Referrer-Policy": "no-referrer",
    "Cache-Control": "no-cache",
}


@dataclass
class WebState:
    """Everything the handlers share (one per application, under the ``STATE`` key)."""

    port: WebPort
    token: str
    view: LiveView
    hub: Hub
    control_limit: RateLimit
    read_limit: RateLimit
    max_subscribers: int
    ws_send_buffer: int | None
    limits: Limits
    refusals: RefusalLog = field(default_factory=RefusalLog)
    innermodel: tuple[float, int, dict[str, Any]] | None = None
    status_text: tuple[tuple[Any, ...], str] | None = None


STATE = web.AppKey("robocog.web_state", WebState)


async def _control(request: web.Request) -> tuple[WebState, bytes]:
    """Authorise (from the headers alone), rate-limit, then read a control body."""
    state = request.app[STATE]
    require_token(request, state.token)
    if not state.control_limit.allow():
        raise ApiError(429, "rate_limited", "too many control requests; slow down",
                       headers={"Retry-After": "1"}, close=True)
    return state, await read_body(request, state.limits)


async def _post(state: WebState, kind: str, data: dict[str, Any]) -> Any:
    """Hand ``kind`` to the run and wait (at most CONTROL_WAIT_S) until it is posted."""
    try:
        future = state.port.submit(kind, data)
    except ControlRefused as exc:
        raise ApiError(409 if exc.over else 503, "run_over" if exc.over else "busy",
                       exc.reason, headers=None if exc.over else {"Retry-After": "1"}) from None
    try:
        return await asyncio.wait_for(asyncio.wrap_future(future), CONTROL_WAIT_S)
    except TimeoutError:
        future.cancel()
        raise ApiError(503, "not_taken",
                       f"the run did not take the request within {CONTROL_WAIT_S:g} s",
                       headers={"Retry-After": "1"}) from None
    except ControlRefused as exc:
        raise ApiError(409, "run_over", exc.reason) from None


def _posted(event: Any) -> web.Response:
    return json_response({"accepted": True, "event": event_json(event)}, status=202)


def _published(state: WebState) -> Any:
    try:
        return state.port.latest()
    except LookupError:
        raise ApiError(503, "starting", "the run has not started yet",
                       headers={"Retry-After": "1"}) from None


# -- middleware --------------------------------------------------------------------------

ERROR_CODES = {400: "bad_request", 403: "forbidden", 404: "not_found",
               405: "method_not_allowed", 413: "body_too_large", 414: "uri_too_long",
               415: "unsupported_media_type", 431: "headers_too_large"}


@web.middleware
async def api_middleware(
    request: web.Request, handler: Callable[[web.Request], Awaitable[web.StreamResponse]]
) -> web.StreamResponse:
    """Phases for the guard; open reads or token for GETs; every error as JSON, one line."""
    protocol = request.protocol
    guarded = isinstance(protocol, GuardedHandler)
    if guarded:
        protocol.busy()
    try:
        response = await _answer(request, handler)
        if request.body_exists and not request.content.is_eof():
            response.force_close()  # a body nobody read: close rather than read it
        return response
    finally:
        if guarded:
            protocol.idle()


async def _answer(
    request: web.Request, handler: Callable[[web.Request], Awaitable[web.StreamResponse]]
) -> web.StreamResponse:
    state = request.app[STATE]
    try:
        if request.path.startswith("/api/") and request.method in ("GET", "HEAD"):
            if not open_read(request):
                require_token(request, state.token, query=request.path == "/api/ws")
            if not state.read_limit.allow():
                raise ApiError(429, "rate_limited", "too many requests; slow down",
                               headers={"Retry-After": "1"})
        return await handler(request)
    except ApiError as exc:
        body: dict[str, Any] = {"error": exc.code, "reason": exc.reason}
        if exc.details is not None:
            body["details"] = exc.details
        response = json_response(body, exc.status, exc.headers)
        status, code, reason = exc.status, exc.code, exc.reason
        if exc.close or exc.status == 401:
            response.force_close()
    except web.HTTPException as exc:
        if exc.status < 400:
            raise
        code = ERROR_CODES.get(exc.status, "http_error")
        reason = exc.reason
        if exc.status == 413:
            reason = f"body larger than {MAX_BODY_BYTES} bytes"
        elif exc.status == 404:
            reason = f"no endpoint {request.method} {one_line(request.path, 80)}"
        elif exc.status == 405:
            reason = f"{request.method} is not allowed on {one_line(request.path, 80)}"
        headers = {k: v for k, v in exc.headers.items() if k.lower() in ("allow",)}
        response = json_response({"error": code, "reason": reason}, exc.status, headers)
        status = exc.status
    except (asyncio.CancelledError, ConnectionError):
        raise
    except Exception as exc:  # a bug here: say so in one line, keep serving
        log.error("web_handler_failed", path=one_line(request.path, 80),
                  error=one_line(f"{type(exc).__name__}: {exc}"))
        log.debug("web_handler_traceback", exc_info=exc)
        response = json_response({"error": "internal", "reason": "internal error (logged)"}, 500)
        response.force_close()
        return response
    state.refusals("web_refused", status=status, error=code, peer=request.remote,
                   method=one_line(request.method, 16), path=one_line(request.path, 80),
                   reason=reason)
    return response


# -- handlers ----------------------------------------------------------------------------


async def index(request: web.Request) -> web.StreamResponse:
    return web.FileResponse(STATIC_DIR / "index.html", headers=PAGE_HEADERS)


async def get_status(request: web.Request) -> web.Response:
    """The status, serialised once per publication and web counters, not per request."""
    state = request.app[STATE]
    status = state.view.status(_published(state))  # cached per publication
    hub = state.hub
    web_block = {
        "subscribers": len(hub.subscribers),
        "frames": hub.frames,
        "dropped_subscribers": hub.dropped,
        "frame_bytes": hub.frame_bytes,
        "push_hz": round(1.0 / hub.period_s, 3),
        "refused": state.refusals.count,
    }
    key = (state.view.status_builds, *web_block.values())
    if state.status_text is None or state.status_text[0] != key:
        state.status_text = (key, dumps({**status, "web": web_block}))
    return web.Response(text=state.status_text[1], content_type="application/json")


def _etag_response(request: web.Request, version: int, build: Callable[[], Any]) -> web.Response:
    etag = f'"v{version}"'
    if request.headers.get("If-None-Match") == etag:
        return web.Response(status=304, headers={"ETag": etag})
    return json_response(build(), headers={"ETag": etag, "Cache-Control": "no-cache"})


INNERMODEL_MAX_AGE_S = 0.5  # the whole model is rebuilt at most this often


async def get_innermodel(request: web.Request) -> web.Response:
    """The InnerModel at most ``INNERMODEL_MAX_AGE_S`` old: the belief edge changes at the
    localizer's rate, so a version-keyed cache alone would rebuild it for every request."""
    state = request.app[STATE]
    cached = state.innermodel
    now = time.monotonic()
    if cached is None or now - cached[0] > INNERMODEL_MAX_AGE_S:
        published = _published(state)
        model = state.port.names.scrub(
            {**innermodel_dict(published), "access": dict(published.access)}
        )
        cached = state.innermodel = (now, int(model["version"]), model)
    return _etag_response(request, cached[1], lambda: cached[2])


async def get_freespace(request: web.Request) -> web.Response:
    which = request.match_info["which"]
    state = request.app[STATE]
    state.view.use(_published(state))
    found = state.view.freespace(which)
    if found is None:
        raise ApiError(
            404, "not_built",
            f"FreeSpace graph 'freespace_{which}' is not on the blackboard yet "
            "(the planner adds it when it has built or loaded the graph)",
        )
    version, document = found
    return _etag_response(request, version, lambda: document)


async def get_scan(request: web.Request) -> web.Response:
    state = request.app[STATE]
    state.view.use(_published(state))
    scan = state.view.scan()
    if scan is None:
        return json_response({"stamp": None, "frame": "world", "origin": None, "count": 0, "points": []})
    return json_response(scan)


async def get_events(request: web.Request) -> web.Response:
    state = request.app[STATE]
    try:
        limit = int(request.query.get("limit", "100"))
        since = int(request.query.get("since", "0"))
    except ValueError:
        raise ApiError(422, "invalid_query", "limit and since must be integers") from None
    if not 1 <= limit <= 500:
        raise ApiError(422, "invalid_query", f"limit must be in 1..500, got {limit}")
    kind = request.query.get("type")
    events = [
        e for e in _published(state).events if e.seq > since and (kind is None or e.type == kind)
    ][-limit:]
    return json_response({
        "events": [state.port.names.scrub(event_json(e)) for e in events],
        "last_seq": events[-1].seq if events else since,
    })


async def get_schema(request: web.Request) -> web.Response:
    return json_response(schemas())


async def post_goal(request: web.Request) -> web.Response:
    state, body = await _control(request)
    state.view.use(_published(state))
    goal = validate(GoalRequest, body, {"map": state.view.map_context()})
    event = await _post(state, "goal", goal.event_data())
    state.view.last_web_goal = {"x": goal.x, "y": goal.y, "source": "web", "event": event.id}
    log.info("web_goal", x=goal.x, y=goal.y, event_id=event.id)
    return _posted(event)


async def post_stop(request: web.Request) -> web.Response:
    state, body = await _control(request)
    stop = validate(StopRequest, body)
    return _posted(await _post(state, "stop", {"reason": stop.reason}))


async def post_resume(request: web.Request) -> web.Response:
    state, body = await _control(request)
    resume = validate(ResumeRequest, body)
    return _posted(await _post(state, "resume", {"reason": resume.reason}))


async def post_arm_target(request: web.Request) -> web.Response:
    state, body = await _control(request)
    target = validate(ArmTargetRequest, body)
    return _posted(await _post(state, "arm_target", target.model_dump()))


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
    _published(state)
    ws = web.WebSocketResponse(
        compress=False, max_msg_size=MAX_BODY_BYTES, heartbeat=20.0, timeout=2.0
    )
    if not ws.can_prepare(request).ok:
        raise ApiError(400, "not_websocket", "GET /api/ws needs a WebSocket upgrade")
    await ws.prepare(request)
    _bound_send_buffer(request, state.ws_send_buffer)
    subscriber = state.hub.add(ws, request.remote or "?")
    try:
        async for received in ws:
            if received.type == WSMsgType.TEXT:
                _on_client_message(subscriber, received.data)
            elif received.type == WSMsgType.BINARY:
                _reject(subscriber, "binary messages are not accepted; send JSON text")
            elif received.type == WSMsgType.ERROR:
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
        _reject(subscriber, validation_error(exc).reason)
        return
    subscriber.push(pong(ping.id))


def _reject(subscriber: Subscriber, reason: str) -> None:
    """Answer a malformed message with an error, while the client's backlog has room (a
    flood of them must not crowd out the frames); past MAX_BAD_MESSAGES close it (1008)."""
    subscriber.bad_messages += 1
    if subscriber.bad_messages > MAX_BAD_MESSAGES:
        subscriber.drop(WSCloseCode.POLICY_VIOLATION, "too many malformed messages")
    elif len(subscriber.pending) < subscriber.backlog // 2:
        subscriber.push(message({"type": "error", "reason": reason,
                                 "accepted": {"ping": '{"type": "ping", "id": 1}'}}))


# -- the application -----------------------------------------------------------------------


def create_app(
    port: WebPort,
    *,
    token: str,
    push_hz: float = 10.0,
    ws_backlog: int = 20,
    ws_send_buffer: int | None = 256 * 1024,
    max_subscribers: int = 200,
    control_per_second: float = 10.0,
    reads_per_second: float = 1000.0,
    limits: Limits | None = None,
) -> web.Application:
    """The aiohttp application for ``port`` (``serve`` runs it; tests use it directly).

    push_hz: WebSocket frames per second. ws_backlog: frames a client may fall behind
    before it is dropped. ws_send_buffer: the kernel send buffer of a WebSocket, bytes.
    control_per_second, reads_per_second: the rate limits (a burst of twice as many).
    """
    try:
        token = check_token(token) or ""
    except ValueError as exc:
        raise ServeError(str(exc)) from None
    if not token:
        raise ServeError("a control token is required")
    app = web.Application(middlewares=[api_middleware], client_max_size=MAX_BODY_BYTES)
    view = LiveView(port)
    app[STATE] = WebState(
        port=port,
        token=token,
        view=view,
        hub=Hub(view, push_hz, ws_backlog),
        control_limit=RateLimit(control_per_second, burst=int(2 * control_per_second)),
        read_limit=RateLimit(reads_per_second, burst=int(2 * reads_per_second)),
        max_subscribers=max_subscribers,
        ws_send_buffer=ws_send_buffer,
        limits=limits or Limits(),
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
    guard: ConnectionGuard


def _url(host: str, port: int) -> str:
    shown = f"[{host}]" if ":" in host else host
    return f"http://{shown}:{port}/"


@contextlib.asynccontextmanager
async def serve(
    port: WebPort,
    host: str,
    bind_port: int,
    *,
    token: str | None = None,
    push_hz: float = 10.0,
    stream: IO[str] | None = None,
    limits: Limits | None = None,
) -> AsyncIterator[WebServer]:
    """Serve the endpoint on ``host:bind_port`` (0: any free port) while the block runs, on
    a thread of its own.

    Without ``token`` one is generated and printed, with the URL, as one line on stderr.
    Raises ServeError for a blank token, a non-loopback ``host`` without a token (or with
    one shorter than 16 characters), and when the address cannot be bound.
    """
    try:
        token = check_token(token)
    except ValueError as exc:
        raise ServeError(str(exc)) from None
    loopback = is_loopback_host(host)
    generated = not token
    if generated and not loopback:
        raise ServeError(
            f"refusing to serve {host}:{bind_port} without a token: anyone on the network "
            "could steer the robot; pass --token or set ROBOCOG_TOKEN (or bind 127.0.0.1)"
        )
    if not loopback and len(token or "") < MIN_TOKEN_CHARS:
        raise ServeError(
            f"refusing to serve {host}:{bind_port} with a token shorter than "
            f"{MIN_TOKEN_CHARS} characters"
        )
    token = token or secrets.token_urlsafe(18)
    limits = limits or Limits()
    app = create_app(port, token=token, push_hz=push_hz, limits=limits)
    thread = ServerThread(app, host, bind_port, limits, app[STATE].refusals)
    try:
        bound = await asyncio.to_thread(thread.start)
    except BaseException:
        await asyncio.to_thread(thread.stop)
        raise
    try:
        url = _url(host, bound)
        if generated:
            line = (f"robocog web: {url}  control token: {token}  "
                    f"(page with token: {url}#token={token})")
        else:
            line = f"robocog web: {url}  (control token from --token / ROBOCOG_TOKEN)"
        print(line, file=stream or sys.stderr, flush=True)
        log.info("web_serving", url=url, loopback=loopback, max_connections=thread.guard.cap)
        yield WebServer(url=url, host=host, port=bound, token=token, app=app, guard=thread.guard)
    finally:
        await asyncio.to_thread(thread.stop)

"""Requests as the endpoint sees them: errors, who may read, bodies, rate limits.

Pure request handling with no state of the server (``web.server`` holds that): the JSON
error type every refusal is raised as, the loopback rule for open reads, the constant-time
token check, the bounded and deadlined body read, pydantic validation with a one-line
reason, and the token bucket.
"""

from __future__ import annotations

import asyncio
import hmac
import ipaddress
import json
import time
from typing import Any, TypeVar

from aiohttp import web
from pydantic import BaseModel, ValidationError

from web.guard import Limits, one_line
from web.schemas import MAX_BODY_BYTES

LOOPBACK_NAMES = frozenset({"localhost", "localhost.localdomain", "ip6-localhost"})


def dumps(value: Any) -> str:
    return json.dumps(value, separators=(",", ":"), allow_nan=False)


class ServeError(ValueError):
    """The endpoint cannot be served as asked (an unsafe address, a port in use, a blank
    token); the message is one line for the CLI to print."""


class ApiError(Exception):
    """An error answered as JSON: ``{"error": code, "reason": ..., "details": [...]}``."""

    def __init__(
        self, status: int, code: str, reason: str, details: list[Any] | None = None,
        headers: dict[str, str] | None = None, close: bool = False,
    ) -> None:
        super().__init__(reason)
        self.status, self.code, self.reason = status, code, reason
        self.details, self.headers, self.close = details, headers, close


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


# -- helpers ---------------------------------------------------------------------------


def json_response(
    value: Any, status: int = 200, headers: dict[str, str] | None = None
) -> web.Response:
    return web.Response(
        text=dumps(value), status=status, content_type="application/json", headers=headers
    )


def _bearer(request: web.Request) -> str | None:
    scheme, _, value = request.headers.get("Authorization", "").partition(" ")
    return value.strip() if scheme.lower() == "bearer" and value.strip() else None


def _token_ok(presented: str | None, token: str) -> bool:
    return presented is not None and hmac.compare_digest(
        presented.encode("utf-8", "replace"), token.encode()
    )


def open_read(request: web.Request) -> bool:
    """A read without a token: from a loopback peer, addressed to a loopback host name."""
    remote = request.remote or ""
    return is_loopback_host(remote) and is_loopback_host(_host_name(request.host))


def require_token(request: web.Request, token: str, *, query: bool = False) -> None:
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


def validation_error(exc: ValidationError) -> ApiError:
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
    return ApiError(422, "invalid_body", one_line(reason), details)


Body = TypeVar("Body", bound=BaseModel)


def validate(model: type[Body], body: bytes, context: dict[str, Any] | None = None) -> Body:
    """``body`` (JSON bytes; empty means ``{}``) as ``model``, or an ApiError (400 / 422)."""
    try:
        return model.model_validate_json(body.strip() or b"{}", context=context)
    except ValidationError as exc:
        raise validation_error(exc) from None


async def read_body(request: web.Request, limits: Limits) -> bytes:
    """The body, at most MAX_BODY_BYTES, within ``limits.body_timeout_s``: else 413 / 408 /
    415 / 400 (each closes the connection, so an unread rest is never read)."""
    encoding = request.headers.get("Content-Encoding", "identity").strip().lower()
    if encoding not in ("", "identity"):
        raise ApiError(415, "unsupported_encoding",
                       f"Content-Encoding {one_line(encoding, 40)!r} is not accepted: send the "
                       f"JSON body as it is (at most {MAX_BODY_BYTES} bytes)", close=True)
    length = request.content_length
    if length is not None and length > MAX_BODY_BYTES:
        raise ApiError(413, "body_too_large",
                       f"body of {length} bytes; the limit is {MAX_BODY_BYTES} bytes", close=True)
    chunks: list[bytes] = []
    size = 0
    try:
        async with asyncio.timeout(limits.body_timeout_s):
            while chunk := await request.content.read(MAX_BODY_BYTES + 1 - size):
                chunks.append(chunk)
                size += len(chunk)
                if size > MAX_BODY_BYTES:
                    raise ApiError(413, "body_too_large",
                                   f"body larger than {MAX_BODY_BYTES} bytes", close=True)
    except TimeoutError:
        raise ApiError(408, "request_timeout",
                       f"body not received within {limits.body_timeout_s:g} s", close=True) from None
    except (ApiError, asyncio.CancelledError):
        raise
    except Exception as exc:  # noqa: BLE001 - a malformed chunked body, a lying length
        raise ApiError(400, "bad_body", f"body cannot be read: {one_line(exc)}", close=True) from None
    return b"".join(chunks)

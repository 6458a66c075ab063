"""The endpoint's own thread and event loop.

Everything a client can make the server do happens on this thread: parsing, deadlines,
handlers, the WebSocket broadcaster. The agent's loop only meets it through
``web.port.WebPort``. Start-up errors (a port in use) come back to ``start()`` as the
one-line ``ServeError`` the CLI prints.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import contextlib
import threading

import structlog
from aiohttp import web

from web.guard import (
    ConnectionGuard,
    GuardedRunner,
    Limits,
    RefusalLog,
    loop_exception_handler,
    one_line,
)
from web.requests import ServeError

log = structlog.get_logger("robocog.web")


class ServerThread:
    """The endpoint on a thread of its own, with its own event loop.

    ``start()`` returns once it listens (or raises ServeError); ``stop()`` closes every
    connection and joins the thread.
    """

    def __init__(
        self, app: web.Application, host: str, port: int, limits: Limits, refusals: RefusalLog
    ) -> None:
        self.app, self.host, self.port, self.limits = app, host, port, limits
        self.guard = ConnectionGuard(limits, refusals)
        self._ready: concurrent.futures.Future[int] = concurrent.futures.Future()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._stop: asyncio.Event | None = None
        self._thread = threading.Thread(target=self._main, name="robocog-web", daemon=True)

    def start(self, timeout: float = 30.0) -> int:
        self._thread.start()
        return self._ready.result(timeout)

    def stop(self, timeout: float = 5.0) -> None:
        loop, stop = self._loop, self._stop
        if loop is not None and stop is not None and not loop.is_closed():
            with contextlib.suppress(RuntimeError):
                loop.call_soon_threadsafe(stop.set)
        self._thread.join(timeout)

    def _main(self) -> None:
        try:
            asyncio.run(self._serve())
        except BaseException as exc:  # noqa: BLE001 - reported to start(), once
            if not self._ready.done():
                self._ready.set_exception(exc)
            else:
                log.error("web_thread_failed", error=one_line(repr(exc)))

    async def _serve(self) -> None:
        loop = asyncio.get_running_loop()
        loop.set_exception_handler(loop_exception_handler(self.guard.refusals))
        self._loop, self._stop = loop, asyncio.Event()
        runner = GuardedRunner(self.app, self.guard, access_log=None, handle_signals=False,
                               shutdown_timeout=1.0)
        await runner.setup()
        watchdog = asyncio.create_task(self.guard.watch(), name="web-watchdog")
        try:
            site = web.TCPSite(runner, self.host, self.port, backlog=self.limits.accept_backlog)
            try:
                await site.start()
            except OSError as exc:
                raise ServeError(
                    f"cannot listen on {self.host}:{self.port}: {exc.strerror or exc}"
                ) from None
            bound = int(runner.addresses[0][1]) if runner.addresses else self.port
            self._ready.set_result(bound)
            await self._stop.wait()
        finally:
            watchdog.cancel()
            await runner.cleanup()

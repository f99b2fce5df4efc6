"""Pure ASGI middleware: the request-body limit, HEAD and request-latency metrics.

:class:`BodyLimitMiddleware` reads the body before the app sees it and answers 413 (as
problem+json) once it passes ``max_body_bytes``, whether the client declared a
Content-Length or streams chunks; a declared length over the limit is refused before a byte
is read. Starlette's own limit answers text/plain, and FastAPI would turn an error raised
while it reads the body into a 400, so the limit lives here, in front of both.

:class:`MetricsMiddleware` times every HTTP request into
``spectator_http_request_duration_seconds`` by route template (``/v1/sessions/{session_id}/
steps``, never the raw path, so session ids do not become label values).

:class:`HeaderTimeoutProtocol` is no ASGI middleware but the connection under it: uvicorn's
HTTP protocol with a bound on how long a request's line and headers may take to arrive
(``SPECTATOR_HEADER_TIMEOUT_S``; ``spectator serve`` installs it). uvicorn bounds only an
idle keep-alive connection, so a client that opened a connection and sent nothing, or
dribbled header bytes, held it (and its file descriptor) for ever.

:class:`HeadMiddleware` answers ``HEAD`` on every ``GET`` route as the ``GET`` would be
answered, headers and status, without the body (RFC 9110 §9.3.2): FastAPI's routes answer
only the methods they declare, so HEAD was a 405. It leaves the OpenAPI document as it was.

All are plain ASGI callables: a ``BaseHTTPMiddleware`` costs tens of microseconds a
request, on a path whose whole budget is a few hundred.
"""

from __future__ import annotations

import asyncio
import logging
import time
from collections.abc import Callable
from typing import Any

import orjson
from starlette.routing import Match, Router
from starlette.types import ASGIApp, Message, Receive, Scope, Send
from uvicorn.protocols.http.auto import AutoHTTPProtocol

from spectator.service.metrics import Metrics
from spectator.service.problem import PROBLEM_MEDIA_TYPE, problem_body

__all__ = ["BodyLimitMiddleware", "HeadMiddleware", "HeaderTimeoutProtocol", "MetricsMiddleware"]

log = logging.getLogger(__name__)


class BodyLimitMiddleware:
    """Buffers request bodies up to ``max_bytes``; beyond that answers 413."""

    def __init__(
        self, app: ASGIApp, max_bytes: int, on_reject: Callable[[], None] | None = None
    ) -> None:
        self.app = app
        self.max_bytes = max_bytes
        self.on_reject = on_reject

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        for key, value in scope["headers"]:
            if key == b"content-length":
                try:
                    declared = int(value)
                except ValueError:
                    declared = 0
                if declared > self.max_bytes:
                    await self._reject(scope, send, declared)
                    return
                break
        chunks: list[bytes] = []
        size = 0
        while True:
            message = await receive()
            if message["type"] != "http.request":
                return  # the client went away
            chunk = message.get("body", b"")
            size += len(chunk)
            if size > self.max_bytes:
                await self._reject(scope, send, None)
                return
            chunks.append(chunk)
            if not message.get("more_body", False):
                break
        body = chunks[0] if len(chunks) == 1 else b"".join(chunks)
        delivered = False

        async def replay() -> Message:
            nonlocal delivered
            if not delivered:
                delivered = True
                return {"type": "http.request", "body": body, "more_body": False}
            return await receive()

        await self.app(scope, replay, send)

    async def _reject(self, scope: Scope, send: Send, declared: int | None) -> None:
        if self.on_reject is not None:
            self.on_reject()
        size = f"is {declared} bytes" if declared is not None else "is over the limit"
        body = orjson.dumps(
            problem_body(
                "body-too-large",
                f"the request body {size}; this server accepts at most {self.max_bytes} "
                "bytes (SPECTATOR_MAX_BODY_BYTES): split the steps or trajectories over "
                "several requests",
                instance=scope.get("path"),
                limit=self.max_bytes,
            )
        )
        await send(
            {
                "type": "http.response.start",
                "status": 413,
                "headers": [
                    (b"content-type", PROBLEM_MEDIA_TYPE.encode()),
                    (b"content-length", str(len(body)).encode()),
                    (b"connection", b"close"),
                ],
            }
        )
        await send({"type": "http.response.body", "body": body})


class HeadMiddleware:
    """``HEAD`` on a ``GET`` route runs the ``GET``; every ``HEAD`` answer leaves bodiless.

    A ``HEAD`` no ``GET`` route matches stays ``HEAD``: the router answers it (404, or 405
    with ``Allow``). The ``GET`` runs on a copy of the scope, so the server, which reads
    the method from its own, still knows the request was ``HEAD``; the matched route is
    copied back for :class:`MetricsMiddleware` (which labels the request ``HEAD``).
    """

    def __init__(self, app: ASGIApp, router: Router) -> None:
        self.app = app
        self.router = router

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http" or scope["method"] != "HEAD":
            await self.app(scope, receive, send)
            return
        as_get = dict(scope, method="GET")
        runs_get = any(route.matches(as_get)[0] == Match.FULL for route in self.router.routes)

        async def without_body(message: Message) -> None:
            if message["type"] == "http.response.body":
                message = {
                    "type": "http.response.body",
                    "body": b"",
                    "more_body": message.get("more_body", False),
                }
            await send(message)

        if not runs_get:
            await self.app(scope, receive, without_body)
            return
        try:
            await self.app(as_get, receive, without_body)
        finally:
            if "route" in as_get:
                scope["route"] = as_get["route"]


class MetricsMiddleware:
    """Observes each request's latency, labelled by method, route template and status."""

    def __init__(self, app: ASGIApp, metrics: Metrics) -> None:
        self.app = app
        self.metrics = metrics

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        start = time.perf_counter()
        status = 500

        async def send_and_see(message: Message) -> None:
            nonlocal status
            if message["type"] == "http.response.start":
                status = message["status"]
            await send(message)

        try:
            await self.app(scope, receive, send_and_see)
        finally:
            route = scope.get("route")
            template = getattr(route, "path", None) or "unmatched"
            self.metrics.child(
                self.metrics.latency, scope["method"], template, str(status)
            ).observe(time.perf_counter() - start)


class HeaderTimeoutProtocol(asyncio.Protocol):
    """uvicorn's HTTP protocol, closing a connection whose request headers are too slow.

    The clock starts when the connection opens, and again at the first byte of each later
    request (after an idle keep-alive, which uvicorn's ``timeout_keep_alive`` bounds); it
    stops when the request line and headers are complete. Past ``header_timeout_s`` the
    connection is closed without an answer, as uvicorn closes an idle one: no request has
    begun that an answer could belong to. A slow body, or a slow answer, is not timed.

    It wraps the protocol uvicorn would pick (httptools, else h11) and forwards every
    call: the inner protocol registers itself with the server, which shuts it down
    directly. ``spectator serve`` gives it to uvicorn as the ``http`` class, its timeout
    set by a partial (which pickles for the worker processes)::

        uvicorn.run(..., http=functools.partial(HeaderTimeoutProtocol, header_timeout_s=10))

    Plain uvicorn takes it as ``--http spectator.service.api.middleware:HeaderTimeoutProtocol``
    (with the default, 10 s).
    """

    def __init__(self, *args: Any, header_timeout_s: float = 10.0, **kwargs: Any) -> None:
        self.inner: Any = AutoHTTPProtocol(*args, **kwargs)
        self.header_timeout_s = header_timeout_s
        self._timer: asyncio.TimerHandle | None = None
        self._transport: asyncio.BaseTransport | None = None

    def _start(self) -> None:
        if self._timer is None and self._transport is not None:
            loop = asyncio.get_running_loop()
            self._timer = loop.call_later(self.header_timeout_s, self._expire)

    def _stop(self) -> None:
        if self._timer is not None:
            self._timer.cancel()
            self._timer = None

    def _expire(self) -> None:
        self._timer = None
        if self._transport is not None and not self._transport.is_closing():
            peer = self._transport.get_extra_info("peername")
            log.debug(
                "closed the connection from %s: no complete request headers within %g s "
                "(SPECTATOR_HEADER_TIMEOUT_S)",
                peer,
                self.header_timeout_s,
            )
            self._transport.close()

    # -- asyncio.Protocol, forwarded ----------------------------------------------------------
    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self._transport = transport  # uvloop's transports are no asyncio.Transport
        self.inner.connection_made(transport)
        self._start()

    def data_received(self, data: bytes) -> None:
        before = getattr(self.inner, "cycle", None)
        between = before is None or before.response_complete
        self.inner.data_received(data)
        if getattr(self.inner, "cycle", None) is not before:
            self._stop()  # a request's headers are complete: its cycle has begun
        elif between:
            self._start()  # bytes of a request whose headers are not complete yet

    def eof_received(self) -> bool | None:
        result: bool | None = self.inner.eof_received()
        return result

    def connection_lost(self, exc: Exception | None) -> None:
        self._stop()
        self.inner.connection_lost(exc)

    def pause_writing(self) -> None:
        self.inner.pause_writing()

    def resume_writing(self) -> None:
        self.inner.resume_writing()

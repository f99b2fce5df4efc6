"""Pure ASGI middleware: the request-body limit and request-latency metrics.

:class:`BodyLimitMiddleware` reads the body before the app sees it and answers 413 (as
problem+json) once it passes ``max_body_bytes``, whether the client declared a
Content-Length or streams chunks; a declared length over the limit is refused before a byte
is read. Starlette's own limit answers text/plain, and FastAPI would turn an error raised
while it reads the body into a 400, so the limit lives here, in front of both.

:class:`MetricsMiddleware` times every HTTP request into
``spectator_http_request_duration_seconds`` by route template (``/v1/sessions/{session_id}/
steps``, never the raw path, so session ids do not become label values).

Both are plain ASGI callables: a ``BaseHTTPMiddleware`` costs tens of microseconds a
request, on a path whose whole budget is a few hundred.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import orjson
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from spectator.service.metrics import Metrics
from spectator.service.problem import PROBLEM_MEDIA_TYPE, problem_body

__all__ = ["BodyLimitMiddleware", "MetricsMiddleware"]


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

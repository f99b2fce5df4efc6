""":class:`FastSteps`: the two per-step routes answered in front of the FastAPI app.

``POST /v1/sessions/{id}/steps`` and ``POST /v1/steps`` are most of a reward service's
requests, and on a one-step request the framework around the endpoint (Starlette's routing,
FastAPI's request and exception machinery, our middlewares' wrappers) cost as much as the
session rules and the model together (docs/benchmarks.md, "Where a step's server time goes").
:class:`FastSteps` is a plain ASGI layer, outermost under Starlette's error middleware, that
answers those two routes itself: it reads the body, checks the token, parses, steps through
the same :class:`~spectator.service.sessions.SessionService`, writes the answer with orjson
and times it into the same metric, with no Request object, routing or exception stack.

The FastAPI app still owns them: their routes stay registered (``/openapi.json``, ``/docs``),
and every request the fast path does not take on its own goes to the app, whose answer is
by construction the documented one. That is any other path or method, a ``root_path``, a body
over ``SPECTATOR_LARGE_BODY_BYTES`` (the app parses those in the large-request thread) or
over ``SPECTATOR_MAX_BODY_BYTES`` (the body-limit middleware's 413), a client that went away,
and everything refused before the session rules run: a missing or wrong token, a
``Content-Encoding``, a ``Content-Type`` other than ``application/json``, and a body that is
not valid JSON or does not match the schema. Those are decided before anything changes, so
the app answers them exactly as if the fast path were not there (the body already read is
handed on). What the session rules refuse (404, 409, 410, 422, 429, 503) is rendered by the
app's own ``ProblemError`` handler, and an unexpected exception propagates to the app's
error middleware, as from a route. ``tests/service/test_fast_steps.py`` holds the two paths
to byte-identical answers over generated requests, good and bad.

Bodies are parsed by pydantic (``StepRequest``) or, for a vector, by orjson with the schema's
checks written out over each column of the items at once (:func:`vector_columns`); anything
those checks do not accept as plainly valid goes to pydantic, so the fast parse never accepts
what the schema refuses.
"""

from __future__ import annotations

import time
from collections.abc import Iterable, Sequence
from itertools import chain
from typing import Any

import orjson
from pydantic import ValidationError
from starlette.requests import Request
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from spectator.service.api.deps import check_client_token
from spectator.service.api.routes.steps import step_content, vector_json
from spectator.service.api.schemas import StepRequest
from spectator.service.api.state import AppState
from spectator.service.problem import ProblemError

__all__ = ["FastSteps", "vector_columns", "vector_items"]

_SESSION_STEPS = "/v1/sessions/{session_id}/steps"
_VECTOR_STEPS = "/v1/steps"
_PREFIX, _SUFFIX = "/v1/sessions/", "/steps"
_JSON = b"application/json"
_JSON_HEADERS = [(b"content-type", _JSON)]
_REPLAYED = (b"x-spectator-replayed", b"1")
_OPTIONS = orjson.OPT_SERIALIZE_NUMPY
#: Integers a float field takes from JSON exactly as pydantic does (beyond, the fast parse
#: leaves the body to pydantic).
_EXACT_INT = 1 << 53
_THREE, _STR, _INT, _LIST = {3}, {str}, {int}, {list}
_FLOAT, _NUMBER = frozenset((float,)), frozenset((float, int))

_Item = tuple[str, int, list[float]]


class _ReferredError(Exception):
    """The request is the app's to answer (see the module docstring)."""


def _exact_numbers(values: Iterable[Any]) -> bool:
    """Whether every value is what the schema's ``float`` takes as it is: a JSON number (no
    boolean), an integer small enough to be the same float either way."""
    kinds = set(map(type, values))
    if kinds <= _FLOAT:
        return True
    if not kinds <= _NUMBER:
        return False
    return all(-_EXACT_INT < v < _EXACT_INT for v in values if type(v) is int)


_Columns = tuple[list[str], list[int], list[list[float]]]


def vector_columns(raw: bytes) -> _Columns | None:
    """A ``POST /v1/steps`` body as columns: each item's session_id, t and observation, when
    it is plainly valid for ``VectorStepRequest`` (strict, no extra members); None for
    anything else, which pydantic then decides (and whose items it gives the same values
    for). The checks run over each column at once."""
    try:
        body = orjson.loads(raw)
    except orjson.JSONDecodeError:
        return None
    if type(body) is not dict or len(body) != 1:
        return None
    items = body.get("items")
    if type(items) is not list:
        return None
    try:  # a member missing, or an item that is no object (orjson gives dicts for objects)
        session_ids = [item["session_id"] for item in items]
        ts = [item["t"] for item in items]
        rows = [item["observation"] for item in items]
    except (KeyError, TypeError):
        return None
    if not items:
        return [], [], []
    if (
        set(map(len, items)) != _THREE  # no member beyond the three
        or set(map(type, session_ids)) != _STR
        or set(map(type, ts)) != _INT
        or min(ts) < 0
        or set(map(type, rows)) != _LIST
        or not _exact_numbers(list(chain.from_iterable(rows)))
    ):
        return None
    return session_ids, ts, rows


def vector_items(raw: bytes) -> list[_Item] | None:
    """:func:`vector_columns`'s items as (session_id, t, observation) each."""
    columns = vector_columns(raw)
    return None if columns is None else list(zip(*columns, strict=True))


def _content_headers(scope: Scope) -> tuple[bytes | None, bytes | None, bytes | None]:
    """The first value of Content-Length, Content-Encoding and Content-Type, as Starlette's
    ``Headers.get`` reads each (None for one that is absent), in one pass."""
    length = encoding = content_type = None
    for key, value in scope["headers"]:
        if key == b"content-length":
            if length is None:
                length = bytes(value)
        elif key == b"content-type":
            if content_type is None:
                content_type = bytes(value)
        elif key == b"content-encoding" and encoding is None:
            encoding = bytes(value)
    return length, encoding, content_type


class FastSteps:
    """The per-step routes in front of ``app`` (the rest of the FastAPI app's stack)."""

    def __init__(self, app: ASGIApp, state: AppState) -> None:
        self.app = app
        self.state = state
        self.settings = state.settings
        self.metrics = state.metrics
        self.sessions = state.sessions
        self._tokens = bool(self.settings.api_tokens) and self.settings.auth_scope == "all"

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http" or scope["method"] != "POST" or scope.get("root_path"):
            await self.app(scope, receive, send)
            return
        path: str = scope["path"]
        if path == _VECTOR_STEPS:
            route, session_id = _VECTOR_STEPS, ""
        elif path.startswith(_PREFIX) and path.endswith(_SUFFIX) and len(path) > 19:
            session_id = path[13:-6]
            if "/" in session_id:
                await self.app(scope, receive, send)
                return
            route = _SESSION_STEPS
        else:
            await self.app(scope, receive, send)
            return
        start = time.perf_counter()
        messages: list[Message] = []
        try:
            declared, encoding, content_type = _content_headers(scope)
            raw = await self._body(declared, receive, messages)
            if self._tokens:
                self._check_token(scope)
            if encoding is not None:
                raise _ReferredError
            if content_type is not None and content_type != _JSON:
                raise _ReferredError
            if len(raw) > self.settings.large_body_bytes:
                raise _ReferredError
            if route is _SESSION_STEPS:
                try:
                    body = StepRequest.model_validate_json(raw)
                except ValidationError:
                    raise _ReferredError from None
                work = self._session(session_id, body.t, body.observations)
            else:
                columns = vector_columns(raw)
                if columns is None:
                    columns = self._vector_by_pydantic(raw)
                work = self._vector(columns)
        except _ReferredError:
            await self.app(scope, self._replay(messages, receive), send)
            return
        await self._answer(scope, receive, send, route, start, work)

    # -- reading -------------------------------------------------------------------------
    async def _body(
        self, declared: bytes | None, receive: Receive, messages: list[Message]
    ) -> bytes:
        """The whole body; refers the request when the body-limit middleware would refuse
        it (``declared`` or streamed past ``max_body_bytes``) or the client went away."""
        limit = self.settings.max_body_bytes
        if declared is not None:
            try:
                if int(declared) > limit:
                    raise _ReferredError
            except ValueError:
                pass
        size = 0
        while True:
            message = await receive()
            messages.append(message)
            if message["type"] != "http.request":
                raise _ReferredError
            size += len(message.get("body", b""))
            if size > limit:
                raise _ReferredError
            if not message.get("more_body", False):
                break
        if len(messages) == 1:
            return bytes(messages[0].get("body", b""))
        return b"".join(m.get("body", b"") for m in messages)

    @staticmethod
    def _replay(messages: list[Message], receive: Receive) -> Receive:
        """``receive`` that hands out the messages already read first."""
        pending = list(messages)

        async def replay() -> Message:
            if pending:
                return pending.pop(0)
            return await receive()

        return replay

    def _check_token(self, scope: Scope) -> None:
        try:
            check_client_token(Request(scope), self.settings)
        except ProblemError:
            raise _ReferredError from None

    @staticmethod
    def _vector_by_pydantic(raw: bytes) -> _Columns:
        from spectator.service.api.schemas import VectorStepRequest

        try:
            body = VectorStepRequest.model_validate_json(raw)
        except ValidationError:
            raise _ReferredError from None
        items = body.items
        return (
            [item.session_id for item in items],
            [item.t for item in items],
            [item.observation for item in items],
        )

    # -- the work --------------------------------------------------------------------------
    async def _session(
        self, session_id: str, t: int, rows: Sequence[Sequence[float]]
    ) -> tuple[bytes, bool]:
        answer = await self.sessions.step(session_id, t, rows)
        return orjson.dumps(step_content(answer), option=_OPTIONS), answer.replayed

    async def _vector(self, columns: _Columns) -> tuple[bytes, bool]:
        answer = await self.sessions.step_vector(*columns)
        return vector_json(self.metrics, columns[0], answer), False

    async def _answer(
        self, scope: Scope, receive: Receive, send: Send, route: str, start: float, work: Any
    ) -> None:
        """Runs ``work`` (a coroutine giving the body and whether it replays) and sends its
        answer, or the app's problem for a :class:`ProblemError`; times the request from
        ``start`` as the metrics middleware does, by route template and status."""
        status = 500
        try:
            try:
                body, replayed = await work
            except ProblemError as exc:
                status = exc.status
                await self._problem(scope, receive, send, exc)
                return
            headers = [_REPLAYED] if replayed else []
            headers.append((b"content-length", str(len(body)).encode()))
            headers.append((b"content-type", _JSON))
            await send({"type": "http.response.start", "status": 200, "headers": headers})
            status = 200
            await send({"type": "http.response.body", "body": body})
        finally:
            metrics = self.metrics
            metrics.child(metrics.latency, "POST", route, str(status)).observe(
                time.perf_counter() - start
            )

    @staticmethod
    async def _problem(scope: Scope, receive: Receive, send: Send, exc: ProblemError) -> None:
        """``exc`` answered by the app's own handler, as a route's error is."""
        handlers = scope["app"].exception_handlers
        handler = next(handlers[cls] for cls in type(exc).__mro__ if cls in handlers)
        response = await handler(Request(scope, receive, send), exc)
        await response(scope, receive, send)

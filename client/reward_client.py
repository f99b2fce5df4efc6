"""The synchronous client of the reward service: :class:`RewardClient`.

``RewardClient`` wraps one ``httpx.Client`` (keep-alive connections, timeouts) and turns
error answers into :mod:`spectator.client.errors` exceptions; failed requests are resent as
:class:`~spectator.client.retry_policy.RetryPolicy` says. A
:class:`~spectator.client.session.Session` streams
one episode: each step carries the session's step index ``t`` (so a resend can never
advance the hidden state twice) and a lost or expired session is replayed into a new one.
``start``/``send`` split a call into sending now and reading the answer later
(:mod:`spectator.client.pending_call`), which is how the wrappers hide the network.

Tests point it at anything httpx can reach: ``transport=httpx.MockTransport(handler)``,
or ``http_client=TestClient(app)`` for the real app in-process.

Example:
    >>> with RewardClient("http://127.0.0.1:8000") as client:    # doctest: +SKIP
    ...     with client.session("key-csc") as session:
    ...         step = session.step([0.15, 0.5])
    ...     step.reward, step.h
"""

from __future__ import annotations

import logging
import time
from collections.abc import Sequence
from types import TracebackType
from typing import Any, TypeVar

import httpx
import numpy as np
from numpy.typing import ArrayLike

from spectator.client import api_calls
from spectator.client.errors import (
    APIError,
    SpectatorError,
    TransportError,
    error_from_response,
    transport_error,
)
from spectator.client.keepalive_transport import KeepAliveTransport
from spectator.client.pending_call import PendingCall, PendingVectorStep, VectorStepResult
from spectator.client.retry_policy import RetryPolicy
from spectator.client.session import Session
from spectator.client.session_state import SessionState
from spectator.client.wire import (
    DEFAULT_TIMEOUT,
    JSON_HEADERS,
    ModelInfo,
    ModelVersion,
    Observe,
    ScoredTrajectories,
    client_headers,
    dumps,
    resolve_url,
)

__all__ = ["DEFAULT_TIMEOUT", "RewardClient", "connect"]

log = logging.getLogger(__name__)

T = TypeVar("T")


def _routes_to(http: httpx.Client, transport: httpx.BaseTransport) -> bool:
    """Whether ``http`` sends requests for its base URL through ``transport`` (and not, say,
    through a proxy mounted from ``HTTP_PROXY``)."""
    try:
        chosen = http._transport_for_url(http.base_url)
    except AttributeError:  # an httpx without the lookup: keep to the public path
        return False
    return chosen is transport


class RewardClient:
    """A client of one Spectator reward server.

    Args:
        base_url: the server; default ``$SPECTATOR_URL``, else ``http://127.0.0.1:8000``.
        token: bearer token for servers that require one (default ``$SPECTATOR_TOKEN``).
        timeout: seconds (or an ``httpx.Timeout``) per request.
        retries: resends of a failed request (or a :class:`RetryPolicy`).
        transport: an httpx transport (``httpx.MockTransport`` in tests). Default: a
            :class:`~spectator.client.keepalive_transport.KeepAliveTransport` (one write per
            request, and requests whose answers are read later, which the wrappers need to
            overlap the network with the agent's work).
        http_client: a ready ``httpx.Client`` to use instead of making one (e.g.
            Starlette's ``TestClient``); its base URL is used and it is not closed here.

    Example:
        >>> client = RewardClient(transport=httpx.MockTransport(
        ...     lambda request: httpx.Response(200, json={"models": [], "directory": "/m"})))
        >>> client.models()
        []
    """

    def __init__(
        self,
        base_url: str | None = None,
        *,
        token: str | None = None,
        timeout: float | httpx.Timeout = DEFAULT_TIMEOUT,
        retries: int | RetryPolicy = 3,
        transport: httpx.BaseTransport | None = None,
        http_client: httpx.Client | None = None,
    ) -> None:
        self.retry = RetryPolicy.coerce(retries)
        headers = client_headers(token)
        self._direct: httpx.BaseTransport | None = None
        if http_client is not None:
            self._http = http_client
            self._owns_http = False
            self._http.headers.update(headers)
            self.base_url = str(http_client.base_url).rstrip("/")
        else:
            self.base_url = resolve_url(base_url)
            lean = None
            if transport is None and self.base_url.startswith(("http://", "https://")):
                transport = lean = KeepAliveTransport()
            self._http = httpx.Client(
                base_url=self.base_url, timeout=timeout, transport=transport, headers=headers
            )
            self._owns_http = True
            self._direct = lean if lean is not None and _routes_to(self._http, lean) else None
        # The direct path skips httpx.Client's request building, cookies, auth and redirect
        # machinery (none of which this API uses): ~150 µs of CPU per request here.
        self._direct_headers = httpx.Headers(self._http.headers)
        self._direct_json_headers = httpx.Headers(dict(self._http.headers) | JSON_HEADERS)
        self._direct_timeout = {"timeout": self._http.timeout.as_dict()}
        self._urls: dict[str, httpx.URL] = {}  # parsing a URL costs ~30 µs a request

    # -- plumbing ------------------------------------------------------------------------------
    def request(self, method: str, path: str, body: Any = None) -> Any:
        """One API call with retries: the decoded JSON answer, or a
        :mod:`spectator.client.errors` error."""
        return self.call(method, path, dumps(body) if body is not None else None)

    def call(self, method: str, path: str, content: bytes | None, *, first_attempt: int = 0) -> Any:
        """:meth:`request` with the body already encoded, counting attempts from
        ``first_attempt`` (a resend of a call whose first answer was lost)."""
        attempt = first_attempt
        while True:
            error: SpectatorError
            try:
                response = self._send(method, path, content)
            except httpx.TransportError as exc:
                error = self.transport_error(method, path, exc)
            else:
                if response.is_success:
                    return response.json() if response.content else None
                error = self.api_error(response)
            if not self.retry.should_retry(error, attempt):
                raise error
            wait = self.retry.delay(attempt, error)
            log.debug("%s %s failed (%s); retry %d in %.3f s", method, path, error, attempt, wait)
            time.sleep(wait)
            attempt += 1

    def start(self, method: str, path: str, body: Any = None) -> PendingCall:
        """Sends a call now and returns at once; ``result()`` reads the answer (with the same
        retries as :meth:`request`). Needs the default transport to overlap anything: with
        another one the whole call is made here."""
        content = dumps(body) if body is not None else None
        if isinstance(self._direct, KeepAliveTransport):
            try:
                exchange = self._direct.start(self._build(method, path, content))
            except httpx.TransportError as exc:  # resent by result()
                return PendingCall(
                    self, method, path, content, error=self.transport_error(method, path, exc)
                )
            return PendingCall(self, method, path, content, exchange=exchange)
        try:
            value = self.call(method, path, content)
        except SpectatorError as exc:
            return PendingCall(self, method, path, content, error=exc, settled=True)
        return PendingCall(self, method, path, content, value=value, settled=True)

    def transport_error(self, method: str, path: str, exc: httpx.TransportError) -> TransportError:
        """An httpx transport failure as this client's exception."""
        return transport_error(method, path, self.base_url, exc)

    @staticmethod
    def api_error(response: httpx.Response) -> APIError:
        return error_from_response(response)

    def _build(self, method: str, path: str, content: bytes | None) -> httpx.Request:
        url = self._urls.get(path)
        if url is None:
            if len(self._urls) > 1024:
                self._urls.clear()
            url = self._urls[path] = httpx.URL(self.base_url + path)
        return httpx.Request(
            method,
            url,
            content=content,
            headers=self._direct_json_headers if content is not None else self._direct_headers,
            extensions=self._direct_timeout,
        )

    def _send(self, method: str, path: str, content: bytes | None) -> httpx.Response:
        if self._direct is None:
            headers = JSON_HEADERS if content is not None else None
            return self._http.request(method, path, content=content, headers=headers)
        response = self._direct.handle_request(self._build(method, path, content))
        response.read()
        return response

    def close(self) -> None:
        """Closes the connections (not those of an ``http_client`` passed in)."""
        if self._owns_http:
            self._http.close()

    def __enter__(self) -> RewardClient:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"RewardClient({self.base_url!r})"

    # -- models ------------------------------------------------------------------------------
    def run(self, plan: api_calls.Plan[T]) -> T:
        """Runs one of :mod:`spectator.client.api_calls`' plans with this client's requests."""
        return api_calls.run(plan, self.request)

    def ready(self) -> bool:
        """Whether the server has loaded its models (``GET /readyz`` answers 200)."""
        return self.run(api_calls.ready())

    def models(self) -> list[ModelInfo]:
        """Every served model (``GET /v1/models``)."""
        return self.run(api_calls.models())

    def model(self, model: str, *, version: int | None = None) -> ModelVersion:
        """One model version's details: the latest, unless ``key-csc@2`` or ``version`` pins one."""
        return self.run(api_calls.model(model, version))

    # -- sessions ----------------------------------------------------------------------------
    def create_session(
        self, model: str, *, version: int | None = None, record: bool = False
    ) -> dict[str, Any]:
        """``POST /v1/sessions``: the server's answer as it is."""
        return self.run(api_calls.create_session(model, version, record))

    def session(
        self,
        model: str,
        *,
        version: int | None = None,
        record: bool = False,
        recover: bool = True,
    ) -> Session:
        """Starts an episode on ``model`` (``key-csc``, or ``key-csc@2`` to pin a version).

        Args:
            model: the model name.
            version: pin a version (default: the latest).
            record: ask the server to keep the observations, to label the episode later.
            recover: keep the episode's observations and replay them into a new session if
                the server loses or expires this one.
        """
        created = self.create_session(model, version=version, record=record)
        return Session(self, SessionState.from_created(created, keep_history=recover))

    def send_vector(
        self, sessions: Sequence[Session], observations: ArrayLike
    ) -> PendingVectorStep:
        """Sends one step for each session in one ``POST /v1/steps`` (observations (B, D));
        returns at once, ``result()`` reads the answer."""
        x = np.asarray(observations, dtype=np.float32)
        body = api_calls.vector_body([s.state for s in sessions], x)
        for session in sessions:
            session.check_idle()
        pending = PendingVectorStep(sessions, x, self.start("POST", "/v1/steps", body))
        for session in sessions:
            session.in_flight = pending
        return pending

    def step_vector(self, sessions: Sequence[Session], observations: ArrayLike) -> VectorStepResult:
        """One step for each session in one ``POST /v1/steps``: observations (B, D).

        Items fail alone on the server; a session it lost or expired is recovered by replay
        (one extra call for that session), any other item error is raised after the other
        sessions have been advanced.
        """
        return self.send_vector(sessions, observations).result()

    # -- stateless scoring and labels --------------------------------------------------------
    def rewards(
        self, model: str, trajectories: Sequence[ArrayLike], *, version: int | None = None
    ) -> ScoredTrajectories:
        """Scores whole trajectories (each (T_i, D)) from the learnt initial state, without a
        session (``POST /v1/rewards``): equal to streaming each through a session."""
        return self.run(api_calls.rewards(model, trajectories, version))

    def label(
        self,
        model: str,
        observations: ArrayLike,
        ret: float,
        episode_id: str | None = None,
        *,
        source: str | None = None,
    ) -> dict[str, Any]:
        """Stores a trajectory and its return as a training label (``POST /v1/labels``).

        Labels are idempotent by ``episode_id``; when none is given one is made up, so that
        a resent request cannot store the label twice. The answer is returned as the
        server sent it (it carries the ``episode_id``).
        """
        return self.run(api_calls.label(model, observations, ret, episode_id, source))

    def label_stats(self) -> dict[str, Any]:
        """``GET /v1/labels/stats``."""
        return self.run(api_calls.label_stats())


def connect(
    model: str,
    *,
    url: str | None,
    client: RewardClient | None,
    version: int | None,
    token: str | None,
    observe: Observe = "h",
) -> tuple[RewardClient, bool, ModelVersion]:
    """What a wrapper starts from: ``(client, owns_client, served model)``.

    The wrapper's own client (from ``url`` and ``token``) unless ``client`` is given; an own
    client is closed again when the model cannot be found or cannot give what ``observe``
    asks for (a server without the cell state), so a failed wrapper leaks no connection pool.
    """
    rc = client if client is not None else RewardClient(url, token=token)
    try:
        served = rc.model(model, version=version)
        served.initial_state(observe)  # ValueError: bad observe, or no c0 for "hc"/"htc"
    except BaseException:
        if client is None:
            rc.close()
        raise
    return rc, client is None, served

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
from collections.abc import Mapping, Sequence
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
    QueryResult,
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

    # -- tasks, stored episodes and labels by task -------------------------------------------
    def create_task(
        self,
        name: str,
        obs_dim: int,
        *,
        obs_names: Sequence[str] | None = None,
        description: str | None = None,
    ) -> dict[str, Any]:
        """Creates a user task (``POST /v1/tasks``; needs the admin token where tokens are
        configured). Creating the same spec again is not an error.

        Args:
            name: the task's name, ``^[a-z][a-z0-9_]{0,63}$``, not a built-in task's.
            obs_dim: D, the length of one observation (1..4096).
            obs_names: D unique names of the observation's dimensions.
            description: free text (at most 2000 characters).

        Returns:
            The task object (as :meth:`task` returns it).

        Raises:
            Conflict: the name is taken by another spec or by a built-in task
                (``task-conflict``).
            ValidationError: a bad name, ``obs_dim`` or ``obs_names``.
            Unauthorized: tokens are configured and this client has no admin token.
        """
        return self.run(api_calls.create_task(name, obs_dim, obs_names, description))

    def tasks(self) -> list[dict[str, Any]]:
        """Every task (``GET /v1/tasks``): the built-in ones first, then the user's by name.

        Returns:
            Task objects, as :meth:`task` returns them.
        """
        return self.run(api_calls.tasks())

    def task(self, name: str) -> dict[str, Any]:
        """One task (``GET /v1/tasks/{name}``).

        Args:
            name: the task's name.

        Returns:
            ``{name, obs_dim, obs_names, description, builtin, episodes, labels, models}``:
            its spec, how many episodes are stored, labels by kind (``{"return": n}``) and
            the served models of the task.

        Raises:
            NotFound: no such task (``type`` ``task-not-found``).
        """
        return self.run(api_calls.task(name))

    def add_episodes(
        self,
        task: str,
        episodes: Sequence[ArrayLike | Mapping[str, Any]],
        *,
        source: str = "api",
    ) -> list[dict[str, Any]]:
        """Stores unlabelled episodes of ``task``, to label later (``POST /v1/episodes``).

        Sent in batch calls of at most 1000 episodes (and ~768 KiB; a batch the server
        finds too large is split). An ``episode_id`` is made up for each episode that has
        none, so a resent batch stores each episode once.

        Args:
            task: the task's name.
            episodes: (T, D) arrays, or dicts ``{observations, episode_id?, source?}``.
            source: where the episodes come from (an item's own ``source`` wins).

        Returns:
            One item per episode, in order: ``{episode_id, task, steps, source, created_at,
            duplicate}``, or the problem object ``{type, title, status, detail}`` that kept
            this episode from being stored (``api_calls.is_problem`` tells them apart); such
            items are returned, not raised.

        Raises:
            TransportError: no answer (after the retries); the batches before were stored.
            APIError: a whole call failed (401, 422 for the body…).
        """
        return self.run(api_calls.add_episodes(task, episodes, source))

    def label_task(
        self,
        task: str,
        observations: ArrayLike,
        ret: float,
        *,
        episode_id: str | None = None,
        source: str = "api",
    ) -> dict[str, Any]:
        """Stores an episode of ``task`` and its return in one call (``POST /v1/labels``).

        Args:
            task: the task's name.
            observations: the episode, (T, D).
            ret: its return.
            episode_id: its id; one is made up when none is given (a resend stores once).
            source: where the label comes from.

        Returns:
            ``{episode_id, task, return, source, steps, created_at, duplicate}``.

        Raises:
            NotFound: no such task (``task-not-found``).
            LabelConflict: ``episode_id`` is stored with other content or another return.
            ValidationError: observations of the wrong length, not finite, too many steps.
        """
        return self.run(api_calls.label_task(task, observations, ret, episode_id, source))

    def label_episode(self, episode_id: str, ret: float, *, source: str = "api") -> dict[str, Any]:
        """Labels an episode stored earlier with its return (``POST /v1/labels``): one
        stored by :meth:`add_episodes`, or a recorded session that has ended (its episode id
        is the session id: ``RemoteReward(..., record=True).last_episode_id``).

        Args:
            episode_id: the stored episode's id.
            ret: its return.
            source: where the label comes from.

        Returns:
            ``{episode_id, task, return, source, steps, created_at, duplicate}``.

        Raises:
            NotFound: no episode of that id is stored (``episode-not-found``).
            LabelConflict: the episode is labelled with another return.
        """
        return self.run(api_calls.label_episode(episode_id, ret, source))

    def label_batch(self, items: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
        """Many labels, of any of the three forms, in batch calls (``POST /v1/labels
        {"labels": [...]}``, at most 1000 a call).

        Args:
            items: dicts ``{model, observations, return, episode_id?, source?}``,
                ``{task, observations, return, episode_id?, source?}`` or
                ``{episode_id, return, source?}``.

        Returns:
            ``{"items": [result or problem object, ...], "errors": n}``: per item, its
            answer or the problem that kept it from being stored (returned, not raised).

        Raises:
            TransportError: no answer (after the retries); the batches before were stored.
            APIError: a whole call failed.
        """
        return self.run(api_calls.label_batch(items))

    # -- preferences, ratings and rating scales ------------------------------------------------
    def prefer(
        self,
        task: str,
        a: api_calls.Episode,
        b: api_calls.Episode,
        preferred: str,
        *,
        source: str | None = None,
        preference_id: str | None = None,
    ) -> dict[str, Any]:
        """Stores a pairwise preference between two episodes of ``task`` (``POST
        /v1/preferences``).

        Args:
            task: the task of both episodes.
            a: a stored episode's id, or an episode's observations (T, D), stored with the
                preference under an id made from its content (``obs-…``: a resend stores it
                once).
            b: the other episode, likewise (never the same as ``a``).
            preferred: ``"a"`` (a is better), ``"b"`` or ``"tie"``.
            source: who judged it (the server's default ``api`` when None).
            preference_id: its idempotency key; one is made up when none is given, so a
                resend cannot store it twice.

        Returns:
            ``{preference_id, task, a, b, preferred, source, created_at, duplicate}`` (``a``
            and ``b`` the episode ids, made up for inline episodes).

        Raises:
            NotFound: no such task, or an episode id that is not stored
                (``episode-not-found``).
            ValidationError: ``a`` and ``b`` are the same episode (``self-comparison``), an
                episode of another task (``episode-task-mismatch``), bad observations.
            LabelConflict: ``preference_id`` is stored with other content
                (``preference-conflict``).
        """
        return self.run(api_calls.prefer(task, a, b, preferred, source, preference_id))

    def prefer_many(
        self,
        task: str,
        preferences: Sequence[Mapping[str, Any] | Sequence[Any]],
        *,
        source: str | None = None,
    ) -> dict[str, Any]:
        """Many preferences of ``task`` in batch calls (``POST /v1/preferences
        {"preferences": [...]}``, at most 1000 a call).

        Args:
            task: the task (an item's own ``task`` wins).
            preferences: tuples ``(a, b, preferred)`` or dicts ``{a, b, preferred, source?,
                preference_id?}``; ``a`` and ``b`` as in :meth:`prefer`.
            source: who judged them (an item's own ``source`` wins).

        Returns:
            ``{"items": [result or problem object, ...], "errors": n}``: per preference, its
            answer or the problem that kept it from being stored (returned, not raised).
        """
        return self.run(api_calls.prefer_many(task, preferences, source))

    def rate(
        self,
        task: str,
        episode: api_calls.Episode,
        rating: str | int,
        *,
        source: str | None = None,
    ) -> dict[str, Any]:
        """Rates an episode of ``task`` on the task's scale (``POST /v1/ratings``).

        Args:
            task: the episode's task.
            episode: a stored episode's id, or its observations (T, D), stored with the
                rating under an id made from its content.
            rating: a level of the task's scale by name (``"good"``) or index (0 = worst).
            source: who rated it.

        Returns:
            ``{episode_id, task, rating, index, source, steps, created_at, duplicate}``.

        Raises:
            ValidationError: a rating off the scale (``rating-out-of-scale``; ``problem
                ["scale"]`` lists the levels), an episode of another task.
            NotFound: no such task, or an episode id that is not stored.
            LabelConflict: the episode is rated otherwise already (``rating-conflict``).
        """
        return self.run(api_calls.rate(task, episode, rating, source))

    def rate_many(
        self,
        task: str,
        ratings: Sequence[Mapping[str, Any] | Sequence[Any]],
        *,
        source: str | None = None,
    ) -> dict[str, Any]:
        """Many ratings of ``task`` in batch calls (``POST /v1/ratings {"ratings": [...]}``).

        Args:
            task: the task (an item's own ``task`` wins).
            ratings: tuples ``(episode, rating)`` or dicts ``{episode, rating, source?}``.
            source: who rated them (an item's own ``source`` wins).

        Returns:
            ``{"items": [result or problem object, ...], "errors": n}``.
        """
        return self.run(api_calls.rate_many(task, ratings, source))

    def set_scale(self, task: str, scale: Sequence[str]) -> dict[str, Any]:
        """Sets ``task``'s rating scale, worst level first (``PUT /v1/tasks/{name}/scale``;
        the admin token where tokens are configured). Without one a task rates on
        ``bad, neutral, good``; a scale is set once, before the task's first rating.

        Returns:
            ``{task, scale, created_at, duplicate}`` (the same scale again is not an error).

        Raises:
            Conflict: the scale is set to other levels already (``scale-conflict``).
            NotFound: no such task.
            ValidationError: fewer than 2 levels, or a level twice.
        """
        return self.run(api_calls.set_scale(task, scale))

    # -- active queries --------------------------------------------------------------------------
    def queries(
        self,
        task: str,
        kind: str = "return",
        n: int = 10,
        *,
        strategy: str = "disagreement",
        model: str | None = None,
        seed: int | None = None,
    ) -> QueryResult:
        """The stored episodes of ``task`` (or pairs of them) most worth labelling next
        (``GET /v1/queries``): by default those its served ensemble disagrees on most, kept
        apart so that the n are not n near-copies.

        Args:
            task: the task.
            kind: the label to ask for: ``"return"``, ``"rating"`` (episodes without one) or
                ``"preference"`` (pairs not yet compared, no episode in two pairs).
            n: how many proposals, 1 to 100.
            strategy: ``"disagreement"`` (an ensemble's members' disagreement),
                ``"hedged"`` (half so, half drawn uniformly among the rest, in turn) or
                ``"random"`` (uniform, no model; scores None).
            model: the ensemble, ``<task>-ens-<arch>[@version]`` (default: the task's served
                ensemble, CSC first).
            seed: the seed of the draws (default: 0 for disagreement and hedged, a fresh one
                for random, answered as ``seed``).

        Returns:
            A :class:`~spectator.client.wire.QueryResult`: ``items`` (``episode_ids`` or
            ``pairs``), each with its score, and the ensemble that scored them.

        Raises:
            NotFound: no such task (or model).
            Conflict: strategy ``"disagreement"`` or ``"hedged"`` and no ensemble of the task
                is served (``no-ensemble``): serve one, or use strategy ``"random"``.
            ValidationError: a bad kind, strategy, n or seed, or a model that is not an
                ensemble of the task (``not-an-ensemble``).
        """
        return self.run(api_calls.queries(task, kind, n, strategy, model, seed))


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

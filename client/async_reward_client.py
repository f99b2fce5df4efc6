"""The asyncio client: :class:`AsyncRewardClient` and :class:`AsyncSession`.

The same calls, errors, retries and recovery as :class:`spectator.client.RewardClient`, over one
``httpx.AsyncClient``, for agents that already run an event loop or that step many
sessions concurrently. Both clients share their request bodies and bookkeeping
(``spectator.client.wire``, ``spectator.client.session_state``), so they cannot drift apart.

Example:
    >>> async def episode(observations):    # doctest: +SKIP
    ...     async with AsyncRewardClient("http://127.0.0.1:8000") as client:
    ...         async with await client.session("key-csc") as session:
    ...             return [(await session.step(obs)).reward for obs in observations]
"""

from __future__ import annotations

import asyncio
import logging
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
    error_from_response,
    transport_error,
)
from spectator.client.retry_policy import RetryPolicy
from spectator.client.session_state import SessionState, SessionView
from spectator.client.wire import (
    DEFAULT_TIMEOUT,
    F32,
    JSON_HEADERS,
    ModelInfo,
    ModelVersion,
    QueryResult,
    ScoredTrajectories,
    StepResult,
    VectorStepResult,
    as_observations,
    client_headers,
    dumps,
    resolve_url,
)

__all__ = ["AsyncRewardClient", "AsyncSession"]

log = logging.getLogger(__name__)

T = TypeVar("T")


class AsyncRewardClient:
    """An asyncio client of one Spectator reward server (arguments as :class:`RewardClient`).

    Example:
        >>> client = AsyncRewardClient(transport=httpx.MockTransport(
        ...     lambda request: httpx.Response(200, json={"models": [], "directory": "/m"})))
        >>> asyncio.run(client.models())
        []
    """

    def __init__(
        self,
        base_url: str | None = None,
        *,
        token: str | None = None,
        timeout: float | httpx.Timeout = DEFAULT_TIMEOUT,
        retries: int | RetryPolicy = 3,
        transport: httpx.AsyncBaseTransport | None = None,
        http_client: httpx.AsyncClient | None = None,
    ) -> None:
        self.retry = RetryPolicy.coerce(retries)
        headers = client_headers(token)
        if http_client is not None:
            self._http = http_client
            self._owns_http = False
            self._http.headers.update(headers)
            self.base_url = str(http_client.base_url).rstrip("/")
        else:
            self.base_url = resolve_url(base_url)
            self._http = httpx.AsyncClient(
                base_url=self.base_url, timeout=timeout, transport=transport, headers=headers
            )
            self._owns_http = True

    async def request(self, method: str, path: str, body: Any = None) -> Any:
        """One API call with retries: the decoded JSON answer, or a
        :mod:`spectator.client.errors` error."""
        content = dumps(body) if body is not None else None
        headers = JSON_HEADERS if body is not None else None
        attempt = 0
        while True:
            error: SpectatorError
            try:
                response = await self._http.request(method, path, content=content, headers=headers)
            except httpx.TransportError as exc:
                error = transport_error(method, path, self.base_url, exc)
            else:
                if response.is_success:
                    return response.json() if response.content else None
                error = error_from_response(response)
            if not self.retry.should_retry(error, attempt):
                raise error
            wait = self.retry.delay(attempt, error)
            log.debug("%s %s failed (%s); retry %d in %.3f s", method, path, error, attempt, wait)
            await asyncio.sleep(wait)
            attempt += 1

    async def aclose(self) -> None:
        """Closes the connections (not those of an ``http_client`` passed in)."""
        if self._owns_http:
            await self._http.aclose()

    async def __aenter__(self) -> AsyncRewardClient:
        return self

    async def __aexit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        await self.aclose()

    def __repr__(self) -> str:
        return f"AsyncRewardClient({self.base_url!r})"

    async def run(self, plan: api_calls.Plan[T]) -> T:
        """Runs one of :mod:`spectator.client.api_calls`' plans with this client's requests."""
        return await api_calls.arun(plan, self.request)

    async def ready(self) -> bool:
        """Whether the server has loaded its models (``GET /readyz`` answers 200)."""
        return await self.run(api_calls.ready())

    async def models(self) -> list[ModelInfo]:
        """Every served model (``GET /v1/models``)."""
        return await self.run(api_calls.models())

    async def model(self, model: str, *, version: int | None = None) -> ModelVersion:
        """One model version's details (the latest unless pinned)."""
        return await self.run(api_calls.model(model, version))

    async def create_session(
        self, model: str, *, version: int | None = None, record: bool = False
    ) -> dict[str, Any]:
        """``POST /v1/sessions``: the server's answer as it is."""
        return await self.run(api_calls.create_session(model, version, record))

    async def session(
        self,
        model: str,
        *,
        version: int | None = None,
        record: bool = False,
        recover: bool = True,
    ) -> AsyncSession:
        """Starts an episode on ``model`` (see :meth:`RewardClient.session`)."""
        created = await self.create_session(model, version=version, record=record)
        return AsyncSession(self, SessionState.from_created(created, keep_history=recover))

    async def step_vector(
        self, sessions: Sequence[AsyncSession], observations: ArrayLike
    ) -> VectorStepResult:
        """One step for each session in one ``POST /v1/steps`` (see
        :meth:`RewardClient.step_vector`)."""
        x = np.asarray(observations, dtype=np.float32)
        states = [s.state for s in sessions]
        data = await self.request("POST", "/v1/steps", api_calls.vector_body(states, x))
        return await self.run(api_calls.vector_steps(states, x, data))

    async def rewards(
        self, model: str, trajectories: Sequence[ArrayLike], *, version: int | None = None
    ) -> ScoredTrajectories:
        """Scores whole trajectories without a session (``POST /v1/rewards``)."""
        return await self.run(api_calls.rewards(model, trajectories, version))

    async def label(
        self,
        model: str,
        observations: ArrayLike,
        ret: float,
        episode_id: str | None = None,
        *,
        source: str | None = None,
    ) -> dict[str, Any]:
        """Stores a trajectory and its return as a label (see :meth:`RewardClient.label`)."""
        return await self.run(api_calls.label(model, observations, ret, episode_id, source))

    async def label_stats(self) -> dict[str, Any]:
        """``GET /v1/labels/stats``."""
        return await self.run(api_calls.label_stats())

    async def create_task(
        self,
        name: str,
        obs_dim: int,
        *,
        obs_names: Sequence[str] | None = None,
        description: str | None = None,
    ) -> dict[str, Any]:
        """Creates a user task (``POST /v1/tasks``; see :meth:`RewardClient.create_task`).

        Args:
            name: the task's name, ``^[a-z][a-z0-9_]{0,63}$``, not a built-in task's.
            obs_dim: D, the length of one observation (1..4096).
            obs_names: D unique names of the observation's dimensions.
            description: free text (at most 2000 characters).

        Returns:
            The task object.
        """
        return await self.run(api_calls.create_task(name, obs_dim, obs_names, description))

    async def tasks(self) -> list[dict[str, Any]]:
        """Every task (``GET /v1/tasks``), built-in first.

        Returns:
            Task objects.
        """
        return await self.run(api_calls.tasks())

    async def task(self, name: str) -> dict[str, Any]:
        """One task (``GET /v1/tasks/{name}``; see :meth:`RewardClient.task`).

        Args:
            name: the task's name.

        Returns:
            The task object with its counts.
        """
        return await self.run(api_calls.task(name))

    async def add_episodes(
        self,
        task: str,
        episodes: Sequence[ArrayLike | Mapping[str, Any]],
        *,
        source: str = "api",
    ) -> list[dict[str, Any]]:
        """Stores unlabelled episodes of ``task`` (``POST /v1/episodes``, batches of at most
        1000; see :meth:`RewardClient.add_episodes`).

        Args:
            task: the task's name.
            episodes: (T, D) arrays, or dicts ``{observations, episode_id?, source?}``.
            source: where the episodes come from.

        Returns:
            One result or problem object per episode, in order.
        """
        return await self.run(api_calls.add_episodes(task, episodes, source))

    async def label_task(
        self,
        task: str,
        observations: ArrayLike,
        ret: float,
        *,
        episode_id: str | None = None,
        source: str = "api",
    ) -> dict[str, Any]:
        """Stores an episode of ``task`` and its return (``POST /v1/labels``; see
        :meth:`RewardClient.label_task`).

        Args:
            task: the task's name.
            observations: the episode, (T, D).
            ret: its return.
            episode_id: its id (made up when none is given).
            source: where the label comes from.

        Returns:
            The stored label.
        """
        return await self.run(api_calls.label_task(task, observations, ret, episode_id, source))

    async def label_episode(
        self, episode_id: str, ret: float, *, source: str = "api"
    ) -> dict[str, Any]:
        """Labels an episode stored earlier (``POST /v1/labels``; see
        :meth:`RewardClient.label_episode`).

        Args:
            episode_id: the stored episode's id.
            ret: its return.
            source: where the label comes from.

        Returns:
            The stored label.
        """
        return await self.run(api_calls.label_episode(episode_id, ret, source))

    async def label_batch(self, items: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
        """Many labels in batch calls (``POST /v1/labels {"labels": [...]}``; see
        :meth:`RewardClient.label_batch`).

        Args:
            items: label dicts of the model, task or episode form.

        Returns:
            ``{"items": [result or problem object, ...], "errors": n}``.
        """
        return await self.run(api_calls.label_batch(items))

    async def prefer(
        self,
        task: str,
        a: api_calls.Episode,
        b: api_calls.Episode,
        preferred: str,
        *,
        source: str | None = None,
        preference_id: str | None = None,
    ) -> dict[str, Any]:
        """:meth:`RewardClient.prefer`, awaited."""
        return await self.run(api_calls.prefer(task, a, b, preferred, source, preference_id))

    async def prefer_many(
        self,
        task: str,
        preferences: Sequence[Mapping[str, Any] | Sequence[Any]],
        *,
        source: str | None = None,
    ) -> dict[str, Any]:
        """:meth:`RewardClient.prefer_many`, awaited."""
        return await self.run(api_calls.prefer_many(task, preferences, source))

    async def rate(
        self,
        task: str,
        episode: api_calls.Episode,
        rating: str | int,
        *,
        source: str | None = None,
    ) -> dict[str, Any]:
        """:meth:`RewardClient.rate`, awaited."""
        return await self.run(api_calls.rate(task, episode, rating, source))

    async def rate_many(
        self,
        task: str,
        ratings: Sequence[Mapping[str, Any] | Sequence[Any]],
        *,
        source: str | None = None,
    ) -> dict[str, Any]:
        """:meth:`RewardClient.rate_many`, awaited."""
        return await self.run(api_calls.rate_many(task, ratings, source))

    async def set_scale(self, task: str, scale: Sequence[str]) -> dict[str, Any]:
        """:meth:`RewardClient.set_scale`, awaited."""
        return await self.run(api_calls.set_scale(task, scale))

    async def queries(
        self,
        task: str,
        kind: str = "return",
        n: int = 10,
        *,
        strategy: str = "disagreement",
        model: str | None = None,
        seed: int | None = None,
    ) -> QueryResult:
        """:meth:`RewardClient.queries`, awaited."""
        return await self.run(api_calls.queries(task, kind, n, strategy, model, seed))


class AsyncSession(SessionView):
    """One episode streamed through the server; made by :meth:`AsyncRewardClient.session`."""

    def __init__(self, client: AsyncRewardClient, state: SessionState) -> None:
        self.client = client
        self.state = state

    async def step(self, observations: ArrayLike) -> StepResult:
        """Advances by one observation (D,) or several consecutive ones (n, D)."""
        return await self.client.run(api_calls.step(self.state, as_observations(observations)))

    async def recover(self, x: F32, cause: APIError) -> StepResult:
        """Replays the episode and x (n, D) into a new session on the same model version."""
        return await self.client.run(api_calls.replay(self.state, x, cause))

    async def label(
        self, ret: float, *, episode_id: str | None = None, source: str | None = None
    ) -> dict[str, Any]:
        """Labels this episode (created with ``record=True``) with its return."""
        return await self.client.run(api_calls.label_session(self.state, ret, episode_id, source))

    async def close(self) -> dict[str, Any] | None:
        """Ends the episode: its summary, or None if the server no longer had it."""
        return await self.client.run(api_calls.close_session(self.state))

    async def __aenter__(self) -> AsyncSession:
        return self

    async def __aexit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        await self.close()

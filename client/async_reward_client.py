"""The asyncio client: :class:`AsyncRewardClient` and :class:`AsyncSession`.

The same calls, errors, retries and recovery as :class:`client.RewardClient`, over one
``httpx.AsyncClient``, for agents that already run an event loop or that step many
sessions concurrently. Both clients share their request bodies and bookkeeping
(``client.wire``, ``client.session_state``), so they cannot drift apart.

Example:
    >>> async def episode(observations):    # doctest: +SKIP
    ...     async with AsyncRewardClient("http://127.0.0.1:8000") as client:
    ...         async with await client.session("key-csc") as session:
    ...             return [(await session.step(obs)).reward for obs in observations]
"""

from __future__ import annotations

import asyncio
import logging
import uuid
from collections.abc import Sequence
from types import TracebackType
from typing import Any

import httpx
import numpy as np
from numpy.typing import ArrayLike

from client.errors import (
    SESSION_LOST,
    APIError,
    RequestTimeout,
    SpectatorError,
    TransportError,
    error_from_problem,
    error_from_response,
)
from client.pending_call import VectorStepResult
from client.retry_policy import RetryPolicy
from client.reward_client import DEFAULT_TIMEOUT, model_path, split_ref
from client.session import REPLAY_CHUNK
from client.session_state import SessionState
from client.wire import (
    F32,
    JSON_HEADERS,
    ModelInfo,
    ModelVersion,
    ScoredTrajectories,
    StepResult,
    as_observations,
    as_rows,
    as_trajectory,
    dumps,
    parse_cell,
    parse_model_version,
    parse_scored,
    resolve_token,
    resolve_url,
)

__all__ = ["AsyncRewardClient", "AsyncSession"]

log = logging.getLogger(__name__)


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
        headers = {"user-agent": "spectator-client"}
        token = resolve_token(token)
        if token:
            headers["authorization"] = f"Bearer {token}"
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
        """One API call with retries: the decoded JSON answer, or a :mod:`client.errors` error."""
        content = dumps(body) if body is not None else None
        headers = JSON_HEADERS if body is not None else None
        attempt = 0
        while True:
            error: SpectatorError
            try:
                response = await self._http.request(method, path, content=content, headers=headers)
            except httpx.TimeoutException as exc:
                error = RequestTimeout(
                    f"{method} {path}: no answer from {self.base_url} within the timeout ({exc!r})",
                    method=method,
                    url=self.base_url + path,
                )
            except httpx.TransportError as exc:
                error = TransportError(
                    f"{method} {path}: cannot reach {self.base_url} ({exc!r}); is the server "
                    "running (spectator serve)?",
                    method=method,
                    url=self.base_url + path,
                )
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

    async def ready(self) -> bool:
        """Whether the server has loaded its models (``GET /readyz`` answers 200)."""
        try:
            await self.request("GET", "/readyz")
        except SpectatorError:
            return False
        return True

    async def models(self) -> list[ModelInfo]:
        """Every served model (``GET /v1/models``)."""
        data = await self.request("GET", "/v1/models")
        return [ModelInfo.from_json(m) for m in data["models"]]

    async def model(self, model: str, *, version: int | None = None) -> ModelVersion:
        """One model version's details (the latest unless pinned)."""
        name, version = split_ref(model, version)
        return parse_model_version(await self.request("GET", model_path(name, version)), version)

    async def create_session(
        self, model: str, *, version: int | None = None, record: bool = False
    ) -> dict[str, Any]:
        """``POST /v1/sessions``: the server's answer as it is."""
        name, version = split_ref(model, version)
        body: dict[str, Any] = {"model": name, "record": record}
        if version is not None:
            body["version"] = version
        created: dict[str, Any] = await self.request("POST", "/v1/sessions", body)
        return created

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
        if x.ndim != 2 or x.shape[0] != len(sessions):
            raise ValueError(f"expected observations of shape ({len(sessions)}, D), got {x.shape}")
        items = [
            {"session_id": s.state.session_id, "t": s.state.t, "observation": row}
            for s, row in zip(sessions, x.tolist(), strict=True)
        ]
        data = await self.request("POST", "/v1/steps", {"items": items})
        hidden_size = sessions[0].state.hidden_size if sessions else 0
        steps: list[StepResult] = []
        failed: APIError | None = None
        for i, (session, answer) in enumerate(zip(sessions, data["items"], strict=True)):
            obs = x[i : i + 1]
            problem = answer.get("error")
            if problem is None:
                one = {
                    "rewards": [answer["reward"]],
                    "hidden": [answer["hidden"]],
                    "cell": answer.get("cell"),
                }
                result = session.state.advance(obs, one | {"t": answer["t"]})
            else:
                error = error_from_problem(int(problem.get("status", 500)), problem)
                if not (isinstance(error, SESSION_LOST) and session.state.can_recover()):
                    failed = failed or error
                    continue
                result = await session.recover(obs, error)
            steps.append(result)
        if failed is not None:
            raise failed
        return VectorStepResult.from_steps(steps, hidden_size)

    async def rewards(
        self, model: str, trajectories: Sequence[ArrayLike], *, version: int | None = None
    ) -> ScoredTrajectories:
        """Scores whole trajectories without a session (``POST /v1/rewards``)."""
        name, version = split_ref(model, version)
        arrays = [as_trajectory(t) for t in trajectories]
        body: dict[str, Any] = {"model": name, "trajectories": [a.tolist() for a in arrays]}
        if version is not None:
            body["version"] = version
        data = await self.request("POST", "/v1/rewards", body)
        return parse_scored(data, [len(a) for a in arrays])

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
        body: dict[str, Any] = {
            "model": model,
            "observations": as_observations(observations).tolist(),
            "return": float(ret),
            "episode_id": episode_id if episode_id is not None else uuid.uuid4().hex,
        }
        if source is not None:
            body["source"] = source
        answer: dict[str, Any] = await self.request("POST", "/v1/labels", body)
        return answer

    async def label_stats(self) -> dict[str, Any]:
        """``GET /v1/labels/stats``."""
        stats: dict[str, Any] = await self.request("GET", "/v1/labels/stats")
        return stats


class AsyncSession:
    """One episode streamed through the server; made by :meth:`AsyncRewardClient.session`."""

    def __init__(self, client: AsyncRewardClient, state: SessionState) -> None:
        self.client = client
        self.state = state

    @property
    def id(self) -> str:
        return self.state.session_id

    @property
    def model(self) -> str:
        return self.state.model

    @property
    def version(self) -> int:
        return self.state.version

    @property
    def t(self) -> int:
        """The next step index."""
        return self.state.t

    @property
    def h0(self) -> F32:
        """The learnt initial hidden state (H,)."""
        return self.state.h0

    async def step(self, observations: ArrayLike) -> StepResult:
        """Advances by one observation (D,) or several consecutive ones (n, D)."""
        x = as_observations(observations)
        try:
            data = await self.client.request(
                "POST", self.state.path + "/steps", self.state.step_body(x)
            )
        except SESSION_LOST as exc:
            if not self.state.can_recover():
                raise
            return await self.recover(x, exc)
        return self.state.advance(x, data)

    async def recover(self, x: F32, cause: APIError) -> StepResult:
        """Replays the episode and x (n, D) into a new session on the same model version."""
        log.warning("session %s lost (%s): replaying %d steps", self.id, cause.type, self.t)
        for attempt in range(3):
            created = await self.client.create_session(
                self.model, version=self.version, record=self.state.record
            )
            history_len = self.state.t
            self.state.rebind(created)
            rewards: list[F32] = []
            hidden: list[F32] = []
            cell: F32 | None = None
            try:
                for t, chunk in self.state.replay_plan(x, REPLAY_CHUNK):
                    data = await self.client.request(
                        "POST",
                        self.state.path + "/steps",
                        {"t": t, "observations": chunk.tolist()},
                    )
                    rewards.append(np.asarray(data["rewards"], np.float32).reshape(-1))
                    hidden.append(as_rows(data["hidden"], chunk.shape[0]))
                    cell = parse_cell(data.get("cell"), hidden[-1].shape[1])
            except SESSION_LOST:
                self.state.t = history_len
                if attempt == 2:
                    raise
                continue
            return self.state.finish_replay(
                x, np.concatenate(rewards), np.concatenate(hidden), cell
            )
        raise AssertionError("unreachable")

    async def label(
        self, ret: float, *, episode_id: str | None = None, source: str | None = None
    ) -> dict[str, Any]:
        """Labels this episode (created with ``record=True``) with its return."""
        body: dict[str, Any] = {"return": float(ret)}
        if episode_id is not None:
            body["episode_id"] = episode_id
        if source is not None:
            body["source"] = source
        answer: dict[str, Any] = await self.client.request("POST", self.state.path + "/label", body)
        return answer

    async def close(self) -> dict[str, Any] | None:
        """Ends the episode: its summary, or None if the server no longer had it."""
        if self.state.closed:
            return None
        self.state.closed = True
        try:
            summary: dict[str, Any] = await self.client.request("DELETE", self.state.path)
        except SESSION_LOST:
            return None
        return summary

    async def __aenter__(self) -> AsyncSession:
        return self

    async def __aexit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        await self.close()

    def __repr__(self) -> str:
        return f"AsyncSession({self.id!r}, {self.model}@{self.version}, t={self.t})"

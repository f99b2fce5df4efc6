"""The API's bodies as Python values: what the sync and async clients share.

Holds the results the clients return (:class:`ModelInfo`, :class:`ModelVersion`,
:class:`StepResult`, :class:`ScoredTrajectories`), the functions that build request bodies
and read responses, :func:`resolve_url` / :func:`resolve_token` (``SPECTATOR_URL``,
``SPECTATOR_TOKEN``) and the default timeout. No I/O happens here.

An ensemble checkpoint's answers carry the members' spread: ``reward_std`` per step (and
``return_std`` per trajectory from ``POST /v1/rewards``), read into the results' fields of
those names; they are None for a single model, whose answers have no such fields.

Observations travel as JSON numbers. A float32 observation is sent as the exact decimal of
its float32 value and the server answers float32 rewards as their shortest round-trip
decimals, so values read back into float32 are the server's bit for bit.

Example:
    >>> step = parse_step({"rewards": [0.5], "hidden": [[0.1, 0.2]], "t": 1}, 0, 1)
    >>> step.rewards.dtype, step.hidden.shape, step.t
    (dtype('float32'), (1, 2), 1)
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Literal, cast

import httpx
import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "DEFAULT_TIMEOUT",
    "DEFAULT_URL",
    "F32",
    "JSON_HEADERS",
    "OBSERVE_CHOICES",
    "EpisodeProposal",
    "ModelInfo",
    "ModelVersion",
    "Observe",
    "PairProposal",
    "QueryResult",
    "ScoredTrajectories",
    "StepResult",
    "VectorStepResult",
    "as_observations",
    "as_rows",
    "as_trajectory",
    "check_observe",
    "client_headers",
    "dumps",
    "observed_state",
    "parse_cell",
    "parse_model_version",
    "parse_queries",
    "parse_scored",
    "parse_std",
    "parse_step",
    "resolve_token",
    "resolve_url",
]

F32 = NDArray[np.float32]
DEFAULT_URL = "http://127.0.0.1:8000"
#: 5 s to connect, 30 s for everything else (a large ``/v1/rewards`` call takes seconds).
DEFAULT_TIMEOUT = httpx.Timeout(30.0, connect=5.0)
#: What a wrapper appends to the observation: ``"h"``, the LSTM's h (the paper's choice);
#: ``"hc"``, h and the cell state c: the model's whole recurrent state, given which its next
#: reward depends on the next state alone (except the Embedding Space LSTM's, which also
#: subtracts its previous cumulative output); or ``"htc"``, h and tanh(c): the same
#: information (tanh is one-to-one), bounded in (-1, 1) like h, where c itself grows without
#: bound while a model counts (the agent's Q-network then meets inputs far outside what it
#: was trained on: docs/paper/rl.md).
Observe = Literal["h", "hc", "htc"]
OBSERVE_CHOICES: tuple[str, ...] = ("h", "hc", "htc")
JSON_HEADERS = {"content-type": "application/json"}


def resolve_url(url: str | None) -> str:
    """``url`` if given, else ``$SPECTATOR_URL``, else ``http://127.0.0.1:8000``."""
    chosen = url or os.environ.get("SPECTATOR_URL") or DEFAULT_URL
    return chosen.rstrip("/")


def resolve_token(token: str | None) -> str | None:
    """``token`` if given, else ``$SPECTATOR_TOKEN`` (unset: no token)."""
    return token if token is not None else (os.environ.get("SPECTATOR_TOKEN") or None)


def client_headers(token: str | None) -> dict[str, str]:
    """The headers every request of a client carries: its user agent and, with a token
    (``token`` or ``$SPECTATOR_TOKEN``), the bearer authorisation."""
    headers = {"user-agent": "spectator-client"}
    token = resolve_token(token)
    if token:
        headers["authorization"] = f"Bearer {token}"
    return headers


def dumps(body: Any) -> bytes:
    """A request body as compact JSON."""
    return json.dumps(body, separators=(",", ":")).encode()


def as_observations(observations: ArrayLike) -> F32:
    """One observation (D,) or several (n, D) as float32 (n, D)."""
    x = np.asarray(observations, dtype=np.float32)
    if x.ndim == 1:
        x = x[None, :]
    if x.ndim != 2:
        raise ValueError(f"expected one observation (D,) or several (n, D), got shape {x.shape}")
    return x


def as_trajectory(trajectory: ArrayLike) -> F32:
    """A whole trajectory as float32 (T, D); an empty one as (0, 0)."""
    x = np.asarray(trajectory, dtype=np.float32)
    if x.size == 0:
        return np.zeros((0, x.shape[-1] if x.ndim == 2 else 0), np.float32)
    if x.ndim != 2:
        raise ValueError(f"expected a trajectory of shape (T, D), got shape {x.shape}")
    return x


def as_rows(values: Any, n: int) -> F32:
    """JSON rows as float32 (n, H), H = 0 included (``[[], []]``, or ``[]`` for n = 0)."""
    x = np.asarray(values, dtype=np.float32)
    if x.ndim != 2:
        x = x.reshape(n, -1) if x.size else np.zeros((n, 0), np.float32)
    if x.shape[0] != n:
        raise ValueError(f"expected {n} rows from the server, got {x.shape[0]}")
    return x


@dataclass(frozen=True)
class ModelInfo:
    """One served model, as ``GET /v1/models`` lists it; ``members`` is K for an ensemble
    checkpoint (whose answers carry ``reward_std``) and 1 for a single model."""

    name: str
    task: str
    arch: str
    latest: int
    versions: tuple[int, ...]
    obs_dim: int
    obs_names: tuple[str, ...]
    hidden_size: int
    metrics: dict[str, Any] = field(default_factory=dict)
    members: int = 1

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> ModelInfo:
        return cls(
            name=str(data["name"]),
            task=str(data["task"]),
            arch=str(data["arch"]),
            latest=int(data["latest"]),
            versions=tuple(int(v) for v in data["versions"]),
            obs_dim=int(data["obs_dim"]),
            obs_names=tuple(str(n) for n in data["obs_names"]),
            hidden_size=int(data["hidden_size"]),
            metrics=dict(data.get("metrics") or {}),
            members=int(data.get("members", 1)),
        )


@dataclass(frozen=True)
class ModelVersion:
    """One version of a model, as ``GET /v1/models/{name}`` details it.

    Attributes:
        h0: the learnt initial hidden state (H,), float32: the hidden part of the first
            observation of every episode.
        details: everything the server said about this version.
        members: K for an ensemble checkpoint, 1 for a single model (and from a server
            older than the API's ``members`` field).
    """

    name: str
    version: int
    obs_dim: int
    obs_names: tuple[str, ...]
    hidden_size: int
    h0: F32
    details: dict[str, Any] = field(default_factory=dict, repr=False)
    c0: F32 | None = None
    members: int = 1

    def initial_state(self, observe: Observe) -> F32:
        """What the first observation of an episode appends: h0, or h0 and c0."""
        return observed_state(self.h0, self.c0, observe)

    def state_size(self, observe: Observe) -> int:
        """How many dimensions a wrapper appends: H, or 2H where ``observe`` includes c."""
        return self.hidden_size * (1 if check_observe(observe) == "h" else 2)


def parse_model_version(data: dict[str, Any], version: int | None) -> ModelVersion:
    """The pinned ``version`` (or the latest) of a ``GET /v1/models/{name}`` answer."""
    versions = {int(v["version"]): v for v in data["versions"]}
    chosen = versions[version if version is not None else max(versions)]
    return ModelVersion(
        name=str(data["name"]),
        version=int(chosen["version"]),
        obs_dim=int(chosen["obs_dim"]),
        obs_names=tuple(str(n) for n in chosen["obs_names"]),
        hidden_size=int(chosen["hidden_size"]),
        h0=np.asarray(chosen["h0"], dtype=np.float32).reshape(int(chosen["hidden_size"])),
        details=dict(chosen),
        c0=parse_cell(chosen.get("c0"), int(chosen["hidden_size"])),
        members=int(chosen.get("members", 1)),
    )


def check_observe(observe: str) -> Observe:
    """``observe`` if it is one of :data:`OBSERVE_CHOICES`; else a ``ValueError``."""
    if observe not in OBSERVE_CHOICES:
        raise ValueError(f"observe must be one of {', '.join(OBSERVE_CHOICES)}, got {observe!r}")
    return cast(Observe, observe)


def parse_cell(value: Any, hidden_size: int) -> F32 | None:
    """A ``cell`` (or ``c0``) field as float32 (H,); None where the server sent none."""
    if value is None:
        return None
    return np.asarray(value, dtype=np.float32).reshape(hidden_size)


def observed_state(h: F32, c: F32 | None, observe: Observe) -> F32:
    """What a wrapper appends for h (..., H) and c (..., H): h for ``"h"``, [h ; c] for
    ``"hc"``, [h ; tanh(c)] for ``"htc"``.

    Raises ``ValueError`` for ``"hc"`` and ``"htc"`` when the server sent no cell state (a
    server older than the ``cell`` field).
    """
    observe = check_observe(observe)
    if observe == "h":
        return h
    if c is None:
        raise ValueError(
            f"observe={observe!r} needs the LSTM cell state, and this server sends none (it "
            "predates the API's cell field): upgrade the server, or observe='h'"
        )
    cell = np.tanh(c) if observe == "htc" else c
    return np.concatenate([h, cell], axis=-1).astype(np.float32, copy=False)


@dataclass(frozen=True)
class StepResult:
    """The answer to n consecutive steps of one session.

    Attributes:
        rewards: one reward per observation (n,), float32.
        hidden: h after each step (n, H), float32 (H = 0 for the Instance Space NN).
        t: the session's next step index.
        replayed: the server answered a repeat of the last request (a retry that had
            already landed) or the client rebuilt the session by replaying the episode.
        cell: the LSTM cell state c after the last step (H,); None from a server older
            than the API's ``cell`` field.
        reward_std: an ensemble's members' std of each reward (n,), float32; None for a
            single model.
    """

    rewards: F32
    hidden: F32
    t: int
    replayed: bool = False
    cell: F32 | None = None
    reward_std: F32 | None = None

    @property
    def reward(self) -> float:
        """The last step's reward."""
        return float(self.rewards[-1])

    @property
    def h(self) -> F32:
        """The hidden state after the last step (H,)."""
        last: F32 = self.hidden[-1]
        return last


def parse_step(data: dict[str, Any], t: int, n: int, replayed: bool = False) -> StepResult:
    """A steps answer for n observations sent at index t (checks that t advanced by n)."""
    rewards = np.asarray(data["rewards"], dtype=np.float32).reshape(n)
    hidden = as_rows(data["hidden"], n)
    next_t = int(data["t"])
    if next_t != t + n:
        raise ValueError(f"the server answered t = {next_t} for {n} steps sent at t = {t}")
    cell = parse_cell(data.get("cell"), hidden.shape[1])
    return StepResult(rewards, hidden, next_t, replayed, cell, parse_std(data, n))


def parse_std(data: dict[str, Any], n: int) -> F32 | None:
    """An answer's ``reward_std`` as float32 (n,); None where it has none (a single model)."""
    value = data.get("reward_std")
    if value is None:
        return None
    return np.asarray(value, dtype=np.float32).reshape(n)


@dataclass(frozen=True)
class ScoredTrajectories:
    """``POST /v1/rewards``: whole trajectories scored from the learnt initial state.

    Attributes:
        rewards: per trajectory, its rewards (T_i,).
        returns: one predicted return per trajectory (B,).
        hidden: per trajectory, h after each step (T_i, H).
        reward_std: an ensemble's: per trajectory, the members' std of each reward (T_i,);
            None for a single model.
        return_std: an ensemble's: the members' std of each return (B,); None for a single
            model.
    """

    model: str
    version: int
    rewards: list[F32]
    returns: F32
    hidden: list[F32]
    reward_std: list[F32] | None = None
    return_std: F32 | None = None


def parse_scored(data: dict[str, Any], lengths: Sequence[int]) -> ScoredTrajectories:
    rewards = [
        np.asarray(r, dtype=np.float32).reshape(n)
        for r, n in zip(data["rewards"], lengths, strict=True)
    ]
    hidden = [as_rows(h, n) for h, n in zip(data["hidden"], lengths, strict=True)]
    reward_std = None
    if data.get("reward_std") is not None:
        reward_std = [
            np.asarray(s, dtype=np.float32).reshape(n)
            for s, n in zip(data["reward_std"], lengths, strict=True)
        ]
    return_std = None
    if data.get("return_std") is not None:
        return_std = np.asarray(data["return_std"], dtype=np.float32).reshape(len(lengths))
    return ScoredTrajectories(
        model=str(data["model"]),
        version=int(data["version"]),
        rewards=rewards,
        returns=np.asarray(data["returns"], dtype=np.float32),
        hidden=hidden,
        reward_std=reward_std,
        return_std=return_std,
    )


@dataclass(frozen=True)
class EpisodeProposal:
    """A stored episode to label (``GET /v1/queries``, kind return or rating); ``score``: the
    ensemble members' std of its predicted return, None for strategy random."""

    episode_id: str
    score: float | None


@dataclass(frozen=True)
class PairProposal:
    """Two stored episodes to compare (``GET /v1/queries``, kind preference); ``score``: the
    members' std of the probability that a ≻ b, None for strategy random."""

    a: str
    b: str
    score: float | None


@dataclass(frozen=True)
class QueryResult:
    """``GET /v1/queries``: what to label next, the most worth it first.

    Attributes:
        items: :class:`EpisodeProposal` for kinds return and rating, :class:`PairProposal`
            for preference (no episode in two pairs).
        model, version: the ensemble that scored them (None for strategy random).
        seed: the seed of the draws; the same seed repeats a random draw.
        candidates: the episodes (pairs) considered; unlabelled: all those without a label
            of the kind (pairs not yet compared).
    """

    task: str
    kind: str
    strategy: str
    model: str | None
    version: int | None
    seed: int
    candidates: int
    unlabelled: int
    items: tuple[EpisodeProposal, ...] | tuple[PairProposal, ...]

    @property
    def episode_ids(self) -> list[str]:
        """The proposed episodes' ids, in order (kinds return and rating)."""
        return [p.episode_id for p in self.items if isinstance(p, EpisodeProposal)]

    @property
    def pairs(self) -> list[tuple[str, str]]:
        """The proposed pairs ``(a, b)``, in order (kind preference)."""
        return [(p.a, p.b) for p in self.items if isinstance(p, PairProposal)]


def _score(value: Any) -> float | None:
    return None if value is None else float(value)


def parse_queries(data: dict[str, Any]) -> QueryResult:
    """A ``GET /v1/queries`` answer.

    Example:
        >>> parse_queries({"task": "key", "kind": "return", "strategy": "random", "model": None,
        ...     "version": None, "seed": 7, "candidates": 3, "unlabelled": 3,
        ...     "items": [{"episode_id": "e2", "score": None}]}).episode_ids
        ['e2']
    """
    items: tuple[EpisodeProposal, ...] | tuple[PairProposal, ...]
    if data["kind"] == "preference":
        items = tuple(
            PairProposal(str(i["a"]), str(i["b"]), _score(i.get("score"))) for i in data["items"]
        )
    else:
        items = tuple(
            EpisodeProposal(str(i["episode_id"]), _score(i.get("score"))) for i in data["items"]
        )
    version = data.get("version")
    return QueryResult(
        task=str(data["task"]),
        kind=str(data["kind"]),
        strategy=str(data["strategy"]),
        model=None if data.get("model") is None else str(data["model"]),
        version=None if version is None else int(version),
        seed=int(data["seed"]),
        candidates=int(data["candidates"]),
        unlabelled=int(data["unlabelled"]),
        items=items,
    )


class VectorStepResult:
    """The answer to one ``POST /v1/steps``: rewards (B,), hidden states (B, H), cell
    states (B, H) and, for an ensemble, the members' std of each reward (B,); ``cell`` is
    None from a server older than the API's ``cell`` field, ``reward_std`` for a single
    model."""

    __slots__ = ("cell", "hidden", "reward_std", "rewards")

    def __init__(
        self, rewards: F32, hidden: F32, cell: F32 | None = None, reward_std: F32 | None = None
    ) -> None:
        self.rewards = rewards
        self.hidden = hidden
        self.cell = cell
        self.reward_std = reward_std

    @classmethod
    def from_steps(cls, steps: list[StepResult], hidden_size: int) -> VectorStepResult:
        """Joins B one-step answers, one per session; ``cell`` (``reward_std``) is None if
        any lacks it."""
        shape = (len(steps), hidden_size)
        rewards = np.array([s.rewards[0] for s in steps], np.float32)
        hidden = np.array([s.hidden[0] for s in steps], np.float32).reshape(shape)
        stds = [s.reward_std for s in steps]
        reward_std = None
        if steps and all(s is not None for s in stds):
            reward_std = np.array([s[0] for s in stds if s is not None], np.float32)
        cells = [s.cell for s in steps]
        if any(c is None for c in cells):
            return cls(rewards, hidden, None, reward_std)
        return cls(rewards, hidden, np.array(cells, np.float32).reshape(shape), reward_std)

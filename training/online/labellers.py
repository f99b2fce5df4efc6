"""Who labels the loop's queries: an oracle with a noise model, an HTTP callback, or people.

A :class:`Query` is one proposal of ``GET /v1/queries`` with the observations of its
episodes (one episode for a return or a rating, two for a preference). A labeller answers a
round of queries at once (:meth:`Labeller.answer`): one answer per query, ``None`` where it
declines (the loop then never asks that query again). Answers are a return (a float), a
preference (``"a"``, ``"b"`` or ``"tie"``) or a rating (a level's index, 0 = worst).

- :class:`OracleLabeller`: the task's true return (a built-in task's oracle, or any
  ``return_fn(observations) -> float``) through a noise model of the label form
  (:class:`ReturnNoise`: Gaussian, or the paper's permuted labels; :class:`PreferenceNoise`:
  Bradley–Terry; :class:`RatingNoise`: thresholds that jitter). Its noise is drawn from the
  seed of the query itself, so a query asked again after a restart gets the same answer.
- :class:`HTTPCallbackLabeller`: POSTs each query to a URL of the user's and takes the label
  from the answer (format in docs/guide/loop.md).
- :class:`PeopleLabeller`: asks nothing; labels arrive in the store from people (the
  ``/ui`` page, the API) and the loop counts them.
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Literal, Protocol

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "KINDS",
    "HTTPCallbackLabeller",
    "Kind",
    "Labeller",
    "LabellerUnavailableError",
    "OracleLabeller",
    "PeopleLabeller",
    "PreferenceNoise",
    "Query",
    "RatingNoise",
    "ReturnNoise",
    "builtin_return_fn",
    "parse_noise",
]

Kind = Literal["return", "preference", "rating"]
KINDS: tuple[Kind, ...] = ("return", "preference", "rating")
Answer = float | int | str | None


class LabellerUnavailableError(RuntimeError):
    """The labeller cannot answer now (a callback that does not answer); asked again later."""


@dataclass(frozen=True)
class Query:
    """One proposal to label: ``episode_ids`` (one, or the pair ``(a, b)``) and their
    observations (each (T, D), the states s_0 … s_{T-1} the episode scored)."""

    query_id: str
    kind: Kind
    task: str
    episode_ids: tuple[str, ...]
    observations: tuple[NDArray[np.float32], ...]


class Labeller(Protocol):
    """What the loop asks of a labeller."""

    #: The ``source`` the labels are stored with.
    source: str
    #: True for a labeller that answers nothing itself (labels arrive in the store).
    passive: bool

    def answer(self, queries: Sequence[Query]) -> list[Answer]:
        """One answer per query, in order (``None``: declined)."""
        ...


def _seed_of(seed: int, text: str) -> np.random.Generator:
    digest = hashlib.sha256(f"{seed}\0{text}".encode()).digest()
    return np.random.default_rng(int.from_bytes(digest[:8], "big"))


@dataclass(frozen=True)
class ReturnNoise:
    """Noise on return labels.

    ``gaussian``: the true return plus N(0, (sd + relative·|R|)²) (the rater of the retrain
    demonstration: sd 1, relative 0.05). ``permute``: each label of a round is, with
    probability ``p``, swapped with another label of the same round (Early et al. 2022,
    §4.4 permute a fraction of the labels among bags). ``none``: the true return.
    """

    kind: Literal["none", "gaussian", "permute"] = "none"
    sd: float = 1.0
    relative: float = 0.05
    p: float = 0.1


@dataclass(frozen=True)
class PreferenceNoise:
    """A Bradley–Terry rater: a ≻ b with probability σ((R_a − R_b) / temperature).
    Temperature 0 is the noiseless rater (``training.label_forms.noiseless_preferences``:
    the higher return wins, equal returns are a tie)."""

    temperature: float = 0.0


@dataclass(frozen=True)
class RatingNoise:
    """Ratings by thresholds on the return: the level is the number of thresholds below R,
    each threshold jittered by N(0, sd²) per rating (sd 0: fixed thresholds). ``thresholds``
    empty: the loop fixes them at the terciles of the true returns of its first round."""

    thresholds: tuple[float, ...] = ()
    sd: float = 0.0


def parse_noise(kind: Kind, text: str | None) -> ReturnNoise | PreferenceNoise | RatingNoise:
    """The noise model of ``kind`` from the command line's ``--noise`` text.

    Returns: ``none``, ``gaussian[:SD[,RELATIVE]]``, ``permute[:P]``. Preferences:
    ``none`` or ``bt:TEMPERATURE``. Ratings: ``none`` or ``jitter:SD``.

    Raises:
        ValueError: a text that is none of those, with what is accepted.
    """
    text = (text or "none").strip()
    name, _, args = text.partition(":")
    try:
        values = [float(v) for v in args.split(",")] if args else []
    except ValueError:
        raise ValueError(f"--noise {text!r}: the numbers after ':' must be numbers") from None
    if any(not math.isfinite(v) or v < 0 for v in values):
        raise ValueError(f"--noise {text!r}: the numbers must be finite and not negative")
    if kind == "return":
        if name == "none" and not values:
            return ReturnNoise()
        if name == "gaussian" and len(values) <= 2:
            sd, rel = (values + [1.0, 0.05][len(values) :])[:2]
            return ReturnNoise("gaussian", sd=sd, relative=rel)
        if name == "permute" and len(values) <= 1:
            p = values[0] if values else 0.1
            if p > 1:
                raise ValueError(f"--noise {text!r}: the probability must be at most 1")
            return ReturnNoise("permute", p=p)
        accepted = "none, gaussian[:SD[,RELATIVE]] or permute[:P]"
    elif kind == "preference":
        if name == "none" and not values:
            return PreferenceNoise()
        if name == "bt" and len(values) == 1:
            return PreferenceNoise(values[0])
        accepted = "none or bt:TEMPERATURE (Bradley-Terry, in return units)"
    else:
        if name == "none" and not values:
            return RatingNoise()
        if name == "jitter" and len(values) == 1:
            return RatingNoise(sd=values[0])
        accepted = "none or jitter:SD (threshold noise, in return units)"
    raise ValueError(f"--noise {text!r} for {kind} labels: use {accepted}")


def builtin_return_fn(task: str) -> Callable[[NDArray[np.float32]], float]:
    """The true return of a built-in task's episode: its oracle's rewards summed over the
    states s_0 … s_{T-1} (what ``OracleReward`` pays over the episode)."""
    from spectator.tasks import make_oracle

    oracle = make_oracle(task)
    return lambda observations: float(oracle.run(observations).returns)


class OracleLabeller:
    """Labels from a true return function through a noise model (module docstring).

    Args:
        return_fn: an episode's observations (T, D) → its true return.
        kind: the label form it gives.
        noise: the form's noise model (default: none).
        seed: the seed every query's noise is drawn from (with the query's id).
        source: the labels' ``source`` in the store.
    """

    passive = False

    def __init__(
        self,
        return_fn: Callable[[NDArray[np.float32]], float],
        kind: Kind = "return",
        noise: ReturnNoise | PreferenceNoise | RatingNoise | None = None,
        *,
        seed: int = 0,
        source: str = "oracle",
    ) -> None:
        expected = {"return": ReturnNoise, "preference": PreferenceNoise, "rating": RatingNoise}
        noise = noise if noise is not None else expected[kind]()
        if not isinstance(noise, expected[kind]):
            raise ValueError(
                f"{type(noise).__name__} is not a noise model of {kind} labels: use "
                f"{expected[kind].__name__}"
            )
        self.return_fn = return_fn
        self.kind = kind
        self.noise = noise
        self.seed = seed
        self.source = source
        self.thresholds: tuple[float, ...] = getattr(noise, "thresholds", ())

    def fix_thresholds(self, returns: Sequence[float]) -> tuple[float, ...]:
        """A rating labeller without thresholds takes the terciles of ``returns``."""
        if not self.thresholds:
            q = np.quantile(np.asarray(returns, np.float64), [1 / 3, 2 / 3])
            self.thresholds = (float(q[0]), float(q[1]))
        return self.thresholds

    def answer(self, queries: Sequence[Query]) -> list[Answer]:
        for q in queries:
            if q.kind != self.kind:
                raise ValueError(f"an oracle labeller of {self.kind} labels was asked a {q.kind}")
        true = [[self.return_fn(x) for x in q.observations] for q in queries]
        if self.kind == "return":
            return self._returns(queries, [r[0] for r in true])
        if self.kind == "preference":
            return [self._prefer(q, ra, rb) for q, (ra, rb) in zip(queries, true, strict=True)]
        if not self.thresholds:
            self.fix_thresholds([r[0] for r in true])
        return [self._rate(q, r[0]) for q, r in zip(queries, true, strict=True)]

    def _returns(self, queries: Sequence[Query], true: list[float]) -> list[Answer]:
        noise = self.noise
        assert isinstance(noise, ReturnNoise)
        out: list[Answer] = list(true)
        if noise.kind == "gaussian":
            for i, q in enumerate(queries):
                rng = _seed_of(self.seed, q.query_id)
                out[i] = true[i] + float(rng.normal(0.0, noise.sd + noise.relative * abs(true[i])))
        elif noise.kind == "permute" and len(queries) > 1:
            rng = _seed_of(self.seed, "\0".join(sorted(q.query_id for q in queries)))
            chosen = np.flatnonzero(rng.random(len(queries)) < noise.p)
            if chosen.size > 1:
                shuffled = rng.permutation(chosen)
                for i, j in zip(chosen.tolist(), shuffled.tolist(), strict=True):
                    out[i] = true[j]
        return out

    def _prefer(self, query: Query, ra: float, rb: float) -> str:
        noise = self.noise
        assert isinstance(noise, PreferenceNoise)
        if noise.temperature == 0:
            return "a" if ra > rb else "b" if rb > ra else "tie"
        p = 1.0 / (1.0 + math.exp(-max(-60.0, min(60.0, (ra - rb) / noise.temperature))))
        return "a" if _seed_of(self.seed, query.query_id).random() < p else "b"

    def _rate(self, query: Query, ret: float) -> int:
        noise = self.noise
        assert isinstance(noise, RatingNoise)
        theta = np.asarray(self.thresholds, np.float64)
        if noise.sd > 0:
            theta = theta + _seed_of(self.seed, query.query_id).normal(0.0, noise.sd, theta.size)
        return int(np.sum(np.sort(theta) < ret))


class HTTPCallbackLabeller:
    """Labels from a URL of the user's: one ``POST`` per query (format in docs/guide/loop.md).

    The body is ``{"query_id", "task", "kind", "episodes": [{"episode_id", "observations"}]}``
    (two episodes, ``a`` then ``b``, for a preference; ``"scale"`` too for a rating). The
    answer is JSON: ``{"return": 3.5}``, ``{"preferred": "a"|"b"|"tie"}``, ``{"rating":
    "good"}`` (a level's name or index), or ``{"skip": true}`` to decline. ``query_id`` is
    the idempotency key: a loop that died after sending may send the same query again.

    ``transport`` is an httpx transport to use (tests pass ``httpx.MockTransport``).

    Raises (from :meth:`answer`):
        LabellerUnavailableError: no answer, or a 5xx (asked again next round).
        ValueError: an answer that is not a label of the kind asked (names the query).
    """

    passive = False

    def __init__(
        self,
        url: str,
        *,
        source: str = "callback",
        timeout: float = 30.0,
        token: str | None = None,
        scale: Sequence[str] = ("bad", "neutral", "good"),
        transport: Any = None,
    ) -> None:
        if not url.startswith(("http://", "https://")):
            raise ValueError(f"--callback {url!r}: give an http:// or https:// URL")
        self.url = url
        self.source = source
        self.timeout = timeout
        self.token = token
        self.scale = tuple(scale)
        self.transport = transport  # an httpx transport (tests: httpx.MockTransport)

    def answer(self, queries: Sequence[Query]) -> list[Answer]:
        import httpx

        headers = {"Authorization": f"Bearer {self.token}"} if self.token else {}
        out: list[Answer] = []
        with httpx.Client(timeout=self.timeout, headers=headers, transport=self.transport) as http:
            for q in queries:
                body: dict[str, Any] = {
                    "query_id": q.query_id,
                    "task": q.task,
                    "kind": q.kind,
                    "episodes": [
                        {"episode_id": e, "observations": np.asarray(x).tolist()}
                        for e, x in zip(q.episode_ids, q.observations, strict=True)
                    ],
                }
                if q.kind == "rating":
                    body["scale"] = list(self.scale)
                try:
                    reply = http.post(self.url, json=body)
                except httpx.HTTPError as exc:
                    raise LabellerUnavailableError(f"{self.url} did not answer: {exc}") from None
                if reply.status_code >= 500:
                    raise LabellerUnavailableError(f"{self.url} answered {reply.status_code}")
                if reply.status_code >= 400:
                    raise ValueError(
                        f"{self.url} refused query {q.query_id} ({reply.status_code}): "
                        f"{reply.text[:200]}"
                    )
                out.append(self._parse(q, reply))
        return out

    def _parse(self, q: Query, reply: Any) -> Answer:
        try:
            data = reply.json()
        except ValueError:
            raise ValueError(f"{self.url} answered query {q.query_id} with no JSON") from None
        if not isinstance(data, dict):
            raise ValueError(f"{self.url} answered query {q.query_id} with {data!r}, not an object")
        if data.get("skip"):
            return None
        field = {"return": "return", "preference": "preferred", "rating": "rating"}[q.kind]
        value = data.get(field)
        if q.kind == "return" and isinstance(value, int | float) and math.isfinite(value):
            return float(value)
        if q.kind == "preference" and value in ("a", "b", "tie"):
            return str(value)
        if q.kind == "rating":
            if isinstance(value, str) and value in self.scale:
                return self.scale.index(value)
            if isinstance(value, int) and 0 <= value < len(self.scale):
                return value
        raise ValueError(
            f"{self.url} answered query {q.query_id} ({q.kind}) with {data!r}: expected "
            f'{{"{field}": ...}} ({self._expected(q.kind)}) or {{"skip": true}}'
        )

    def _expected(self, kind: Kind) -> str:
        if kind == "return":
            return "a finite number"
        if kind == "preference":
            return '"a", "b" or "tie"'
        return f"one of {list(self.scale)} or its index"


class PeopleLabeller:
    """People label through the ``/ui`` page or the API; the loop waits for their labels
    in the store and counts them (only those with this ``source``, when one is given)."""

    passive = True

    def __init__(self, source: str | None = None) -> None:
        self.source = source or "people"
        self.only_source = source

    def answer(self, queries: Sequence[Query]) -> list[Answer]:
        raise RuntimeError("people label through the page or the API: the loop asks them nothing")

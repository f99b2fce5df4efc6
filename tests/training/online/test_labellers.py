"""The labellers: the oracle's noise models, the HTTP callback's contract, the noise texts."""

from __future__ import annotations

import json

import httpx
import numpy as np
import pytest

from spectator.training.online import (
    HTTPCallbackLabeller,
    LabellerUnavailableError,
    OracleLabeller,
    PreferenceNoise,
    Query,
    RatingNoise,
    ReturnNoise,
    parse_noise,
)


def _query(i: int, kind: str = "return", *returns: float) -> Query:
    values = returns or (float(i),)
    obs = tuple(np.full((1, 1), r, np.float32) for r in values)
    ids = tuple(f"ep-{i}-{k}" for k in range(len(values)))
    return Query(f"{kind}:{i}", kind, "t", ids, obs)  # type: ignore[arg-type]


def _value(x: np.ndarray) -> float:
    return float(x[0, 0])


def test_noiseless_returns_are_the_true_ones() -> None:
    assert OracleLabeller(_value).answer([_query(i) for i in range(5)]) == [0, 1, 2, 3, 4]


def test_gaussian_noise_is_drawn_per_query_so_a_query_asked_again_gets_the_same() -> None:
    labeller = OracleLabeller(_value, noise=ReturnNoise("gaussian", sd=1.0, relative=0.0))
    first = labeller.answer([_query(i) for i in range(200)])
    again = labeller.answer([_query(i) for i in (7, 3)])
    assert again == [first[7], first[3]]
    errors = np.array(first) - np.arange(200)
    assert 0.8 < errors.std() < 1.2
    other = OracleLabeller(_value, noise=labeller.noise, seed=1).answer([_query(7)])
    assert other[0] != first[7]


def test_permuted_returns_swap_labels_within_a_round() -> None:
    labeller = OracleLabeller(_value, noise=ReturnNoise("permute", p=0.5))
    answers = labeller.answer([_query(i) for i in range(100)])
    assert sorted(answers) == list(range(100))  # the same labels, some on other episodes
    moved = sum(a != i for i, a in enumerate(answers))
    assert 20 < moved < 60


def test_preferences_noiseless_and_bradley_terry() -> None:
    exact = OracleLabeller(_value, "preference")
    pairs = [_query(0, "preference", 1.0, 0.0), _query(1, "preference", 0.0, 2.0),
             _query(2, "preference", 1.0, 1.0)]  # fmt: skip
    assert exact.answer(pairs) == ["a", "b", "tie"]
    noisy = OracleLabeller(_value, "preference", PreferenceNoise(temperature=1.0))
    close = noisy.answer([_query(i, "preference", 0.5, 0.0) for i in range(2000)])
    share = np.mean([a == "a" for a in close])
    assert abs(share - 1 / (1 + np.exp(-0.5))) < 0.04  # σ(0.5) = 0.62


def test_ratings_by_thresholds_fixed_or_jittered() -> None:
    fixed = OracleLabeller(_value, "rating", RatingNoise(thresholds=(1.0, 2.0)))
    assert fixed.answer([_query(0, "rating", r) for r in (0.5, 1.5, 2.5)]) == [0, 1, 2]
    terciles = OracleLabeller(_value, "rating")
    levels = terciles.answer([_query(i, "rating", float(i)) for i in range(9)])
    assert levels == [0, 0, 0, 1, 1, 1, 2, 2, 2]
    jitter = OracleLabeller(_value, "rating", RatingNoise(thresholds=(1.0,), sd=0.5))
    near = jitter.answer([_query(i, "rating", 1.2) for i in range(500)])
    assert 0.55 < np.mean(near) < 0.8  # P(θ + N(0, 0.25) < 1.2) = Φ(0.4) = 0.66


def test_a_noise_model_of_another_form_is_refused() -> None:
    with pytest.raises(ValueError, match="not a noise model of return labels"):
        OracleLabeller(_value, "return", PreferenceNoise())


@pytest.mark.parametrize(
    ("kind", "text", "expected"),
    [
        ("return", None, ReturnNoise()),
        ("return", "gaussian", ReturnNoise("gaussian", 1.0, 0.05)),
        ("return", "gaussian:2", ReturnNoise("gaussian", 2.0, 0.05)),
        ("return", "permute:0.3", ReturnNoise("permute", p=0.3)),
        ("preference", "bt:0.5", PreferenceNoise(0.5)),
        ("rating", "jitter:1", RatingNoise(sd=1.0)),
    ],
)
def test_noise_texts(kind: str, text: str | None, expected: object) -> None:
    assert parse_noise(kind, text) == expected  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("kind", "text", "message"),
    [
        ("return", "bt:1", "use none, gaussian"),
        ("return", "permute:2", "at most 1"),
        ("preference", "gaussian", "bt:TEMPERATURE"),
        ("rating", "jitter:x", "must be numbers"),
        ("return", "gaussian:-1", "not negative"),
    ],
)
def test_bad_noise_texts_say_what_is_accepted(kind: str, text: str, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        parse_noise(kind, text)  # type: ignore[arg-type]


def test_the_callback_gets_the_episodes_and_its_answers_become_labels() -> None:
    seen: list[dict[str, object]] = []

    def handler(request: httpx.Request) -> httpx.Response:
        body = json.loads(request.content)
        seen.append(body)
        if body["kind"] == "rating":
            return httpx.Response(200, json={"rating": "good"})
        if body["kind"] == "preference":
            return httpx.Response(200, json={"preferred": "b"})
        if body["query_id"] == "return:1":
            return httpx.Response(200, json={"skip": True})
        return httpx.Response(200, json={"return": 2.5})

    labeller = HTTPCallbackLabeller(
        "http://labels.example/q", transport=httpx.MockTransport(handler)
    )
    assert labeller.answer([_query(0), _query(1)]) == [2.5, None]
    assert labeller.answer([_query(2, "preference", 1.0, 2.0)]) == ["b"]
    assert labeller.answer([_query(3, "rating", 1.0)]) == [2]
    assert seen[0]["episodes"] == [{"episode_id": "ep-0-0", "observations": [[0.0]]}]
    assert seen[3]["scale"] == ["bad", "neutral", "good"]


def test_a_callback_that_fails_or_answers_nonsense() -> None:
    down = HTTPCallbackLabeller(
        "http://labels.example/q", transport=httpx.MockTransport(lambda r: httpx.Response(503))
    )
    with pytest.raises(LabellerUnavailableError, match="503"):
        down.answer([_query(0)])
    odd = HTTPCallbackLabeller(
        "http://labels.example/q",
        transport=httpx.MockTransport(lambda r: httpx.Response(200, json={"return": "high"})),
    )
    with pytest.raises(ValueError, match=r"expected \{\"return\": \.\.\.\} \(a finite number\)"):
        odd.answer([_query(0)])
    with pytest.raises(ValueError, match="http:// or https://"):
        HTTPCallbackLabeller("labels.example")

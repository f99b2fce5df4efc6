"""Retries: which failures are resent, how long the client waits, and that a resent step
never advances the hidden state twice."""

from __future__ import annotations

import json
from pathlib import Path

import httpx
import numpy as np
import pytest
from client_helpers import FAST_RETRIES, Forwarder, Seen, problem

from spectator.client import (
    RateLimited,
    RequestTimeout,
    RetryPolicy,
    RewardClient,
    ServiceUnavailable,
    TransportError,
    ValidationError,
)
from spectator.models import load_checkpoint


def _flaky(failures: list[httpx.Response | Exception], final: httpx.Response):
    calls: list[httpx.Request] = []

    def handler(request: httpx.Request) -> httpx.Response:
        calls.append(request)
        if len(calls) <= len(failures):
            outcome = failures[len(calls) - 1]
            if isinstance(outcome, Exception):
                raise outcome
            return outcome
        return final

    return handler, calls


_MODELS = httpx.Response(200, json={"models": [], "directory": "/m"})


def test_transport_failures_and_503s_are_resent_then_succeed() -> None:
    failures: list[httpx.Response | Exception] = [
        httpx.ConnectError("refused"),
        httpx.ReadTimeout("slow"),
        httpx.RemoteProtocolError("connection reset"),
        problem(503, "models-loading"),
    ]
    handler, calls = _flaky(failures, _MODELS)
    policy = RetryPolicy(retries=4, backoff_s=0.0, jitter=False)
    client = RewardClient(transport=httpx.MockTransport(handler), retries=policy)
    assert client.models() == []
    assert len(calls) == 5


def test_when_retries_run_out_the_last_failure_is_raised() -> None:
    handler, calls = _flaky([httpx.ReadTimeout("slow")] * 10, _MODELS)
    client = RewardClient(transport=httpx.MockTransport(handler), retries=FAST_RETRIES)
    with pytest.raises(RequestTimeout):
        client.models()
    assert len(calls) == 1 + FAST_RETRIES.retries
    handler, calls = _flaky([httpx.ConnectError("refused")] * 10, _MODELS)
    with pytest.raises(TransportError):
        RewardClient(transport=httpx.MockTransport(handler), retries=0).models()
    assert len(calls) == 1


def test_errors_that_cannot_succeed_by_resending_are_raised_at_once() -> None:
    handler, calls = _flaky([problem(422, "observation-length")] * 5, _MODELS)
    with pytest.raises(ValidationError):
        RewardClient(transport=httpx.MockTransport(handler), retries=FAST_RETRIES).models()
    assert len(calls) == 1
    handler, calls = _flaky([problem(500, "internal-error")] * 5, _MODELS)
    with pytest.raises(Exception, match="500"):
        RewardClient(transport=httpx.MockTransport(handler), retries=FAST_RETRIES).models()
    assert len(calls) == 1


def test_retry_after_is_honoured_up_to_a_limit() -> None:
    long_wait = problem(429, "session-limit")
    long_wait.headers["Retry-After"] = "600"
    handler, calls = _flaky([long_wait], _MODELS)
    with pytest.raises(RateLimited) as info:
        RewardClient(transport=httpx.MockTransport(handler), retries=FAST_RETRIES).models()
    assert info.value.retry_after == 600 and len(calls) == 1
    policy = RetryPolicy(retries=3, backoff_s=0.01, max_retry_after_s=5.0, jitter=False)
    short = problem(503, "store-unavailable")
    short.headers["Retry-After"] = "2"
    error = ServiceUnavailable(503, json.loads(short.content), short.headers)
    assert policy.should_retry(error, 0) and policy.delay(0, error) == 2.0
    assert not policy.should_retry(error, 3)  # out of retries
    assert [
        RetryPolicy(backoff_s=0.1, max_backoff_s=0.3, jitter=False).delay(a, None) for a in range(4)
    ] == [0.1, 0.2, 0.3, 0.3]
    with pytest.raises(ValueError, match="retries"):
        RetryPolicy(retries=-1)


def test_a_lost_answer_is_resent_with_the_same_t_and_advances_the_session_once(
    app, key_csc: Path, rng: np.random.Generator
) -> None:
    """The server takes the step, the answer is lost on the way back: the resend carries the
    same t and observations, the server answers it from its stored answer, and the hidden
    state has advanced once (rewards equal an uninterrupted episode's)."""
    lost: set[int] = {0, 3, 4}  # step indices whose first answer is lost

    def lose_answer(seen: Seen, response: httpx.Response) -> None:
        if seen.path.endswith("/steps") and seen.body["t"] in lost and response.status_code == 200:
            lost.discard(seen.body["t"])
            raise httpx.ReadTimeout("the answer was lost")

    forwarder = Forwarder(app, after=lose_answer)
    client = RewardClient(transport=httpx.MockTransport(forwarder), retries=FAST_RETRIES)
    obs = rng.uniform(size=(6, 2)).astype(np.float32)
    session = client.session("key-csc")
    rewards = np.array([session.step(o).reward for o in obs], np.float32)
    steps = [s for s in forwarder.seen if s.path.endswith("/steps")]
    assert [s.body["t"] for s in steps] == [0, 0, 1, 2, 3, 3, 4, 4, 5]  # resent as they were
    assert steps[0].body == steps[1].body
    expected = load_checkpoint(key_csc).model.predict([obs])[0]
    np.testing.assert_allclose(rewards, expected.rewards, atol=1e-5, rtol=1e-5)
    assert app.get(f"/v1/sessions/{session.id}").json()["steps"] == 6  # advanced once each

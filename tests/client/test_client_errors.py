"""problem+json answers become the client's exception tree; the service's catalogue is covered."""

from __future__ import annotations

import httpx
import pytest
from client_helpers import problem

from spectator import client
from spectator.client import errors
from spectator.service.problem import PROBLEMS


def _raised(response: httpx.Response) -> errors.APIError:
    rc = client.RewardClient(transport=httpx.MockTransport(lambda _: response), retries=0)
    with pytest.raises(errors.APIError) as info:
        rc.models()
    return info.value


@pytest.mark.parametrize(
    ("status", "slug", "cls"),
    [
        (401, "unauthorized", errors.Unauthorized),
        (404, "not-found", errors.NotFound),
        (404, "model-not-found", errors.ModelNotFound),
        (404, "model-version-not-found", errors.ModelNotFound),
        (404, "session-not-found", errors.SessionNotFound),
        (409, "step-out-of-order", errors.SessionConflict),
        (409, "step-conflict", errors.SessionConflict),
        (409, "label-conflict", errors.LabelConflict),
        (404, "label-not-found", errors.NotFound),
        (410, "session-expired", errors.SessionExpired),
        (410, "model-version-retired", errors.ModelVersionRetired),
        (413, "body-too-large", errors.PayloadTooLarge),
        (422, "observation-not-finite", errors.ValidationError),
        (400, "malformed-json", errors.ValidationError),
        (429, "session-limit", errors.RateLimited),
        (500, "internal-error", errors.ServerError),
        (503, "store-unavailable", errors.ServiceUnavailable),
    ],
)
def test_each_problem_type_maps_to_its_exception(
    status: int, slug: str, cls: type[errors.APIError]
) -> None:
    error = _raised(problem(status, slug, "do this", expected_t=3))
    assert type(error) is cls
    assert (error.status, error.type, error.detail) == (status, slug, "do this")
    assert error.problem["expected_t"] == 3 and "do this" in str(error)


def test_every_problem_type_the_service_knows_has_a_specific_exception() -> None:
    generic = {errors.APIError, errors.RequestError, errors.ServerError}
    for slug, (status, _) in PROBLEMS.items():
        error = errors.error_from_problem(status, {"type": f"urn:spectator:problem:{slug}"})
        assert isinstance(error, errors.RequestError if status < 500 else errors.ServerError)
        if slug not in ("internal-error", "method-not-allowed"):  # bugs, on either side
            assert type(error) not in generic, slug


def test_the_tree_has_the_shape_the_docstring_draws() -> None:
    assert issubclass(errors.RequestTimeout, errors.TransportError)
    assert issubclass(errors.TransportError, errors.SpectatorError)
    assert issubclass(errors.SessionConflict, errors.Conflict)
    assert issubclass(errors.LabelConflict, errors.Conflict)
    for cls in (
        errors.NotFound,
        errors.Conflict,
        errors.SessionExpired,
        errors.PayloadTooLarge,
        errors.ValidationError,
        errors.RateLimited,
    ):
        assert issubclass(cls, errors.RequestError)
    assert issubclass(errors.SessionNotFound, errors.NotFound)
    assert issubclass(errors.ServiceUnavailable, errors.ServerError)
    assert issubclass(errors.RequestError, errors.APIError)
    assert issubclass(errors.APIError, errors.SpectatorError)
    assert set(errors.SESSION_LOST) == {errors.SessionNotFound, errors.SessionExpired}
    for name in errors.__all__:
        obj = getattr(errors, name)
        if isinstance(obj, type):  # every exception is drawn in the tree and exported
            assert name in (errors.__doc__ or ""), name
            assert getattr(client, name) is obj, name


def test_retry_after_is_read_from_the_header() -> None:
    response = problem(429, "session-limit", limit=10)
    response.headers["Retry-After"] = "7"
    error = _raised(response)
    assert isinstance(error, errors.RateLimited) and error.retry_after == 7.0
    assert errors.parse_retry_after(None) is None
    assert errors.parse_retry_after("Wed, 21 Oct 2015 07:28:00 GMT") == 0.0  # in the past


def test_an_error_without_a_problem_body_still_maps_by_status() -> None:
    error = _raised(httpx.Response(502, text="<html>Bad gateway</html>"))
    assert type(error) is errors.ServerError and error.status == 502
    assert "Bad gateway" in error.detail
    assert type(_raised(httpx.Response(404))) is errors.NotFound
    assert type(_raised(httpx.Response(418, json=["not", "a", "problem"]))) is errors.RequestError


def test_no_answer_is_a_transport_error_that_says_where() -> None:
    def refuse(request: httpx.Request) -> httpx.Response:
        raise httpx.ConnectError("connection refused", request=request)

    rc = client.RewardClient("http://127.0.0.1:1", transport=httpx.MockTransport(refuse), retries=0)
    with pytest.raises(errors.TransportError, match=r"127\.0\.0\.1:1.*spectator serve") as info:
        rc.models()
    assert not isinstance(info.value, errors.RequestTimeout)
    assert info.value.url == "http://127.0.0.1:1/v1/models"

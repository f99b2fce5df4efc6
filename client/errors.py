"""What the client raises: the service's problem+json errors mapped onto one small tree.

The service answers every error with an RFC 9457 problem (``application/problem+json``,
docs/guide/service.md): a stable ``type`` (``urn:spectator:problem:<slug>``), ``status``,
``title``, a ``detail`` that says what to do, and extension members (``expected_t``,
``errors``, ``limit``…). :func:`error_from_response` turns such a response into the most
specific class below; every class keeps the whole problem object in ``.problem``.

Exceptions::

    SpectatorError                  anything this client raises
    ├── TransportError              no HTTP answer: connection refused or reset, bad HTTP
    │   └── RequestTimeout          the server did not answer within the timeout
    └── APIError                    the server answered with an error (.status, .type, .detail)
        ├── RequestError            4xx: the request cannot succeed as sent
        │   ├── Unauthorized        401: missing or wrong bearer token
        │   ├── NotFound            404: no such endpoint, task or stored episode (.type says)
        │   │   ├── ModelNotFound       unknown model or model version
        │   │   └── SessionNotFound     unknown session (closed, or lost by a restarted server)
        │   ├── Conflict            409: task-conflict, the name holds another spec (or built-in);
        │   │                           scale-conflict, the task's scale has other levels;
        │   │                           no-ensemble, a query by disagreement and no ensemble
        │   │   ├── SessionConflict     step index out of order (.expected_t), step conflict
        │   │   └── LabelConflict       episode_id stored, labelled or rated with other content,
        │   │                           preference_id with another preference; session not
        │   │                           recorded
        │   ├── SessionExpired      410: the session was idle past the server's TTL
        │   ├── ModelVersionRetired 410: the session's model version is no longer served
        │   ├── PayloadTooLarge     413: body over the server's limit
        │   ├── ValidationError     422: wrong observation length, NaN/inf, too many steps;
        │   │                           a rating off the scale, a == b, an episode of another task;
        │   │                           a query's model that is not an ensemble of its task
        │   └── RateLimited         429: session limit reached (.retry_after)
        └── ServerError             5xx
            └── ServiceUnavailable  503: models still loading, session store down (.retry_after)

:data:`SESSION_LOST` (:class:`SessionNotFound`, :class:`SessionExpired`) are the errors a
session recovers from by replaying its episode into a new session.

Example:
    >>> import httpx
    >>> response = httpx.Response(410, json={"type": "urn:spectator:problem:session-expired",
    ...     "title": "Session expired", "status": 410, "detail": "replay the episode"})
    >>> type(error_from_response(response)).__name__
    'SessionExpired'
"""

# The names are what the HTTP status says (httpx's own ConnectTimeout, ReadTimeout… do the
# same), so N818's "Error" suffix is waived for them.

from __future__ import annotations

import json
from datetime import UTC, datetime
from email.utils import parsedate_to_datetime
from typing import Any

import httpx

__all__ = [
    "SESSION_LOST",
    "APIError",
    "Conflict",
    "LabelConflict",
    "ModelNotFound",
    "ModelVersionRetired",
    "NotFound",
    "PayloadTooLarge",
    "RateLimited",
    "RequestError",
    "RequestTimeout",
    "ServerError",
    "ServiceUnavailable",
    "SessionConflict",
    "SessionExpired",
    "SessionNotFound",
    "SpectatorError",
    "TransportError",
    "Unauthorized",
    "ValidationError",
    "error_from_problem",
    "error_from_response",
    "transport_error",
]

TYPE_PREFIX = "urn:spectator:problem:"


class SpectatorError(Exception):
    """Base class of everything this client raises."""


class TransportError(SpectatorError):
    """The request got no HTTP answer (connection refused or reset, malformed HTTP).

    Attributes:
        method: the HTTP method.
        url: the URL requested.
    """

    def __init__(self, message: str, *, method: str = "", url: str = "") -> None:
        super().__init__(message)
        self.method = method
        self.url = url


class RequestTimeout(TransportError):  # noqa: N818
    """The server did not answer within the client's timeout."""


class APIError(SpectatorError):
    """The server answered with an error status and (usually) a problem+json body.

    Attributes:
        status: the HTTP status.
        type: the problem type's slug (``"session-expired"``), ``""`` for a non-problem body.
        title: the problem's title.
        detail: what happened and what to do, from the server.
        problem: the whole problem object (extension members included).
        headers: the response headers.
    """

    def __init__(
        self,
        status: int,
        problem: dict[str, Any],
        headers: httpx.Headers | None = None,
    ) -> None:
        self.status = status
        self.problem = problem
        raw_type = str(problem.get("type", ""))
        self.type = raw_type.removeprefix(TYPE_PREFIX)
        self.title = str(problem.get("title", ""))
        self.detail = str(problem.get("detail", ""))
        self.headers = headers if headers is not None else httpx.Headers()
        where = f" ({problem['instance']})" if problem.get("instance") else ""
        super().__init__(f"{status} {self.title or 'error'}{where}: {self.detail}")


class RequestError(APIError):
    """A 4xx answer: the request cannot succeed as sent."""


class Unauthorized(RequestError):  # noqa: N818
    """401: the call needs ``RewardClient(token=...)`` with one of the server's tokens."""


class NotFound(RequestError):  # noqa: N818
    """404: no such endpoint, model, session, task (``type`` ``task-not-found``) or stored
    episode (``episode-not-found``); ``detail`` names what is missing."""


class ModelNotFound(NotFound):
    """404: the server serves no such model or model version (``GET /v1/models`` lists them)."""


class SessionNotFound(NotFound):
    """404: the session was never created, was closed, or was lost by a restarted server."""


class Conflict(RequestError):  # noqa: N818
    """409: the request conflicts with what the server holds, e.g. ``task-conflict``: the
    task name is taken by another spec or by a built-in task; ``scale-conflict``: the task's
    rating scale is set to other levels; ``no-ensemble``: a query by disagreement for a task
    the server serves no ensemble of."""


class SessionConflict(Conflict):
    """409: a step index out of order or a conflicting retry.

    Attributes:
        expected_t: the step index the server expects next (None if it did not say).
    """

    @property
    def expected_t(self) -> int | None:
        value = self.problem.get("expected_t")
        return int(value) if isinstance(value, int) else None


class LabelConflict(Conflict):
    """409: the ``episode_id`` is stored (``episode-conflict``), labelled (``label-conflict``)
    or rated (``rating-conflict``) with other content, the ``preference_id`` holds another
    preference (``preference-conflict``), or the session to label was not created with
    ``record=True``."""


class SessionExpired(RequestError):  # noqa: N818
    """410: the session was idle for longer than the server's TTL."""


class ModelVersionRetired(RequestError):  # noqa: N818
    """410: the session's model version is no longer served; start a new session."""


class PayloadTooLarge(RequestError):  # noqa: N818
    """413: the request body is over the server's limit; send fewer steps per request."""


class ValidationError(RequestError):
    """422 (or 400, 415): the body does not fit the model or the schema.

    Attributes:
        errors: the schema errors the server listed (location, message), if any.
    """

    @property
    def errors(self) -> list[dict[str, Any]]:
        value = self.problem.get("errors")
        return list(value) if isinstance(value, list) else []


class _RetryAfter:
    problem: dict[str, Any]
    headers: httpx.Headers

    @property
    def retry_after(self) -> float | None:
        """Seconds the server asked to wait (``Retry-After``), or None."""
        return parse_retry_after(self.headers.get("retry-after"))


class RateLimited(_RetryAfter, RequestError):  # noqa: N818
    """429: the server holds its session limit; ``retry_after`` says when to try again."""


class ServerError(APIError):
    """A 5xx answer."""


class ServiceUnavailable(_RetryAfter, ServerError):  # noqa: N818
    """503: models still loading or the session store unavailable; retry shortly."""


SESSION_LOST: tuple[type[APIError], ...] = (SessionNotFound, SessionExpired)

_BY_TYPE: dict[str, type[APIError]] = {
    "unauthorized": Unauthorized,
    "not-found": NotFound,
    "model-not-found": ModelNotFound,
    "model-version-not-found": ModelNotFound,
    "session-not-found": SessionNotFound,
    "label-not-found": NotFound,
    "task-not-found": NotFound,
    "episode-not-found": NotFound,
    "loop-not-found": NotFound,
    "task-conflict": Conflict,
    "episode-conflict": LabelConflict,
    "preference-conflict": LabelConflict,
    "rating-conflict": LabelConflict,
    "scale-conflict": Conflict,
    "no-ensemble": Conflict,
    "step-out-of-order": SessionConflict,
    "step-conflict": SessionConflict,
    "session-busy": SessionConflict,
    "label-conflict": LabelConflict,
    "session-not-recorded": LabelConflict,
    "session-expired": SessionExpired,
    "model-version-retired": ModelVersionRetired,
    "body-too-large": PayloadTooLarge,
    "malformed-json": ValidationError,
    "unsupported-media-type": ValidationError,
    "invalid-request": ValidationError,
    "invalid-model-name": ValidationError,
    "observation-length": ValidationError,
    "invalid-observations": ValidationError,
    "observation-not-finite": ValidationError,
    "observation-out-of-range": ValidationError,
    "too-many-steps": ValidationError,
    "too-many-items": ValidationError,
    "too-many-trajectories": ValidationError,
    "label-too-long": ValidationError,
    "return-not-finite": ValidationError,
    "episode-task-mismatch": ValidationError,
    "self-comparison": ValidationError,
    "rating-out-of-scale": ValidationError,
    "not-an-ensemble": ValidationError,
    "session-limit": RateLimited,
    "models-loading": ServiceUnavailable,
    "store-unavailable": ServiceUnavailable,
    "label-store-unavailable": ServiceUnavailable,
}

_BY_STATUS: dict[int, type[APIError]] = {
    401: Unauthorized,
    404: NotFound,
    409: Conflict,
    410: SessionExpired,
    413: PayloadTooLarge,
    422: ValidationError,
    429: RateLimited,
    503: ServiceUnavailable,
}


def parse_retry_after(value: str | None) -> float | None:
    """A ``Retry-After`` header (seconds or an HTTP date) in seconds from now, or None."""
    if not value:
        return None
    try:
        return max(0.0, float(value))
    except ValueError:
        pass
    try:
        when = parsedate_to_datetime(value)
        return max(0.0, (when - datetime.now(UTC)).total_seconds())
    except (TypeError, ValueError):
        return None


def error_from_problem(
    status: int, problem: dict[str, Any], headers: httpx.Headers | None = None
) -> APIError:
    """The exception for a problem object (also used for the per-item errors of a vector step)."""
    slug = str(problem.get("type", "")).removeprefix(TYPE_PREFIX)
    cls = _BY_TYPE.get(slug) or _BY_STATUS.get(status)
    if cls is None:
        cls = ServerError if status >= 500 else RequestError
    return cls(status, problem, headers)


def error_from_response(response: httpx.Response) -> APIError:
    """The exception for an error response, problem+json or not (a proxy's HTML page)."""
    try:
        body = json.loads(response.content) if response.content else None
    except ValueError:
        body = None
    if not isinstance(body, dict):
        text = response.text[:200].strip() if response.content else ""
        body = {
            "title": response.reason_phrase,
            "status": response.status_code,
            "detail": text or f"HTTP {response.status_code} without a problem body",
        }
    return error_from_problem(response.status_code, body, response.headers)


def transport_error(
    method: str, path: str, base_url: str, exc: httpx.TransportError
) -> TransportError:
    """An httpx transport failure of ``method path`` on ``base_url`` as this package's
    exception: :class:`RequestTimeout` for a timeout, :class:`TransportError` otherwise."""
    url = base_url + path
    if isinstance(exc, httpx.TimeoutException):
        return RequestTimeout(
            f"{method} {path}: no answer from {base_url} within the timeout ({exc!r})",
            method=method,
            url=url,
        )
    return TransportError(
        f"{method} {path}: cannot reach {base_url} ({exc!r}); is the server running "
        "(spectator serve)?",
        method=method,
        url=url,
    )

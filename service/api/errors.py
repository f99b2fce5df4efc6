"""Exception handlers: every error leaves as ``application/problem+json`` (RFC 9457).

:func:`install_error_handlers` registers handlers for

- :class:`spectator.service.problem.ProblemError` (raised by the service's own checks);
- FastAPI's ``RequestValidationError`` (path and query parameters; bodies are read by
  :func:`spectator.service.api.body.read_json`, which raises problems itself), re-rendered as 422
  ``invalid-request`` with the pydantic errors (location and message) in ``errors``;
- Starlette's ``HTTPException`` (unknown route 404, wrong method 405, …); a 405's
  ``Allow`` lists the methods of every route on the path (Starlette's names only the first
  route's, and ``GET`` and ``DELETE /v1/sessions/{id}`` are two routes), ``HEAD`` beside
  every ``GET`` (:class:`spectator.service.api.middleware.HeadMiddleware` answers it);
- anything else → 500 ``internal-error``, logged with its traceback, with ``Connection:
  close`` (the server closes the connection after it). Bad input never gets here: every
  input is checked above.
"""

from __future__ import annotations

import logging

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.responses import Response
from starlette.routing import Match

from spectator.service.api.body import problem_from_errors
from spectator.service.api.responses import problem_response
from spectator.service.metrics import Metrics
from spectator.service.problem import PROBLEMS, ProblemError

__all__ = ["install_error_handlers"]

log = logging.getLogger(__name__)

_BY_STATUS = {status: slug for slug, (status, _) in reversed(PROBLEMS.items())}
_BY_STATUS[404] = "not-found"
_METHODS = ("GET", "HEAD", "POST", "PUT", "PATCH", "DELETE")


def _allowed_methods(request: Request) -> str:
    # Each method is tried against the routes' own matching (routers nest, so their route
    # lists are not flat to read).
    allowed = []
    for method in _METHODS:
        scope = dict(request.scope, method=method)
        if any(route.matches(scope)[0] == Match.FULL for route in request.app.router.routes):
            allowed.append(method)
        elif method == "HEAD" and "GET" in allowed:
            allowed.append(method)  # HeadMiddleware answers HEAD wherever GET is
    return ", ".join(allowed)


def install_error_handlers(app: FastAPI, metrics: Metrics) -> None:
    """Registers the problem+json handlers on ``app``."""

    def respond(problem: ProblemError, request: Request) -> Response:
        metrics.errors.labels(problem.slug).inc()
        if problem.status >= 500:
            log.warning("%s %s: %s", request.method, request.url.path, problem.detail)
        else:
            log.debug("%s %s: %s", request.method, request.url.path, problem.detail)
        return problem_response(problem, request.url.path)

    async def on_problem(request: Request, exc: Exception) -> Response:
        assert isinstance(exc, ProblemError)
        return respond(exc, request)

    async def on_validation(request: Request, exc: Exception) -> Response:
        assert isinstance(exc, RequestValidationError)
        return respond(problem_from_errors(exc.errors()), request)

    async def on_http(request: Request, exc: Exception) -> Response:
        assert isinstance(exc, StarletteHTTPException)
        slug = _BY_STATUS.get(exc.status_code, "invalid-request")
        if slug == "not-found":
            detail = f"no endpoint {request.method} {request.url.path}; the API is at /docs"
        elif slug == "method-not-allowed":
            detail = f"{request.url.path} does not accept {request.method}; see /docs"
        else:
            detail = str(exc.detail)
        headers = dict(exc.headers or {})
        if exc.status_code == 405:
            headers["Allow"] = _allowed_methods(request)
        problem = ProblemError(slug, detail, headers=headers)
        return respond(problem, request)

    async def on_unexpected(request: Request, exc: Exception) -> Response:
        log.exception("unexpected error in %s %s", request.method, request.url.path)
        problem = ProblemError(
            "internal-error",
            "the server failed while handling this request; this is a bug, please report it "
            "with the request that caused it",
            # Starlette re-raises the exception once this answer is sent, and uvicorn then
            # closes the connection: say so, or a client reuses it for its next request,
            # which fails with the connection reset.
            headers={"Connection": "close"},
        )
        return respond(problem, request)

    app.add_exception_handler(ProblemError, on_problem)
    app.add_exception_handler(RequestValidationError, on_validation)
    app.add_exception_handler(StarletteHTTPException, on_http)
    app.add_exception_handler(Exception, on_unexpected)

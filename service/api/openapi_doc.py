"""The OpenAPI document as the service really answers: :func:`finish_openapi`.

FastAPI documents what a route declares. Three things it cannot know, which a client
generated from the document (or a fuzzer checking answers against it) would trip over:

- every error leaves as ``application/problem+json`` with a :class:`Problem` body, never
  FastAPI's ``application/json`` ``HTTPValidationError``;
- some errors can come from any route of a kind, not only those it lists: a body that is
  not JSON (400), too large (413) or of another media type (415), a schema mismatch (422),
  a missing token when tokens are configured (401), a store or models not ready (503);
- the request bodies the per-step routes read themselves
(:func:`spectator.service.api.body.body_doc`);
- links: the ``session_id`` a ``POST /v1/sessions`` answers is what the session routes take,
  and the ``episode_id`` of a stored label is what ``GET /v1/labels/{episode_id}`` takes
  (a client generator, or a fuzzer's stateful phase, follows them).

:func:`finish_openapi` adds those to the document once, when ``/openapi.json`` is first
asked for. ``tests/service/test_service_fuzz.py`` checks every answer against the result.
"""

from __future__ import annotations

from typing import Any

from spectator.service.api.body import add_request_schemas
from spectator.service.problem import PROBLEM_MEDIA_TYPE

__all__ = ["finish_openapi"]

_PROBLEM = {PROBLEM_MEDIA_TYPE: {"schema": {"$ref": "#/components/schemas/Problem"}}}

_BODY_ERRORS = {
    "400": "The body is not valid JSON",
    "413": "The body is over SPECTATOR_MAX_BODY_BYTES",
    "415": "The body is not JSON",
    "422": "The body does not match the schema",
}
_V1_ERRORS = {
    "401": "Token missing or wrong (tokens are configured for this call)",
    "422": "A parameter does not match the schema",
}
# Routes that reach a model or a store: either may not be ready.
_UNAVAILABLE = (
    "/v1/sessions",
    "/v1/steps",
    "/v1/rewards",
    "/v1/labels",
    "/v1/tasks",
    "/v1/episodes",
)
_UNAVAILABLE_ERROR = {"503": "Models still loading, or a store unavailable: retry (Retry-After)"}
_FASTAPI_ONLY = ("HTTPValidationError", "ValidationError")

# (from path, method, status) → {link name: (to path, method, parameter, where in the body)}
_LINKS = {
    ("/v1/sessions", "post", "201"): {
        "StepSession": ("/v1/sessions/{session_id}/steps", "post", "session_id"),
        "GetSession": ("/v1/sessions/{session_id}", "get", "session_id"),
        "CloseSession": ("/v1/sessions/{session_id}", "delete", "session_id"),
        "LabelSession": ("/v1/sessions/{session_id}/label", "post", "session_id"),
    },
    ("/v1/labels", "post", "201"): {
        "GetLabel": ("/v1/labels/{episode_id}", "get", "episode_id"),
    },
}


def _add_links(paths: dict[str, Any]) -> None:
    for (path, method, status), links in _LINKS.items():
        response = paths.get(path, {}).get(method, {}).get("responses", {}).get(status)
        if response is None:
            continue
        response["links"] = {
            name: {
                "operationRef": "#/paths/" + to.replace("~", "~0").replace("/", "~1") + "/" + how,
                "parameters": {param: f"$response.body#/{param}"},
            }
            for name, (to, how, param) in links.items()
        }


def _defaults(path: str, operation: dict[str, Any]) -> dict[str, str]:
    errors: dict[str, str] = {}
    if path.startswith("/v1/"):
        errors |= _V1_ERRORS
    if path.startswith(_UNAVAILABLE):
        errors |= _UNAVAILABLE_ERROR
    if "requestBody" in operation:
        errors |= _BODY_ERRORS
    return errors


def finish_openapi(document: dict[str, Any]) -> dict[str, Any]:
    """Adds the request schemas and the problem responses to FastAPI's ``document``."""
    document = add_request_schemas(document)
    for path, item in document.get("paths", {}).items():
        for operation in item.values():
            responses = operation.setdefault("responses", {})
            for status, description in _defaults(path, operation).items():
                responses.setdefault(status, {"description": description})
            for status, response in responses.items():
                if status[0] in "45":
                    response["content"] = dict(_PROBLEM)
    _add_links(document.get("paths", {}))
    schemas = document.get("components", {}).get("schemas", {})
    for name in _FASTAPI_ONLY:
        schemas.pop(name, None)
    return document

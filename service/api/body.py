"""Request bodies: parsed and validated in one pydantic call, errors as problems.

FastAPI's own body handling parses JSON with the standard library, then validates, and
parses the Content-Type header with :mod:`email` on every request; for a one-step request
that was a fifth of the server's time. :func:`read_json` hands the raw bytes to
``Model.model_validate_json`` (pydantic's Rust parser and validator, ~2 µs) instead, and
turns its errors into the same problems FastAPI's would have become:

- not JSON (``Content-Type``), or compressed (any ``Content-Encoding`` but identity: the
  service reads bodies as they come, and a gzip body is no JSON) → 415
  ``unsupported-media-type``, the latter with ``Accept-Encoding: identity``;
- malformed JSON (or an empty body) → 400 ``malformed-json``;
- valid JSON that does not match the schema → 422 ``invalid-request``, with every error's
  location and message in ``errors``.

NaN and ±Infinity literals parse (as Python's json module would); the service refuses them
afterwards with a message naming the observation. :func:`body_doc` puts the model's schema
into ``/docs`` (:func:`add_request_schemas` registers the nested ones). Routes with several
body forms (``POST /v1/labels``) read the bytes with :func:`read_body`, pick the form from
:func:`json_object`'s members and parse with :func:`parse_json`.
"""

from __future__ import annotations

from typing import Any, TypeVar

from pydantic import BaseModel, TypeAdapter, ValidationError
from starlette.requests import Request

from spectator.service.problem import ProblemError, problem_from_errors

__all__ = [
    "add_request_schemas",
    "body_doc",
    "json_object",
    "parse_json",
    "problem_from_errors",
    "read_body",
    "read_json",
]

M = TypeVar("M", bound=BaseModel)
_OBJECT: TypeAdapter[dict[str, Any]] = TypeAdapter(dict[str, Any])
_REF = "#/components/schemas/{model}"
_DEFS: dict[str, Any] = {}


def _is_json(content_type: str) -> bool:
    media = content_type.split(";", 1)[0].strip().lower()
    return media == "application/json" or media.endswith("+json")


def _compressed(content_encoding: str) -> bool:
    codings = (c.strip().lower() for c in content_encoding.split(","))
    return any(c not in ("", "identity") for c in codings)


async def read_body(request: Request) -> bytes:
    """The raw body, once it is uncompressed and its Content-Type is JSON (or absent); else
    a 415 problem."""
    content_encoding = request.headers.get("content-encoding")
    if content_encoding and _compressed(content_encoding):
        raise ProblemError(
            "unsupported-media-type",
            f"the body has Content-Encoding {content_encoding!r}: compressed bodies are not "
            "accepted; send it uncompressed (no Content-Encoding, or identity)",
            headers={"Accept-Encoding": "identity"},
        )
    content_type = request.headers.get("content-type")
    if content_type and not _is_json(content_type):
        raise ProblemError(
            "unsupported-media-type",
            f"the body has Content-Type {content_type!r}; send JSON with Content-Type: "
            "application/json",
        )
    return await request.body()


def parse_json(raw: bytes, model: type[M]) -> M:
    """``raw`` as ``model``, or a :class:`ProblemError`."""
    try:
        return model.model_validate_json(raw)
    except ValidationError as exc:
        raise problem_from_errors(exc.errors(include_url=False)) from None


def json_object(raw: bytes) -> dict[str, Any] | None:
    """``raw`` as a JSON object (NaN literals parse), or None for anything else: a route
    with several body forms looks at its members to pick the form, then parses it."""
    try:
        return _OBJECT.validate_json(raw)
    except ValidationError:
        return None


async def read_json(request: Request, model: type[M]) -> M:
    """The request body as ``model``, or a :class:`ProblemError`."""
    return parse_json(await read_body(request), model)


def body_doc(model: type[BaseModel]) -> dict[str, Any]:
    """``openapi_extra`` that documents ``model`` as the JSON request body."""
    schema = model.model_json_schema(ref_template=_REF)
    _DEFS.update(schema.pop("$defs", {}))
    _DEFS[model.__name__] = schema
    ref = {"$ref": _REF.format(model=model.__name__)}
    return {"requestBody": {"required": True, "content": {"application/json": {"schema": ref}}}}


def add_request_schemas(openapi: dict[str, Any]) -> dict[str, Any]:
    """Adds the schemas :func:`body_doc` referenced to an OpenAPI document."""
    schemas = openapi.setdefault("components", {}).setdefault("schemas", {})
    for name, schema in _DEFS.items():
        schemas.setdefault(name, schema)
    return openapi

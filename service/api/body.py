"""Request bodies: parsed and validated in one pydantic call, errors as problems.

FastAPI's own body handling parses JSON with the standard library, then validates, and
parses the Content-Type header with :mod:`email` on every request; for a one-step request
that was a fifth of the server's time. :func:`read_json` hands the raw bytes to
``Model.model_validate_json`` (pydantic's Rust parser and validator, ~2 µs) instead, and
turns its errors into the same problems FastAPI's would have become:

- not JSON (``Content-Type``) → 415 ``unsupported-media-type``;
- malformed JSON (or an empty body) → 400 ``malformed-json``;
- valid JSON that does not match the schema → 422 ``invalid-request``, with every error's
  location and message in ``errors``.

NaN and ±Infinity literals parse (as Python's json module would); the service refuses them
afterwards with a message naming the observation. :func:`body_doc` puts the model's schema
into ``/docs`` (:func:`add_request_schemas` registers the nested ones).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, TypeVar

from pydantic import BaseModel, ValidationError
from starlette.requests import Request

from spectator.service.problem import ProblemError

__all__ = ["add_request_schemas", "body_doc", "problem_from_errors", "read_json"]

M = TypeVar("M", bound=BaseModel)
_REF = "#/components/schemas/{model}"
_DEFS: dict[str, Any] = {}


def _location(loc: Sequence[Any]) -> str:
    out = ""
    for p in (str(p) for p in loc if p != "body"):
        out += f"[{p}]" if p.isdigit() else (f".{p}" if out else p)
    return out or "body"


def problem_from_errors(errors: Sequence[Any]) -> ProblemError:
    """pydantic / FastAPI validation errors → 400 (bad JSON) or 422 (schema) problem."""
    bad_json = [e for e in errors if e.get("type") == "json_invalid"]
    if bad_json:
        reason = (bad_json[0].get("ctx") or {}).get("error") or bad_json[0].get("msg", "")
        return ProblemError(
            "malformed-json",
            f"the body is not valid JSON ({reason}); send a JSON object with Content-Type: "
            "application/json",
        )
    shown = [
        {"loc": _location(e.get("loc", ())), "msg": e.get("msg", ""), "type": e.get("type", "")}
        for e in errors[:20]
    ]
    first = shown[0] if shown else {"loc": "body", "msg": "invalid"}
    more = f" (and {len(errors) - 1} more)" if len(errors) > 1 else ""
    return ProblemError(
        "invalid-request",
        f"{first['loc']}: {first['msg']}{more}; the request schemas are at /docs",
        errors=shown,
    )


def _is_json(content_type: str) -> bool:
    media = content_type.split(";", 1)[0].strip().lower()
    return media == "application/json" or media.endswith("+json")


async def read_json(request: Request, model: type[M]) -> M:
    """The request body as ``model``, or a :class:`ProblemError`."""
    content_type = request.headers.get("content-type")
    if content_type and not _is_json(content_type):
        raise ProblemError(
            "unsupported-media-type",
            f"the body has Content-Type {content_type!r}; send JSON with Content-Type: "
            "application/json",
        )
    try:
        return model.model_validate_json(await request.body())
    except ValidationError as exc:
        raise problem_from_errors(exc.errors(include_url=False)) from None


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

"""The page for people at ``/ui``: its files, and ``GET /ui/session`` for its login.

The page is plain HTML, CSS and JavaScript modules in ``static/`` (package data), drawn with
SVG: no build step, no separate server, nothing fetched from elsewhere at run time (the
Content-Security-Policy sent with every file says so to the browser: scripts, styles and
requests from this origin only). The files are read once, when the router is built, and
served from memory by name: a request can only name one of them, never a path on disk.
They carry an ``ETag`` and ``Cache-Control: no-cache``, so a browser revalidates (a 304)
and picks up a new version of the package at once.

The files hold no data: everything the page shows comes from the API, with the same bearer
tokens. ``GET /ui/session`` is included behind the admin check (a token whenever tokens are
set, ``spectator.service.api.deps.AdminAuth``): the page calls it first, and with tokens set
and no accepted token it shows its login and loads nothing. The token is kept in the
browser's ``sessionStorage`` and sent as ``Authorization: Bearer …``, never in a URL.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from importlib import resources
from importlib.resources.abc import Traversable
from typing import Annotated

import orjson
from fastapi import APIRouter, Path, Request
from starlette.responses import Response

from spectator import __version__
from spectator.service.problem import ProblemError

__all__ = ["PAGE_HEADERS", "StaticFile", "page_router", "session_router", "static_files"]

_TYPES = {
    ".html": "text/html; charset=utf-8",
    ".js": "text/javascript; charset=utf-8",
    ".css": "text/css; charset=utf-8",
    ".svg": "image/svg+xml",
    ".txt": "text/plain; charset=utf-8",
}

#: Sent with every file of the page: nothing but this origin, no framing, no referrer.
PAGE_HEADERS = {
    "Content-Security-Policy": (
        "default-src 'none'; script-src 'self'; style-src 'self'; img-src 'self' data:; "
        "connect-src 'self'; base-uri 'none'; form-action 'none'; frame-ancestors 'none'"
    ),
    "X-Content-Type-Options": "nosniff",
    "Referrer-Policy": "no-referrer",
    "Cache-Control": "no-cache",
}


@dataclass(frozen=True)
class StaticFile:
    body: bytes
    media_type: str
    etag: str


def _walk(folder: Traversable, prefix: str) -> dict[str, StaticFile]:
    files: dict[str, StaticFile] = {}
    for entry in folder.iterdir():
        name = f"{prefix}{entry.name}"
        if entry.name.startswith("."):
            continue
        if entry.is_dir():
            files.update(_walk(entry, f"{name}/"))
            continue
        suffix = entry.name[entry.name.rfind(".") :]
        if suffix not in _TYPES:
            continue
        body = entry.read_bytes()
        etag = f'"{hashlib.sha256(body).hexdigest()[:20]}"'
        files[name] = StaticFile(body, _TYPES[suffix], etag)
    return files


def static_files() -> dict[str, StaticFile]:
    """The page's files by their path under ``static/`` (``index.html``, ``js/app.js``)."""
    return _walk(resources.files("spectator.service.ui").joinpath("static"), "")


def _answer(request: Request, file: StaticFile) -> Response:
    headers = {**PAGE_HEADERS, "ETag": file.etag}
    if file.etag in request.headers.get("if-none-match", ""):
        return Response(status_code=304, headers=headers)
    return Response(file.body, media_type=file.media_type, headers=headers)


def page_router() -> APIRouter:
    """``GET /ui`` (the page) and ``GET /ui/{path}`` (its scripts and styles); open, as they
    hold no data."""
    files = static_files()
    if "index.html" not in files:
        raise RuntimeError("the page's files are missing from the package (static/index.html)")
    router = APIRouter(tags=["page"], include_in_schema=False)

    @router.get("/ui")
    async def page(request: Request) -> Response:
        return _answer(request, files["index.html"])

    @router.get("/ui/{path:path}")
    async def asset(request: Request, path: Annotated[str, Path(max_length=200)]) -> Response:
        file = files.get(path or "index.html")
        if file is None:
            raise ProblemError(
                "not-found",
                f"the page has no file {path!r}: open /ui",
            )
        return _answer(request, file)

    return router


def session_router() -> APIRouter:
    """``GET /ui/session``: whether tokens are set and this request's was accepted (the app
    includes it behind the admin check, so a missing or wrong token is a 401)."""
    router = APIRouter(tags=["page"])

    @router.get(
        "/ui/session",
        summary="For the page's login: 200 when the token is accepted (or none is needed)",
    )
    async def session(request: Request) -> Response:
        settings = request.app.state.spectator.settings
        body = {
            "tokens": bool(settings.api_tokens),
            "auth_scope": settings.auth_scope,
            "version": __version__,
        }
        return Response(orjson.dumps(body), media_type="application/json")

    return router

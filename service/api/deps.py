"""FastAPI dependencies as ``Annotated`` aliases, and bearer-token checks.

Routes declare what they need (``sessions: SessionsDep``) and get the parts of the app's
:class:`AppState`; nothing is a module-level singleton, so two apps with different settings
can live in one process (the tests do).

Tokens (``SPECTATOR_API_TOKENS``) are optional. When set, admin calls need
``Authorization: Bearer <token>``, and with ``SPECTATOR_AUTH_SCOPE=all`` every ``/v1`` call
does. Tokens are compared in constant time against every configured token, and never
logged or echoed.
"""

from __future__ import annotations

import hmac
from typing import Annotated

from fastapi import Depends, Request

from spectator.service.api.state import AppState
from spectator.service.metrics import Metrics
from spectator.service.model_resolver import ModelResolver
from spectator.service.problem import ProblemError
from spectator.service.registry import ModelRegistry
from spectator.service.sessions import SessionService
from spectator.service.settings import Settings

__all__ = [
    "AdminAuth",
    "ClientAuth",
    "MetricsDep",
    "RegistryDep",
    "ResolverDep",
    "SessionsDep",
    "SettingsDep",
    "StateDep",
    "check_client_token",
    "state_of",
]


def state_of(request: Request) -> AppState:
    """The app's state, for the per-step routes, which run no dependencies
    (:class:`spectator.service.api.direct_route.DirectRoute`)."""
    state: AppState = request.app.state.spectator
    return state


# Dependencies are `async def`: FastAPI runs a plain `def` dependency in a thread pool,
# which cost ~100 µs per request here, more than the whole step.
async def get_state(request: Request) -> AppState:
    return state_of(request)


async def get_settings(request: Request) -> Settings:
    return state_of(request).settings


async def get_sessions(request: Request) -> SessionService:
    return state_of(request).sessions


async def get_registry(request: Request) -> ModelRegistry:
    return state_of(request).registry


async def get_resolver(request: Request) -> ModelResolver:
    return state_of(request).resolver


async def get_metrics(request: Request) -> Metrics:
    return state_of(request).metrics


StateDep = Annotated[AppState, Depends(get_state)]
SettingsDep = Annotated[Settings, Depends(get_settings)]
SessionsDep = Annotated[SessionService, Depends(get_sessions)]
RegistryDep = Annotated[ModelRegistry, Depends(get_registry)]
ResolverDep = Annotated[ModelResolver, Depends(get_resolver)]
MetricsDep = Annotated[Metrics, Depends(get_metrics)]


def _check_token(request: Request, settings: Settings) -> None:
    header = request.headers.get("authorization", "")
    scheme, _, given = header.partition(" ")
    ok = False
    if scheme.lower() == "bearer" and given:
        candidate = given.strip().encode()
        for token in settings.api_tokens:
            # `|` not `or`: compare against every token, whichever matches.
            ok |= hmac.compare_digest(candidate, token.get_secret_value().encode())
    if not ok:
        raise ProblemError(
            "unauthorized",
            "this call needs an API token: send the header 'Authorization: Bearer <token>' "
            "with one of the server's SPECTATOR_API_TOKENS"
            if not header
            else "the bearer token was not accepted; check it against SPECTATOR_API_TOKENS",
            headers={"WWW-Authenticate": 'Bearer realm="spectator"'},
        )


async def require_admin(request: Request, settings: SettingsDep) -> None:
    """Admin calls need a token whenever tokens are configured."""
    if settings.api_tokens:
        _check_token(request, settings)


def check_client_token(request: Request, settings: Settings) -> None:
    """Data calls need a token only with ``auth_scope = "all"`` (called directly by the
    per-step routes, which run no dependencies)."""
    if settings.api_tokens and settings.auth_scope == "all":
        _check_token(request, settings)


async def require_client(request: Request, settings: SettingsDep) -> None:
    """:func:`check_client_token` as a dependency, for the other data routes."""
    check_client_token(request, settings)


AdminAuth = Depends(require_admin)
ClientAuth = Depends(require_client)

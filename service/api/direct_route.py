""":class:`DirectRoute`: an ``APIRoute`` that calls its endpoint without FastAPI's
per-request parameter machinery, for the two per-step routes.

FastAPI documents a route from its endpoint's signature and, on every request, solves that
signature: path, query, header and cookie parameters, dependencies, an exit stack for
each. For ``POST /v1/sessions/{id}/steps`` that machinery cost ~70 µs of a ~200 µs request
on this machine, more than the model and the session rules together (measured with the
ASGI app called in-process; docs/benchmarks.md). A ``DirectRoute`` keeps everything that
reads the route (routing, OpenAPI, ``/docs``, response models for documentation) and, per
request, calls ``endpoint(request=request, **path_params)`` directly.

Its endpoints must therefore take only ``request: Request`` and ``str`` path parameters,
read their own body (:func:`spectator.service.api.body.read_json`) and check their own token
(:func:`spectator.service.api.deps.check_client_token`): route or router ``dependencies`` are not
run, so :func:`DirectRoute` refuses them.
"""

from __future__ import annotations

from collections.abc import Callable, Coroutine
from typing import Any

from fastapi.routing import APIRoute
from starlette.requests import Request
from starlette.responses import Response

__all__ = ["DirectRoute"]


class DirectRoute(APIRoute):
    """An ``APIRoute`` whose handler is ``endpoint(request=request, **path_params)``."""

    def __init__(self, path: str, endpoint: Callable[..., Any], **kwargs: Any) -> None:
        if kwargs.get("dependencies"):
            raise ValueError(
                f"DirectRoute {path} does not run dependencies; check in the endpoint instead"
            )
        super().__init__(path, endpoint, **kwargs)

    def get_route_handler(self) -> Callable[[Request], Coroutine[Any, Any, Response]]:
        endpoint = self.endpoint

        async def handler(request: Request) -> Response:
            response: Response = await endpoint(request=request, **request.path_params)
            return response

        return handler

"""The HTTP layer: :func:`spectator.service.api.app.create_app`, routes in
:mod:`spectator.service.api.routes`,
dependencies in :mod:`spectator.service.api.deps`, bodies in
:mod:`spectator.service.api.schemas`."""

__all__: list[str] = []

"""The HTTP layer: :func:`service.api.app.create_app`, routes in :mod:`service.api.routes`,
dependencies in :mod:`service.api.deps`, bodies in :mod:`service.api.schemas`."""

__all__: list[str] = []

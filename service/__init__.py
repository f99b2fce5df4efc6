"""The reward service: a FastAPI app serving reward-model checkpoints with per-episode state.

Holds (see docs/service.md for the HTTP API):

- :func:`create_app` (in :mod:`service.api.app`): the ASGI app factory; ``Settings`` is read
  from ``SPECTATOR_*`` once and injected.
- :class:`Settings`: every option, with safe defaults.
- The parts behind the routes: :class:`~service.registry.ModelRegistry` (checkpoints by
  name and version), :class:`~service.sessions.SessionService` (the step-index rules),
  the session stores (:mod:`service.memory_store`, :mod:`service.redis_store`) and the
  :class:`~service.batcher.MicroBatcher`.

Example:
    >>> from service import Settings, create_app
    >>> app = create_app(Settings(models_dir="models/checkpoints"))
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

__version__ = "0.1.0"

from service.settings import Settings

if TYPE_CHECKING:
    from service.api.app import create_app

__all__ = ["Settings", "__version__", "create_app"]


def __getattr__(name: str) -> Any:
    # create_app loads torch; importing `service.settings` (as `spectator serve`'s supervisor
    # process does) must not.
    if name == "create_app":
        from service.api.app import create_app

        return create_app
    raise AttributeError(f"module 'service' has no attribute {name!r}")

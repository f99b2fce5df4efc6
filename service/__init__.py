"""The reward service: a FastAPI app serving reward-model checkpoints with per-episode state.

Holds (see docs/guide/service.md for the HTTP API):

- :func:`create_app` (in :mod:`spectator.service.api.app`): the ASGI app factory;
  ``Settings`` is read from ``SPECTATOR_*`` once and injected.
- :class:`Settings`: every option, with safe defaults.
- The parts behind the routes: :class:`~spectator.service.registry.ModelRegistry` (checkpoints
  by name and version), :class:`~spectator.service.sessions.SessionService` (the step-index
  rules), the session stores (:mod:`spectator.service.memory_store`,
  :mod:`spectator.service.redis_store`) and the :class:`~spectator.service.batcher.MicroBatcher`.

Example:
    >>> from spectator.service import Settings, create_app
    >>> app = create_app(Settings(models_dir="models/checkpoints"))
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from spectator import __version__
from spectator.service.settings import Settings

if TYPE_CHECKING:
    from spectator.service.api.app import create_app

__all__ = ["Settings", "__version__", "create_app"]


def __getattr__(name: str) -> Any:
    # create_app loads torch; importing `spectator.service.settings` (as `spectator serve`'s
    # supervisor process does) must not.
    if name == "create_app":
        from spectator.service.api.app import create_app

        return create_app
    raise AttributeError(f"module 'service' has no attribute {name!r}")

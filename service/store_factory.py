"""Opening the session store the settings name: :func:`open_store`.

It sits above the :class:`~spectator.service.session_store.SessionStore` protocol and both
of its implementations (:class:`~spectator.service.memory_store.MemorySessionStore`, the
default, and :class:`~spectator.service.redis_store.RedisSessionStore`), so that the
protocol's module imports neither of them.
"""

from __future__ import annotations

import time
from collections.abc import Callable

from spectator.service.memory_store import MemorySessionStore
from spectator.service.redis_store import RedisSessionStore
from spectator.service.session_store import SessionStore
from spectator.service.settings import Settings

__all__ = ["open_store"]


def open_store(settings: Settings, clock: Callable[[], float] = time.time) -> SessionStore:
    """The store ``settings.session_store`` names (no connection is made yet)."""
    if settings.uses_redis:
        return RedisSessionStore.from_settings(settings, clock)
    return MemorySessionStore.from_settings(settings, clock)

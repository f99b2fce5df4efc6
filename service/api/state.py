"""What one app instance holds: :class:`AppState`, built by ``create_app`` and kept on
``app.state.spectator``; dependencies in :mod:`spectator.service.api.deps` hand its parts to routes.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

from spectator.service.batcher import MicroBatcher
from spectator.service.metrics import Metrics
from spectator.service.model_resolver import ModelResolver
from spectator.service.registry import ModelRegistry
from spectator.service.session_store import SessionStore
from spectator.service.sessions import SessionService
from spectator.service.settings import Settings
from spectator.service.store_factory import open_store
from spectator.service.version_pins import version_pins_of

__all__ = ["AppState"]


@dataclass
class AppState:
    """The settings and the long-lived objects built from them."""

    settings: Settings
    registry: ModelRegistry
    resolver: ModelResolver
    store: SessionStore
    sessions: SessionService
    metrics: Metrics
    batcher: MicroBatcher | None
    clock: Callable[[], float] = field(default=time.time)

    @classmethod
    def build(cls, settings: Settings, clock: Callable[[], float] = time.time) -> AppState:
        metrics = Metrics()
        store = open_store(settings, clock)
        # The store's record of which weights each name@version was first served with
        # (shared by every worker with the Redis store): a version's weights never change.
        registry = ModelRegistry(settings.models_dir, pins=version_pins_of(store))
        resolver = ModelResolver(registry)
        batcher = None
        if settings.microbatch:
            batcher = MicroBatcher(
                settings.microbatch_window_ms / 1000,
                settings.microbatch_max,
                metrics.batch_size.labels("microbatch").observe,
            )
        sessions = SessionService(settings, resolver, store, metrics, batcher, clock)
        return cls(settings, registry, resolver, store, sessions, metrics, batcher, clock)

"""The API's routers, one module per resource: health, models, sessions, steps, rewards, admin."""

from spectator.service.api.routes import admin, health, models, rewards, sessions, steps

__all__ = ["admin", "health", "models", "rewards", "sessions", "steps"]

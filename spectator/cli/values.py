"""Checks of option values the commands share (``typer`` callbacks)."""

from __future__ import annotations

import typer

__all__ = ["positive"]


def positive(value: float | None) -> float | None:
    """A number given must be above 0 (``None``: not given)."""
    if value is not None and not value > 0:
        raise typer.BadParameter(f"must be positive, not {value}")
    return value

"""The shared record of which weights each ``name@version`` is: :class:`VersionPins`.

A session pins ``name@version``; with several workers, or after a restart, the worker that
steps it may never have loaded the weights the session began on. So the first worker to
serve a version records its content hash (the checkpoint's verified ``content_hash``) in a
store every worker shares, and every worker compares the file it loads with that record:
other weights under a recorded ``name@version`` are refused
(:class:`spectator.service.registry.ModelRegistry`). The record is never overwritten and never
expires: a version's weights can never change; new weights are a new version.

:class:`RedisVersionPins` keeps it beside the Redis session store's keys, under its prefix P::

    P versions   hash {"<name>@<version>": "sha256:<hex>"}, no expiry; HSETNX per field

To reset one version on purpose (a test deployment; never one whose sessions may still run),
``HDEL P versions <name>@<version>`` and restart the workers. The in-memory store needs no
shared record: its sessions live and die with one process, whose registry keeps its own.

Exceptions:

    VersionPinsUnavailableError     the shared store does not answer
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Protocol, runtime_checkable

import redis.asyncio as aioredis
from redis.exceptions import RedisError

__all__ = ["RedisVersionPins", "VersionPins", "VersionPinsUnavailableError", "version_pins_of"]


class VersionPinsUnavailableError(Exception):
    """The shared record cannot be read or written (Redis does not answer)."""


@runtime_checkable
class VersionPins(Protocol):
    """The content hash each ``name@version`` was first served with, shared by workers."""

    async def claim(self, hashes: Mapping[str, str]) -> dict[str, str]:
        """Records ``ref → hash`` for each ref not recorded yet, atomically; returns the
        recorded hash of every ref (the one given, or the earlier one where they differ).
        Raises :class:`VersionPinsUnavailableError`."""
        ...


class RedisVersionPins:
    """The record in one Redis hash, ``<prefix>versions``."""

    def __init__(self, client: aioredis.Redis, prefix: str) -> None:
        self._redis = client
        self.key = f"{prefix}versions"

    async def claim(self, hashes: Mapping[str, str]) -> dict[str, str]:
        if not hashes:
            return {}
        refs = sorted(hashes)
        try:
            async with self._redis.pipeline(transaction=True) as pipe:
                for ref in refs:
                    pipe.hsetnx(self.key, ref, hashes[ref])
                pipe.hmget(self.key, refs)
                replies = await pipe.execute()
        except (RedisError, OSError) as exc:
            raise VersionPinsUnavailableError(f"Redis does not answer: {exc}") from exc
        recorded: dict[str, str] = {}
        for ref, value in zip(refs, replies[-1], strict=True):
            if value is None:  # cannot happen after HSETNX in the same transaction
                raise VersionPinsUnavailableError(f"Redis lost the record of {ref}")
            recorded[ref] = value.decode() if isinstance(value, bytes) else str(value)
        return recorded


def version_pins_of(store: object) -> VersionPins | None:
    """The shared record a session store carries (``store.version_pins``), if any."""
    pins = getattr(store, "version_pins", None)
    return pins if isinstance(pins, VersionPins) else None

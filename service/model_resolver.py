"""From a request's model reference to a :class:`ServedModel`, with the service's errors.

Holds :class:`ModelResolver`. New sessions and ``/v1/rewards`` get the latest listed version
of a name unless the request pins one (``key-csc@2`` or ``"version": 2``). Existing
sessions get exactly the version they were created on, retired or not.

With several workers each one polls the directory on its own, so a session created on a
version that one worker has just found may reach a worker that has not scanned yet: a miss
triggers a rescan (at most one per ``refresh_gap_s``, so unknown names cannot make the
server rescan in a loop) before the answer is 404 or 410.

A version is the same weights on every worker (:mod:`spectator.service.version_pins`): one
whose file holds other weights than the version was first served with is refused, and a
request that names it, or a session pinned to it on a worker that does not hold its first
weights, gets 410 ``model-version-retired`` with a detail that says so. A version this
worker loaded while the shared record did not answer is checked before its first use; until
the store answers, that is 503 ``store-unavailable``.
"""

from __future__ import annotations

import time

from spectator.service.problem import ProblemError
from spectator.service.registry import ModelRegistry, VersionConflict
from spectator.service.served_model import ServedModel, parse_model_ref
from spectator.service.version_pins import VersionPinsUnavailableError

__all__ = ["ModelResolver"]


class ModelResolver:
    """Looks models up in a :class:`ModelRegistry`; raises :class:`ProblemError`."""

    def __init__(self, registry: ModelRegistry, refresh_gap_s: float = 1.0) -> None:
        self.registry = registry
        self.refresh_gap_s = refresh_gap_s
        self._last_refresh = 0.0

    def check_loaded(self) -> None:
        """503 ``models-loading`` until the registry's first scan has finished."""
        if not self.registry.loaded:
            raise ProblemError(
                "models-loading",
                "the server is still loading its models; retry in a second (GET /readyz "
                "answers 200 once they are loaded)",
                headers={"Retry-After": "1"},
            )

    async def _maybe_refresh(self) -> bool:
        now = time.monotonic()
        if now - self._last_refresh < self.refresh_gap_s:
            return False
        self._last_refresh = now
        await self.registry.refresh()
        return True

    @staticmethod
    def _refused(conflict: VersionConflict, session: bool = False) -> ProblemError:
        if session:
            what = f"this session runs on {conflict.ref}, which this server refuses"
            then = "start a new session and replay the episode's observations from t = 0"
        else:
            what = f"{conflict.ref} is not served"
            then = "GET /v1/models lists the versions served"
        return ProblemError(
            "model-version-retired",
            f"{what}: {conflict.reason(for_client=True)}. {then}",
            model=conflict.name,
            version=conflict.version,
            content_hash=conflict.recorded,
            refused_hash=conflict.found,
        )

    async def _check(self, served: ServedModel) -> None:
        """Checks a pending version against the shared record (one round trip)."""
        try:
            await self.registry.check_pending()
        except VersionPinsUnavailableError as exc:
            raise ProblemError(
                "store-unavailable",
                f"{served.ref} cannot be checked against the shared record of model versions "
                f"({exc}); retry shortly",
                headers={"Retry-After": "1"},
            ) from None

    def _unknown(self, name: str, version: int | None = None) -> ProblemError:
        refused = self.registry.refusal(name, version)
        if refused is not None:
            return self._refused(refused)
        served = ", ".join(self.registry.names()) or "none yet"
        return ProblemError(
            "model-not-found",
            f"no model named {name!r}; this server serves: {served} (GET /v1/models)",
            model=name,
        )

    def _lookup(self, name: str, version: int | None) -> ServedModel | ProblemError:
        if version is None:
            latest = self.registry.latest(name)
            return latest if latest is not None else self._unknown(name)
        versions = self.registry.versions(name)
        if not versions:
            return self._unknown(name, version)
        if version in versions:
            return versions[version]
        refused = self.registry.refusal(name, version)
        if refused is not None:
            return self._refused(refused)
        listed = ", ".join(str(v) for v in sorted(versions))
        return ProblemError(
            "model-version-not-found",
            f"{name} has no version {version}; it has versions {listed} (GET /v1/models/{name})",
            model=name,
            versions=sorted(versions),
        )

    async def resolve(self, ref: str, version: int | None = None) -> ServedModel:
        """The version a new session or a scoring request should use."""
        self.check_loaded()
        name, pinned = parse_model_ref(ref, version)
        found = self._lookup(name, pinned)
        if isinstance(found, ProblemError) and await self._maybe_refresh():
            found = self._lookup(name, pinned)
        for _ in range(3):  # one check settles every pending version
            if not (isinstance(found, ServedModel) and self.registry.is_pending(found)):
                break
            await self._check(found)
            found = self._lookup(name, pinned)
        else:
            raise ProblemError(
                "store-unavailable",
                f"{name}: the versions found keep changing; retry shortly",
                headers={"Retry-After": "1"},
            )
        if isinstance(found, ProblemError):
            raise found
        return found

    async def pinned(self, name: str, version: int) -> ServedModel:
        """Exactly ``name@version``, for a session that began on it."""
        served = self.registry.get(name, version)
        if served is None:
            self.check_loaded()
            if await self._maybe_refresh():
                served = self.registry.get(name, version)
        if served is not None and self.registry.is_pending(served):
            await self._check(served)
            served = self.registry.get(name, version)
        if served is None:
            refused = self.registry.refusal(name, version)
            if refused is not None:
                raise self._refused(refused, session=True)
            latest = self.registry.latest(name)
            now = f"; new sessions get {latest.ref}" if latest is not None else ""
            raise ProblemError(
                "model-version-retired",
                f"this session runs on {name}@{version}, which this server no longer "
                f"serves{now}: start a new session and replay the episode",
                model=name,
                version=version,
            )
        return served

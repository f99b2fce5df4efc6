"""The model registry: every checkpoint under a directory, by name and version.

Layout: any ``*.safetensors`` file under the directory, at any depth, is a candidate; its
name (``<task>-<arch>``) and version come from its verified metadata, never from the path.
The layout the shipped checkpoints use, and the one to use by hand, is::

    <models_dir>/<task>-<arch>/v<version>.safetensors     e.g. key-csc/v2.safetensors

Hidden files and folders (``.name``) are skipped, symlinked folders are not followed, and a
file that fails to load (bad hash, pickle, unknown format) is logged and skipped: one bad
file never stops the others from being served. (The layout is the one that shipping
writes, :mod:`spectator.training.shipping`.)

A (name, version) is immutable once loaded: a second file claiming it with other content is
refused (bump the version instead), because pinned sessions rely on the weights they began
with. A version whose file disappears is *retired*: unlisted, no new sessions, but sessions
already pinned to it in this process keep stepping.

:meth:`ModelRegistry.scan` does the file work (call it in a thread); readers only ever see a
complete snapshot, swapped in one assignment.
"""

from __future__ import annotations

import asyncio
import logging
import os
import threading
from dataclasses import dataclass, field
from pathlib import Path

from spectator.models import CheckpointError, load_checkpoint
from spectator.service.served_model import NAME_PATTERN, ServedModel

__all__ = ["ModelRegistry", "ScanReport"]

log = logging.getLogger(__name__)

_Signature = tuple[int, int]  # (mtime_ns, size)


@dataclass
class ScanReport:
    """What one scan changed: ``name@version`` lists and per-file errors."""

    added: list[str] = field(default_factory=list)
    retired: list[str] = field(default_factory=list)
    errors: dict[str, str] = field(default_factory=dict)
    models: int = 0
    versions: int = 0


@dataclass(frozen=True)
class _Snapshot:
    listed: dict[str, dict[int, ServedModel]]  # name → version → model, files present
    every: dict[tuple[str, int], ServedModel]  # listed and retired


class ModelRegistry:
    """Checkpoints under ``directory``; ``scan()`` loads new files, lookups read a snapshot."""

    def __init__(self, directory: Path) -> None:
        self.directory = directory
        self._snapshot = _Snapshot({}, {})
        self._files: dict[Path, tuple[_Signature, ServedModel | None]] = {}
        self._lock = threading.Lock()
        self._async_lock: asyncio.Lock | None = None
        self.loaded = False
        self.last_report = ScanReport()

    # -- lookups (event-loop thread; never touch files) -------------------------------------
    def names(self) -> list[str]:
        return sorted(self._snapshot.listed)

    def versions(self, name: str) -> dict[int, ServedModel]:
        """The listed versions of ``name`` (empty if unknown)."""
        return dict(self._snapshot.listed.get(name, {}))

    def latest(self, name: str) -> ServedModel | None:
        versions = self._snapshot.listed.get(name)
        return versions[max(versions)] if versions else None

    def get(self, name: str, version: int) -> ServedModel | None:
        """A listed or retired version (for pinned sessions)."""
        return self._snapshot.every.get((name, version))

    def is_listed(self, model: ServedModel) -> bool:
        return self._snapshot.listed.get(model.name, {}).get(model.version) is model

    def __len__(self) -> int:
        return sum(len(v) for v in self._snapshot.listed.values())

    async def refresh(self) -> ScanReport:
        """Rescans in a worker thread; concurrent callers share one scan at a time."""
        if self._async_lock is None:
            self._async_lock = asyncio.Lock()
        async with self._async_lock:
            return await asyncio.to_thread(self.scan)

    # -- scanning (any thread) --------------------------------------------------------------
    def scan(self) -> ScanReport:
        """Loads new or changed files, retires vanished ones, swaps in a new snapshot."""
        with self._lock:
            report = self._scan_locked()
            self.loaded = True
            self.last_report = report
            return report

    def _candidates(self) -> list[Path]:
        found: list[Path] = []
        if not self.directory.is_dir():
            return found
        for root, dirs, files in os.walk(self.directory, followlinks=False):
            dirs[:] = sorted(d for d in dirs if not d.startswith("."))
            found += [
                Path(root) / f
                for f in sorted(files)
                if f.endswith(".safetensors") and not f.startswith(".")
            ]
        return found

    def _scan_locked(self) -> ScanReport:
        report = ScanReport()
        old = self._snapshot
        listed: dict[str, dict[int, ServedModel]] = {}
        files: dict[Path, tuple[_Signature, ServedModel | None]] = {}
        for path in self._candidates():
            try:
                st = path.stat()
            except OSError as exc:
                report.errors[str(path)] = f"cannot stat: {exc}"
                continue
            signature = (st.st_mtime_ns, st.st_size)
            known = self._files.get(path)
            if known is not None and known[0] == signature:
                served = known[1]
            else:
                served = self._load(path, report)
            files[path] = (signature, served)
            if served is None:
                continue
            key = (served.name, served.version)
            existing = old.every.get(key) or listed.get(served.name, {}).get(served.version)
            if existing is not None and existing is not served:
                if existing.content_hash != served.content_hash:
                    message = (
                        f"{served.ref} is already served from {existing.path} with other "
                        f"weights; a version never changes: save it as a new version"
                    )
                    report.errors[str(path)] = message
                    log.error("model registry: %s: %s", path, message)
                served = existing
                files[path] = (signature, served)
            listed.setdefault(served.name, {})[served.version] = served
        every = dict(old.every)
        for name, versions in listed.items():
            for version, served in versions.items():
                if (name, version) not in old.every:
                    report.added.append(served.ref)
                every[(name, version)] = served
        for (name, version), served in old.every.items():
            was_listed = version in old.listed.get(name, {})
            if was_listed and version not in listed.get(name, {}):
                report.retired.append(served.ref)
                log.warning(
                    "model registry: %s retired (its file %s is gone)", served.ref, served.path
                )
        self._files = files
        self._snapshot = _Snapshot(listed, every)
        report.models = len(listed)
        report.versions = sum(len(v) for v in listed.values())
        for ref in report.added:
            log.info("model registry: serving %s", ref)
        return report

    def _load(self, path: Path, report: ScanReport) -> ServedModel | None:
        try:
            served = ServedModel.from_checkpoint(load_checkpoint(path))
        except CheckpointError as exc:
            report.errors[str(path)] = str(exc)
            log.warning("model registry: skipping %s: %s", path, exc)
            return None
        except (OSError, ValueError, KeyError, TypeError, RuntimeError) as exc:
            report.errors[str(path)] = f"cannot load: {exc}"
            log.warning("model registry: skipping %s: %s", path, exc)
            return None
        if not NAME_PATTERN.fullmatch(served.name):
            message = (
                f"its name {served.name!r} is not <task>-<arch> in lower case letters, digits, "
                "'_' and '-'"
            )
            report.errors[str(path)] = message
            log.warning("model registry: skipping %s: %s", path, message)
            return None
        return served

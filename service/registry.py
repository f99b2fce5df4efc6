"""The model registry: every checkpoint under a directory, by name and version.

Layout: any ``*.safetensors`` file under the directory, at any depth, is a candidate; its
name (``<task>-<arch>``) and version come from its verified metadata, never from the path.
The layout the shipped checkpoints use, and the one to use by hand, is::

    <models_dir>/<task>-<arch>/v<version>.safetensors     e.g. key-csc/v2.safetensors

Hidden files and folders (``.name``) are skipped, symlinked folders are not followed, and a
file that fails to load (bad hash, pickle, unknown format) is logged and skipped: one bad
file never stops the others from being served. (The layout is the one that shipping
writes, :mod:`spectator.training.shipping`.)

A (name, version) is immutable: it is bound to the content hash it is first served with,
and a file claiming it with other weights is refused (a :class:`VersionConflict`; bump the
version instead), because pinned sessions rely on the weights they began with. The binding
is kept in this process (so a version retired and restored with other weights, or a file
replaced in place, is refused) and, given a :class:`~spectator.service.version_pins.
VersionPins` (the Redis session store's), in the store every worker shares, where it
outlives restarts: :meth:`ModelRegistry.refresh` claims the hash of each version new to this
process there before it serves it, and a version it could not claim (the store did not
answer; or read by a bare :meth:`ModelRegistry.scan`) is *pending*, checked before its first
use (:meth:`ModelRegistry.check_pending`). A refused version is not served: unlisted, and not
available to sessions pinned to it, unless this process already holds its first weights.

A version whose file disappears (or now holds other weights) is *retired*: unlisted, no new
sessions, but sessions already pinned to it in this process keep stepping on the weights
they began with.

File work runs in a worker thread (``refresh``; a bare ``scan`` in the caller's thread);
readers only ever see a complete snapshot, swapped in one assignment.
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
from spectator.service.version_pins import VersionPins, VersionPinsUnavailableError

__all__ = ["ModelRegistry", "ScanReport", "VersionConflict"]

log = logging.getLogger(__name__)

_Signature = tuple[int, int]  # (mtime_ns, size)
_Key = tuple[str, int]  # (name, version)


@dataclass
class ScanReport:
    """What one scan changed: ``name@version`` lists and per-file errors."""

    added: list[str] = field(default_factory=list)
    retired: list[str] = field(default_factory=list)
    errors: dict[str, str] = field(default_factory=dict)
    models: int = 0
    versions: int = 0


@dataclass(frozen=True)
class VersionConflict:
    """A file refused: its ``name@version`` is bound to other weights.

    ``first_path`` is the file this process first served the version from; None when the
    binding came from the shared record (another worker, or before a restart).
    """

    name: str
    version: int
    path: Path
    found: str
    recorded: str
    first_path: Path | None

    @property
    def ref(self) -> str:
        return f"{self.name}@{self.version}"

    def reason(self, *, for_client: bool = False) -> str:
        """Why the file is refused; ``for_client`` leaves the server's paths out."""
        if self.first_path is None:
            where = "recorded in the shared session store"
        elif for_client:
            where = "when this server first loaded it"
        elif self.first_path == self.path:
            where = "from this same file"
        else:
            where = f"from {self.first_path}"
        subject = f"the file of {self.ref}" if for_client else self.ref
        return (
            f"{subject} holds other weights ({self.found}) than the ones {self.ref} was first "
            f"served with ({self.recorded}, {where}); a version never changes: restore the "
            "original file, or save these weights as a new version"
        )


@dataclass(frozen=True)
class _Snapshot:
    listed: dict[str, dict[int, ServedModel]]  # name → version → model, files present
    every: dict[_Key, ServedModel]  # listed and retired
    pending: frozenset[ServedModel] = frozenset()  # not yet checked against the shared record
    refused: dict[Path, VersionConflict] = field(default_factory=dict)  # by the refused file


_Entry = tuple[Path, _Signature, ServedModel | None]  # a candidate file, loaded or not


class ModelRegistry:
    """Checkpoints under ``directory``; ``scan()`` loads new files, lookups read a snapshot.

    ``pins``: the shared record of each version's content hash (None: this process only).
    """

    def __init__(self, directory: Path, pins: VersionPins | None = None) -> None:
        self.directory = directory
        self.pins = pins
        self._snapshot = _Snapshot({}, {})
        self._files: dict[Path, tuple[_Signature, ServedModel | None]] = {}
        self._bound: dict[_Key, tuple[str, Path | None]] = {}  # key → (hash, first file)
        self._checked: set[_Key] = set()  # bindings the shared record agrees with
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

    def is_pending(self, model: ServedModel) -> bool:
        """Whether ``model`` must be checked (:meth:`check_pending`) before it is used."""
        return model in self._snapshot.pending

    def refusal(self, name: str, version: int | None = None) -> VersionConflict | None:
        """Why a file claiming ``name@version`` (any version: the highest) is refused."""
        found = [
            c
            for c in self._snapshot.refused.values()
            if c.name == name and (version is None or c.version == version)
        ]
        return max(found, key=lambda c: (c.version, str(c.path))) if found else None

    def __len__(self) -> int:
        return sum(len(v) for v in self._snapshot.listed.values())

    # -- scanning ---------------------------------------------------------------------------
    async def refresh(self) -> ScanReport:
        """Rescans: reads files in a worker thread, claims the versions new to this process
        in the shared record, then swaps in the snapshot; one refresh at a time."""
        async with self._locked():
            entries, errors = await asyncio.to_thread(self._read)
            try:
                await self._claim(entries)
            except VersionPinsUnavailableError as exc:
                log.warning(
                    "model registry: cannot check new versions against the shared record "
                    "(%s); each is checked before its first use",
                    exc,
                )
            with self._lock:
                report = self._apply(entries, errors)
                self.loaded = True
                self.last_report = report
            return report

    async def check_pending(self) -> None:
        """Checks every pending version against the shared record: a match is served, other
        weights are refused. Raises :class:`~spectator.service.version_pins.
        VersionPinsUnavailableError` if the shared store does not answer."""
        async with self._locked():
            if not self._snapshot.pending:
                return
            with self._lock:
                entries = [(path, sig, served) for path, (sig, served) in self._files.items()]
            await self._claim(entries)
            with self._lock:
                self._apply(entries, {})

    def scan(self) -> ScanReport:
        """Loads new or changed files, retires vanished ones, swaps in a new snapshot (any
        thread). With a shared record, versions new to this process are left pending:
        :meth:`refresh` claims them at once."""
        with self._lock:
            entries, errors = self._read_locked()
            report = self._apply(entries, errors)
            self.loaded = True
            self.last_report = report
            return report

    def _locked(self) -> asyncio.Lock:
        if self._async_lock is None:
            self._async_lock = asyncio.Lock()
        return self._async_lock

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

    def _read(self) -> tuple[list[_Entry], dict[str, str]]:
        with self._lock:
            return self._read_locked()

    def _read_locked(self) -> tuple[list[_Entry], dict[str, str]]:
        """Every candidate file, loaded unless unchanged since the last read."""
        entries: list[_Entry] = []
        report = ScanReport()
        for path in self._candidates():
            try:
                st = path.stat()
            except OSError as exc:
                report.errors[str(path)] = f"cannot stat: {exc}"
                continue
            signature = (st.st_mtime_ns, st.st_size)
            known = self._files.get(path)
            if known is not None and known[0] == signature:
                entries.append((path, signature, known[1]))
            else:
                entries.append((path, signature, self._load(path, report)))
        return entries, report.errors

    async def _claim(self, entries: list[_Entry]) -> None:
        """Claims, in the shared record, the hash of each version this process has not
        checked yet (its binding here, else its first file in path order), and binds each
        version to the hash recorded there."""
        if self.pins is None:
            return
        claims: dict[str, tuple[_Key, str, Path]] = {}
        with self._lock:
            for path, _, served in entries:
                if served is None or served.ref in claims:
                    continue
                key = (served.name, served.version)
                if key not in self._checked:
                    bound = self._bound.get(key)
                    claims[served.ref] = (key, bound[0] if bound else served.content_hash, path)
            for served in self._snapshot.pending:
                key = (served.name, served.version)
                if served.ref not in claims and key not in self._checked:
                    claims[served.ref] = (key, self._bound[key][0], served.path)
        if not claims:
            return
        recorded = await self.pins.claim({ref: c[1] for ref, c in claims.items()})
        with self._lock:
            for ref, (key, claimed, path) in claims.items():
                bound = self._bound.get(key)
                if bound is None or bound[0] != recorded[ref]:
                    self._bound[key] = (recorded[ref], path if recorded[ref] == claimed else None)
                self._checked.add(key)

    def _conflict(self, served: ServedModel, path: Path) -> VersionConflict | None:
        bound = self._bound.get((served.name, served.version))
        if bound is None or bound[0] == served.content_hash:
            return None
        return VersionConflict(
            served.name, served.version, path, served.content_hash, bound[0], bound[1]
        )

    def _apply(self, entries: list[_Entry], errors: dict[str, str]) -> ScanReport:
        """The new snapshot from the files read, under the bindings (holding ``_lock``)."""
        report = ScanReport(errors=dict(errors))
        old = self._snapshot
        listed: dict[str, dict[int, ServedModel]] = {}
        files: dict[Path, tuple[_Signature, ServedModel | None]] = {}
        refused: dict[Path, VersionConflict] = {}
        for path, signature, served in entries:
            files[path] = (signature, served)
            if served is None:
                continue
            conflict = self._conflict(served, path)
            if conflict is not None:
                refused[path] = conflict
                report.errors[str(path)] = conflict.reason()
                if old.refused.get(path) != conflict:
                    log.error("model registry: refusing %s: %s", path, conflict.reason())
                continue
            key = (served.name, served.version)
            existing = old.every.get(key) or listed.get(served.name, {}).get(served.version)
            if existing is not None and existing.content_hash == served.content_hash:
                served = existing
                files[path] = (signature, served)
            self._bound.setdefault(key, (served.content_hash, path))
            listed.setdefault(served.name, {})[served.version] = served
        # A version retired here stays for its sessions, unless the shared record refused it.
        every = {
            key: served
            for key, served in old.every.items()
            if self._bound.get(key, ("",))[0] == served.content_hash
        }
        for name, versions in listed.items():
            for version, served in versions.items():
                if old.every.get((name, version)) is not served:
                    report.added.append(served.ref)
                every[(name, version)] = served
        for (name, version), served in old.every.items():
            was_listed = version in old.listed.get(name, {})
            if was_listed and listed.get(name, {}).get(version) is not served:
                report.retired.append(served.ref)
                why = "now holds other weights" if served.path in refused else "is gone"
                log.warning(
                    "model registry: %s retired (its file %s %s)", served.ref, served.path, why
                )
        pending = frozenset(
            served
            for key, served in every.items()
            if self.pins is not None and key not in self._checked
        )
        self._files = files
        self._snapshot = _Snapshot(listed, every, pending, refused)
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

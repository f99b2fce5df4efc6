"""The checkpoint file format, readable without torch.

A checkpoint is one ``.safetensors`` file: the weights, and in the header's
``__metadata__`` the JSON metadata under the key ``spectator`` (architecture and sizes, obs
names, normaliser, label scale, task, training config, seed, metrics, created-at, version,
content hash). One file means weights and metadata can never be mismatched, and the file is
written atomically. An ensemble's file holds every member (``members``: K, ``member_models``:
each member's config; tensors ``members.<k>.<name>``), all under the one content hash.

Holds :func:`read_checkpoint` (header, metadata and verified hash, from raw bytes),
:func:`content_hash`, :func:`refuse_unsafe` and the errors :class:`CheckpointError`,
:class:`UnsafeCheckpointError`, :class:`CheckpointIntegrityError`.

The content hash is SHA-256 over the canonical JSON of the metadata (without the hash
itself) and, tensor by tensor in name order, the name, dtype, shape and raw bytes. It is
computed from what the file holds, never from the file layout, so it can be checked by any
reader.
"""

from __future__ import annotations

import hashlib
import json
import struct
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

__all__ = [
    "FORMAT",
    "FORMAT_VERSION",
    "SINGLE_MODEL_FORMAT_VERSION",
    "CheckpointError",
    "CheckpointIntegrityError",
    "RawCheckpoint",
    "UnsafeCheckpointError",
    "content_hash",
    "read_checkpoint",
    "refuse_unsafe",
    "served_name",
]

FORMAT = "spectator-checkpoint"
#: The newest format this code reads. 1: one model; 2: an ensemble (``members``, its members'
#: configs in ``member_models``, tensors ``members.<k>.…``). A file records the oldest format
#: that describes it, so single-model files stay 1 and older readers keep loading them, and
#: an older reader refuses an ensemble file as "written by a newer Spectator".
FORMAT_VERSION = 2
SINGLE_MODEL_FORMAT_VERSION = 1
METADATA_KEY = "spectator"
_MAX_HEADER = 16 * 1024 * 1024
_PICKLE_SUFFIXES = {".pt", ".pth", ".pkl", ".pickle", ".ckpt", ".bin", ".joblib"}


class CheckpointError(ValueError):
    """A checkpoint that cannot be used; the message says why and what to do."""


class UnsafeCheckpointError(CheckpointError):
    """A pickle-based file: loading it could run arbitrary code, so it is never opened."""


class CheckpointIntegrityError(CheckpointError):
    """The content hash does not match: the file was changed after it was written."""


@dataclass(frozen=True)
class RawCheckpoint:
    """A checkpoint's parts as stored: metadata, the tensor index and the file's bytes."""

    path: Path
    metadata: dict[str, Any]
    tensors: dict[str, tuple[str, list[int], bytes]]
    data: bytes


def content_hash(
    metadata: Mapping[str, Any], tensors: Mapping[str, tuple[str, list[int], bytes]]
) -> str:
    """``sha256:<hex>`` of the metadata (its ``content_hash`` left out) and the tensors."""
    digest = hashlib.sha256()
    meta = {k: v for k, v in metadata.items() if k != "content_hash"}
    digest.update(json.dumps(meta, sort_keys=True, separators=(",", ":")).encode())
    for name in sorted(tensors):
        dtype, shape, raw = tensors[name]
        digest.update(json.dumps([name, dtype, list(shape)]).encode())
        digest.update(raw)
    return "sha256:" + digest.hexdigest()


def served_name(metadata: Mapping[str, Any]) -> str:
    """The name a checkpoint is served under, from its metadata: ``<task>-<arch>``, or
    ``<task>-<variant>-<arch>`` where it has a ``variant`` (every ensemble: ``key-ens-csc``)."""
    variant = metadata.get("variant")
    middle = f"-{variant}" if variant else ""
    return f"{metadata['task']}{middle}-{metadata['model']['arch']}"


def _looks_like_safetensors(blob: bytes) -> bool:
    """An 8-byte little-endian header length that fits the file, then a JSON object."""
    if len(blob) < 9:
        return False
    (header_len,) = struct.unpack("<Q", blob[:8])
    return 2 <= header_len <= min(_MAX_HEADER, len(blob) - 8) and blob[8:9] == b"{"


def refuse_unsafe(path: Path, blob: bytes) -> None:
    """Raises :class:`UnsafeCheckpointError` for pickles and torch.save archives.

    A safetensors file starts with its header length, which can begin with the bytes of
    pickle's magic (0x80, protocol ≤ 5): the magic is only trusted once the bytes have been
    ruled out as a safetensors header.
    """
    if path.suffix.lower() not in _PICKLE_SUFFIXES and _looks_like_safetensors(blob):
        return
    pickle_magic = blob[:1] == b"\x80" and len(blob) > 1 and blob[1] <= 5
    zip_archive = blob[:4] == b"PK\x03\x04"  # torch.save writes a zip of pickles
    if path.suffix.lower() in _PICKLE_SUFFIXES or pickle_magic or zip_archive:
        raise UnsafeCheckpointError(
            f"refusing to load {path}: it looks like a pickle (torch.save / pickle) file, and "
            "unpickling can run arbitrary code. Spectator checkpoints are .safetensors files "
            "with JSON metadata, written by `spectator train` or models.save_checkpoint; load "
            "the weights yourself in a trusted environment and save them with "
            "spectator.models.save_checkpoint."
        )


def read_checkpoint(path: str | Path, *, verify: bool = True) -> RawCheckpoint:
    """Reads and (by default) verifies a checkpoint without torch."""
    path = Path(path)
    try:
        blob = path.read_bytes()
    except FileNotFoundError:
        raise CheckpointError(f"no checkpoint at {path}") from None
    except IsADirectoryError:
        raise CheckpointError(f"{path} is a directory, not a checkpoint file") from None
    refuse_unsafe(path, blob)
    if len(blob) < 8:
        raise CheckpointError(f"{path} is too short to be a safetensors file")
    (header_len,) = struct.unpack("<Q", blob[:8])
    if header_len > _MAX_HEADER or 8 + header_len > len(blob):
        raise CheckpointError(f"{path} is not a safetensors file (bad header length)")
    try:
        header = json.loads(blob[8 : 8 + header_len])
        metadata = json.loads(header.pop("__metadata__")[METADATA_KEY])
    except (ValueError, KeyError, TypeError):
        raise CheckpointError(
            f"{path} is a safetensors file without Spectator metadata; save it with "
            "spectator.models.save_checkpoint"
        ) from None
    if metadata.get("format") != FORMAT:
        raise CheckpointError(f"{path}: unknown checkpoint format {metadata.get('format')!r}")
    if int(metadata.get("format_version", 0)) > FORMAT_VERSION:
        raise CheckpointError(
            f"{path} was written by a newer Spectator (format {metadata['format_version']}); "
            "upgrade Spectator to load it"
        )
    data = blob[8 + header_len :]
    tensors: dict[str, tuple[str, list[int], bytes]] = {}
    for name, info in header.items():
        start, end = info["data_offsets"]
        if not 0 <= start <= end <= len(data):
            raise CheckpointIntegrityError(f"{path}: tensor {name!r} lies outside the file")
        tensors[name] = (info["dtype"], list(info["shape"]), data[start:end])
    if verify:
        expected = metadata.get("content_hash")
        actual = content_hash(metadata, tensors)
        if expected != actual:
            raise CheckpointIntegrityError(
                f"{path} failed its integrity check (stored {expected}, computed {actual}): "
                "the file was modified or corrupted after it was written; retrain or restore it"
            )
    return RawCheckpoint(path, metadata, tensors, blob)

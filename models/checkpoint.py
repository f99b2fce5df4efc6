"""Saving and loading models: safetensors weights with the rebuild recipe as JSON metadata.

Holds :func:`save_checkpoint`, :func:`load_checkpoint` and :class:`Checkpoint`. Loading
verifies the content hash and never unpickles (the file format is in
:mod:`spectator.models.checkpoint_format`).
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Mapping
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import torch
from safetensors.torch import load as load_safetensors
from safetensors.torch import save as save_safetensors

from spectator import __version__
from spectator.models.architectures import build_model
from spectator.models.checkpoint_format import (
    FORMAT,
    FORMAT_VERSION,
    METADATA_KEY,
    CheckpointError,
    content_hash,
    read_checkpoint,
)
from spectator.models.config import ModelConfig
from spectator.models.mil_reward_model import MILRewardModel

__all__ = ["Checkpoint", "load_checkpoint", "save_checkpoint"]

_SAFETENSORS_DTYPES = {torch.float32: "F32", torch.float64: "F64", torch.float16: "F16"}


@dataclass(frozen=True)
class Checkpoint:
    """A loaded model (in eval mode) and its metadata."""

    model: MILRewardModel
    metadata: dict[str, Any]
    path: Path

    @property
    def name(self) -> str:
        """``<task>-<arch>``, the name the service serves it under."""
        return f"{self.metadata['task']}-{self.metadata['model']['arch']}"

    @property
    def version(self) -> int:
        return int(self.metadata["version"])


def _tensor_entries(
    state: Mapping[str, torch.Tensor],
) -> dict[str, tuple[str, list[int], bytes]]:
    entries = {}
    for name, t in state.items():
        t = t.detach().contiguous().cpu()
        entries[name] = (_SAFETENSORS_DTYPES[t.dtype], list(t.shape), t.numpy().tobytes())
    return entries


def save_checkpoint(
    model: MILRewardModel,
    path: str | Path,
    *,
    task: str,
    version: int = 1,
    training: Mapping[str, Any] | None = None,
    seed: int | None = None,
    metrics: Mapping[str, Any] | None = None,
    extra: Mapping[str, Any] | None = None,
    created_at: datetime | None = None,
) -> dict[str, Any]:
    """Writes ``model`` to ``path`` (a ``.safetensors`` file) atomically; returns the metadata.

    Args:
        model: the model; its config (sizes, normaliser, label scale) goes into the metadata.
        path: destination; parent folders are created.
        task: the task name (``key``, ``lunar_lander``, ``push_switch``…); with the
            architecture it makes the served name ``<task>-<arch>``.
        version: a positive integer; the service serves the highest and pins sessions to one.
        training, seed, metrics, extra: recorded as given (JSON-serialisable).
        created_at: defaults to now (UTC).
    """
    path = Path(path)
    if path.suffix != ".safetensors":
        raise CheckpointError(f"checkpoint paths end in .safetensors, got {path.name}")
    if version < 1:
        raise CheckpointError(f"version must be a positive integer, got {version}")
    state = {k: v.detach().contiguous().cpu() for k, v in model.state_dict().items()}
    metadata: dict[str, Any] = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "spectator_version": __version__,
        "task": task,
        "version": int(version),
        "model": model.config.to_dict(),
        "parameters": sum(p.numel() for p in model.parameters()),
        "training": dict(training or {}),
        "seed": seed,
        "metrics": dict(metrics or {}),
        "created_at": (created_at or datetime.now(UTC)).isoformat(timespec="seconds"),
        **dict(extra or {}),
    }
    metadata["content_hash"] = content_hash(metadata, _tensor_entries(state))
    blob = save_safetensors(state, metadata={METADATA_KEY: _dumps(metadata)})
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(blob)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return metadata


def _dumps(metadata: Mapping[str, Any]) -> str:
    import json

    try:
        return json.dumps(metadata, sort_keys=True, allow_nan=False)
    except (TypeError, ValueError) as exc:
        raise CheckpointError(f"checkpoint metadata must be finite JSON: {exc}") from None


def load_checkpoint(path: str | Path) -> Checkpoint:
    """Loads a checkpoint: verifies its hash, rebuilds the model, returns it in eval mode.

    Raises:
        UnsafeCheckpointError: the file is a pickle (``.pt``, ``.pkl``…): never opened.
        CheckpointIntegrityError: the content hash does not match.
        CheckpointError: anything else that makes the file unusable.
    """
    raw = read_checkpoint(path)
    try:
        config = ModelConfig.from_dict(raw.metadata["model"])
    except (KeyError, TypeError, ValueError) as exc:
        raise CheckpointError(f"{raw.path}: invalid model metadata ({exc})") from None
    model = build_model(config)
    state = load_safetensors(raw.data)
    try:
        model.load_state_dict(state, strict=True)
    except RuntimeError as exc:
        raise CheckpointError(
            f"{raw.path}: the weights do not fit the architecture in its metadata: {exc}"
        ) from None
    model.eval()
    return Checkpoint(model, raw.metadata, raw.path)

"""Saving and loading models: safetensors weights with the rebuild recipe as JSON metadata.

Holds :func:`save_checkpoint`, :func:`load_checkpoint` and :class:`Checkpoint`. Loading
verifies the content hash and never unpickles (the file format is in
:mod:`spectator.models.checkpoint_format`).

A checkpoint holds one model or an ensemble of K (:class:`~spectator.models.
EnsembleRewardModel`); ``load_checkpoint`` gives back what was saved. An ensemble ships beside
the single models of its task and architecture under the served name
``<task>-<variant>-<arch>`` (``key-ens-csc`` beside ``key-csc``): its metadata's ``variant``
(``ens`` unless saved with another) goes between the two, so the service's name rule,
``<prefix>-<arch>``, takes it as it is. The task is still the name's first part (task names
have no '-'), and the metadata's ``task``.
"""

from __future__ import annotations

import os
import re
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
    SINGLE_MODEL_FORMAT_VERSION,
    CheckpointError,
    content_hash,
    read_checkpoint,
    served_name,
)
from spectator.models.config import ModelConfig
from spectator.models.ensemble import EnsembleRewardModel
from spectator.models.mil_reward_model import MILRewardModel

__all__ = [
    "ENSEMBLE_VARIANT",
    "Checkpoint",
    "load_checkpoint",
    "save_checkpoint",
]

_SAFETENSORS_DTYPES = {torch.float32: "F32", torch.float64: "F64", torch.float16: "F16"}
#: The variant an ensemble is served under unless saved with another: ``<task>-ens-<arch>``.
ENSEMBLE_VARIANT = "ens"
_VARIANT = re.compile(r"[a-z0-9][a-z0-9_]{0,15}")


@dataclass(frozen=True)
class Checkpoint:
    """A loaded model (in eval mode; an :class:`EnsembleRewardModel` for an ensemble's
    file) and its metadata."""

    model: MILRewardModel
    metadata: dict[str, Any]
    path: Path

    @property
    def name(self) -> str:
        """The name the service serves it under: ``<task>-<arch>``, or
        ``<task>-<variant>-<arch>`` for a file with a variant (every ensemble)."""
        return served_name(self.metadata)

    @property
    def member_count(self) -> int:
        """How many models it holds: K for an ensemble, else 1."""
        return int(self.metadata.get("members", 1))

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
    variant: str | None = None,
) -> dict[str, Any]:
    """Writes ``model`` to ``path`` (a ``.safetensors`` file) atomically; returns the metadata.

    Args:
        model: the model, or an :class:`EnsembleRewardModel`; its config (sizes, normaliser,
            label scale) goes into the metadata, an ensemble's as ``model`` (member 0's, for
            readers of the shared fields), ``members`` (K) and ``member_models`` (each
            member's, normaliser included), its tensors as ``members.<k>.<name>``.
        path: destination; parent folders are created.
        task: the task name (``key``, ``lunar_lander``, ``push_switch``…); with the
            architecture it makes the served name ``<task>-<arch>``.
        version: a positive integer; the service serves the highest and pins sessions to one.
        training, seed, metrics, extra: recorded as given (JSON-serialisable).
        created_at: defaults to now (UTC).
        variant: served as ``<task>-<variant>-<arch>`` (lower-case letters, digits and
            ``_``, at most 16); an ensemble's defaults to :data:`ENSEMBLE_VARIANT`.
    """
    path = Path(path)
    if path.suffix != ".safetensors":
        raise CheckpointError(f"checkpoint paths end in .safetensors, got {path.name}")
    if version < 1:
        raise CheckpointError(f"version must be a positive integer, got {version}")
    members: dict[str, Any] = {}
    if isinstance(model, EnsembleRewardModel):
        variant = ENSEMBLE_VARIANT if variant is None else variant
        members = {
            "members": len(model.members),
            "member_models": [config.to_dict() for config in model.configs],
        }
    if variant is not None and not _VARIANT.fullmatch(variant):
        raise CheckpointError(
            f"variant {variant!r}: use lower-case letters, digits and '_' (at most 16), e.g. ens"
        )
    state = {k: v.detach().contiguous().cpu() for k, v in model.state_dict().items()}
    metadata: dict[str, Any] = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION if members else SINGLE_MODEL_FORMAT_VERSION,
        "spectator_version": __version__,
        "task": task,
        "version": int(version),
        **({} if variant is None else {"variant": variant}),
        "model": model.config.to_dict(),
        **members,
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

    A file whose metadata has ``members`` holds an ensemble: its model is an
    :class:`EnsembleRewardModel` of those members; any other file, one model, as before.

    Raises:
        UnsafeCheckpointError: the file is a pickle (``.pt``, ``.pkl``…): never opened.
        CheckpointIntegrityError: the content hash does not match.
        CheckpointError: anything else that makes the file unusable.
    """
    raw = read_checkpoint(path)
    meta = raw.metadata
    model: MILRewardModel
    try:
        if "members" in meta:
            configs = [ModelConfig.from_dict(c) for c in meta["member_models"]]
            if int(meta["members"]) != len(configs) or not configs:
                raise ValueError(
                    f"members says {meta['members']}, member_models holds {len(configs)}"
                )
            model = EnsembleRewardModel([build_model(c) for c in configs])
        else:
            model = build_model(ModelConfig.from_dict(meta["model"]))
    except (KeyError, TypeError, ValueError) as exc:
        raise CheckpointError(f"{raw.path}: invalid model metadata ({exc})") from None
    state = load_safetensors(raw.data)
    try:
        model.load_state_dict(state, strict=True)
    except RuntimeError as exc:
        raise CheckpointError(
            f"{raw.path}: the weights do not fit the architecture in its metadata: {exc}"
        ) from None
    model.eval()
    return Checkpoint(model, raw.metadata, raw.path)

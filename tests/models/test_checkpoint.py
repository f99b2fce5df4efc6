"""Checkpoints: save → load is exact, metadata is complete, tampering and pickles refused."""

from __future__ import annotations

import json
import pickle
import struct
from pathlib import Path

import numpy as np
import pytest
import torch

from spectator.models import (
    CheckpointError,
    CheckpointIntegrityError,
    MILRewardModel,
    UnsafeCheckpointError,
    load_checkpoint,
    read_checkpoint,
    save_checkpoint,
)


def _save(model: MILRewardModel, tmp_path: Path) -> Path:
    path = tmp_path / "m.safetensors"
    save_checkpoint(
        model,
        path,
        task="key",
        version=3,
        training={"lr": 1e-3, "batch_size": 64},
        seed=7,
        metrics={"test_return_mse": 0.25},
    )
    return path


def test_save_load_gives_identical_outputs(
    model: MILRewardModel, tmp_path: Path, rng: np.random.Generator
) -> None:
    path = _save(model, tmp_path)
    loaded = load_checkpoint(path)
    assert not loaded.model.training
    assert loaded.model.config == model.config
    trajectories = [rng.normal(size=(n, model.config.obs_dim)) for n in (3, 11)]
    for a, b in zip(model.predict(trajectories), loaded.model.predict(trajectories), strict=True):
        assert np.array_equal(a.rewards, b.rewards)
        assert np.array_equal(a.hidden, b.hidden)


def test_metadata_is_complete(model: MILRewardModel, tmp_path: Path) -> None:
    meta = load_checkpoint(_save(model, tmp_path)).metadata
    for key in (
        "task",
        "version",
        "model",
        "training",
        "seed",
        "metrics",
        "created_at",
        "content_hash",
        "format_version",
        "parameters",
    ):
        assert key in meta, key
    assert meta["model"]["arch"] == model.config.arch
    assert meta["model"]["normaliser"]["shift"] == list(model.config.normaliser.shift)
    assert meta["model"]["label_scale"] == model.config.label_scale
    assert meta["version"] == 3 and meta["seed"] == 7
    assert meta["content_hash"].startswith("sha256:")


def _rewrite_metadata(path: Path, change: dict[str, object]) -> None:
    blob = path.read_bytes()
    (n,) = struct.unpack("<Q", blob[:8])
    header = json.loads(blob[8 : 8 + n])
    meta = json.loads(header["__metadata__"]["spectator"])
    meta.update(change)
    header["__metadata__"]["spectator"] = json.dumps(meta)
    new = json.dumps(header).encode()
    new += b" " * (-len(new) % 8)
    path.write_bytes(struct.pack("<Q", len(new)) + new + blob[8 + n :])


def test_tampered_weights_are_refused(model: MILRewardModel, tmp_path: Path) -> None:
    path = _save(model, tmp_path)
    blob = bytearray(path.read_bytes())
    blob[-3] ^= 0x01  # one bit of one weight
    path.write_bytes(bytes(blob))
    with pytest.raises(CheckpointIntegrityError, match="integrity check"):
        load_checkpoint(path)


def test_tampered_metadata_is_refused(model: MILRewardModel, tmp_path: Path) -> None:
    path = _save(model, tmp_path)
    _rewrite_metadata(path, {"model": {**model.config.to_dict(), "label_scale": 1000.0}})
    with pytest.raises(CheckpointIntegrityError):
        load_checkpoint(path)
    assert read_checkpoint(path, verify=False).metadata["model"]["label_scale"] == 1000.0


@pytest.mark.parametrize("suffix", [".pt", ".pkl", ".safetensors"])
def test_pickles_are_refused_without_unpickling(tmp_path: Path, suffix: str) -> None:
    class Boom:
        def __reduce__(self) -> tuple[object, tuple[str]]:
            return (exec, ("raise SystemExit('unpickled!')",))

    path = tmp_path / f"evil{suffix}"
    path.write_bytes(pickle.dumps(Boom()))
    with pytest.raises(UnsafeCheckpointError, match="arbitrary code"):
        load_checkpoint(path)


def test_torch_save_archives_are_refused(tmp_path: Path) -> None:
    path = tmp_path / "weights.safetensors"
    torch.save({"w": torch.zeros(2)}, path)
    with pytest.raises(UnsafeCheckpointError):
        load_checkpoint(path)


def test_unusable_files_give_clear_errors(tmp_path: Path) -> None:
    with pytest.raises(CheckpointError, match="no checkpoint at"):
        load_checkpoint(tmp_path / "missing.safetensors")
    junk = tmp_path / "junk.safetensors"
    junk.write_bytes(b"\x10\x00\x00\x00\x00\x00\x00\x00not json at all!")
    with pytest.raises(CheckpointError):
        load_checkpoint(junk)


def test_save_is_atomic_and_checks_the_suffix(model: MILRewardModel, tmp_path: Path) -> None:
    with pytest.raises(CheckpointError, match=r"\.safetensors"):
        save_checkpoint(model, tmp_path / "m.pt", task="key")
    _save(model, tmp_path)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.safetensors"]


def test_a_header_length_that_starts_like_pickle_magic_still_loads(tmp_path: Path) -> None:
    # A header of 0x0580 bytes makes the file begin 0x80 0x05: pickle protocol 5's magic.
    from spectator.models import ModelConfig, build_model

    model = build_model(ModelConfig.from_preset("csc", "toy"))
    path = tmp_path / "m.safetensors"
    save_checkpoint(model, path, task="toggle_switch")
    blob = path.read_bytes()
    (n,) = struct.unpack("<Q", blob[:8])
    assert n <= 0x0580, "the toy header grew: pick a larger 0x80 0x0N length"
    header = blob[8 : 8 + n] + b" " * (0x0580 - n)  # trailing spaces are valid padding
    path.write_bytes(struct.pack("<Q", 0x0580) + header + blob[8 + n :])
    assert path.read_bytes()[:2] == b"\x80\x05"
    assert load_checkpoint(path).model.config == model.config

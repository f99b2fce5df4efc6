"""Dataset files: the ``.npz`` + JSON round trip, integrity checks, and the seeded split."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from spectator.training.datasets import (
    Dataset,
    DatasetError,
    generate_dataset,
    load_dataset,
    save_dataset,
    sidecar_path,
    split_indices,
)


@pytest.fixture(scope="module")
def key_dataset() -> Dataset:
    return generate_dataset("key", 60, seed=5)


def test_round_trip_keeps_every_array_and_the_metadata(
    key_dataset: Dataset, tmp_path: Path
) -> None:
    path = save_dataset(key_dataset, tmp_path / "sub" / "key.npz")
    loaded = load_dataset(path)
    for name in ("observations", "rewards", "hidden", "returns", "lengths", "outcomes"):
        original, back = getattr(key_dataset, name), getattr(loaded, name)
        assert back.dtype == original.dtype, name
        np.testing.assert_array_equal(back, original, err_msg=name)
    assert loaded.task == "key" and loaded.obs_names == ("x", "y")
    assert dict(loaded.metadata) == json.loads(json.dumps(dict(key_dataset.metadata)))
    assert not (tmp_path / "sub" / "key.npz.tmp").exists()


def test_sidecar_holds_config_seed_revision_and_histogram(
    key_dataset: Dataset, tmp_path: Path
) -> None:
    path = save_dataset(key_dataset, tmp_path / "key.npz")
    side = json.loads(sidecar_path(path).read_text())
    assert sidecar_path(path) == tmp_path / "key.json"
    assert side["seed"] == 5 and side["task"] == "key" and side["n_bags"] == 60
    assert side["generator"]["kind"] == "random_actions" and side["generator"]["noise_std"] == 0.02
    assert side["class_histogram"] == {"no_key": 15, "key_no_treasure": 15, "treasure": 30}
    assert isinstance(side["code_revision"], str) and side["code_revision"]
    assert side["return_statistics"]["returns"]["mean"] == pytest.approx(
        key_dataset.returns.mean(), abs=1e-4
    )


def test_returns_are_the_sums_of_the_stored_rewards(key_dataset: Dataset) -> None:
    np.testing.assert_array_equal(
        key_dataset.returns, key_dataset.rewards.astype(np.float64).sum(1)
    )
    obs, rewards = key_dataset.bag(0)
    assert obs.shape == (100, 2) and rewards.shape == (100,)


def test_corrupt_or_foreign_files_are_refused(key_dataset: Dataset, tmp_path: Path) -> None:
    with pytest.raises(DatasetError, match="no dataset at"):
        load_dataset(tmp_path / "missing.npz")
    (tmp_path / "junk.npz").write_bytes(b"not a zip file")
    with pytest.raises(DatasetError, match="cannot read"):
        load_dataset(tmp_path / "junk.npz")
    np.savez(tmp_path / "other.npz", x=np.zeros(3))
    with pytest.raises(DatasetError, match="missing observations"):
        load_dataset(tmp_path / "other.npz")
    bad = replace(key_dataset, returns=key_dataset.returns + 1.0)
    save_dataset(bad, tmp_path / "bad.npz")
    with pytest.raises(DatasetError, match="returns are not the sums"):
        load_dataset(tmp_path / "bad.npz")
    with pytest.raises(DatasetError, match=r"end in \.npz"):
        save_dataset(key_dataset, tmp_path / "key.csv")


def test_inconsistent_arrays_are_refused(key_dataset: Dataset) -> None:
    with pytest.raises(DatasetError, match="lengths has shape"):
        replace(key_dataset, lengths=key_dataset.lengths[:-1])


def test_subset_selects_bags(key_dataset: Dataset) -> None:
    part = key_dataset.subset([3, 1])
    assert len(part) == 2
    np.testing.assert_array_equal(part.observations[0], key_dataset.observations[3])


def test_split_is_80_10_10_disjoint_and_seeded() -> None:
    train, val, test = split_indices(5000, seed=0)
    assert (len(train), len(val), len(test)) == (4000, 500, 500)
    np.testing.assert_array_equal(np.sort(np.concatenate([train, val, test])), np.arange(5000))
    again = split_indices(5000, seed=0)
    for a, b in zip((train, val, test), again, strict=True):
        np.testing.assert_array_equal(a, b)
    assert not np.array_equal(split_indices(5000, seed=1)[2], test)
    assert all((np.diff(part) > 0).all() for part in (train, val, test))


def test_split_of_small_and_odd_sizes() -> None:
    train, val, test = split_indices(9762, seed=3)
    assert (len(train), len(val), len(test)) == (7810, 976, 976)
    assert [len(p) for p in split_indices(3, seed=0)] == [1, 1, 1]
    with pytest.raises(ValueError, match="at least 3"):
        split_indices(2, seed=0)

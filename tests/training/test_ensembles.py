"""Ensembles from runs: the runs' models as members, shipped as the next version of
``<task>-ens-<arch>`` with each member's metrics; ``spectator models ensemble``."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from spectator.cli import app
from spectator.models import (
    EnsembleRewardModel,
    ModelConfig,
    NormaliserSpec,
    build_model,
    load_checkpoint,
    save_checkpoint,
)
from spectator.training.bags import Bags
from spectator.training.ensembles import ensemble_from_runs, repeat_folders, ship_ensemble
from spectator.training.runs import write_json

runner = CliRunner()


def _fake_runs(root: Path, repeats: int = 3, arch: str = "csc", task: str = "key") -> Path:
    """``root/<task>/<arch>/rNN`` as ``spectator train`` leaves them: weights (each repeat its
    own normaliser, as its own split gives) and metrics.json."""
    runs = root / task / arch
    for k in range(repeats):
        gen = np.random.default_rng(k)
        config = ModelConfig.from_preset(
            arch,  # type: ignore[arg-type]
            "toy",
            normaliser=NormaliserSpec("zscore", tuple(gen.normal(size=2)), (1.0, 2.0 + k)),
        )
        torch.manual_seed(k)
        folder = runs / f"r{k:02d}"
        metrics = {"task": task, "arch": arch, "repeat": k, "seed": k, "split_seed": k,
                   "val_return_mse": 0.1 * (k + 1), "val_reward_mse": 0.01 * (k + 1),
                   "test_return_mse": 0.2 * (k + 1), "test_reward_mse": 0.02}  # fmt: skip
        save_checkpoint(build_model(config), folder / "model.safetensors", task=task, seed=k,
                        metrics={"val_return_mse": metrics["val_return_mse"]})  # fmt: skip
        write_json(folder / "metrics.json", metrics)
    return runs


def test_ensemble_from_runs_takes_each_run_as_a_member(tmp_path: Path) -> None:
    runs = _fake_runs(tmp_path)
    folders = repeat_folders(runs, [0, 2])
    ensemble = ensemble_from_runs(folders)
    assert isinstance(ensemble, EnsembleRewardModel) and len(ensemble.members) == 2
    for member, folder in zip(ensemble.members, folders, strict=True):
        alone = load_checkpoint(folder / "model.safetensors").model
        assert member.config == alone.config  # its own normaliser
    assert repeat_folders(runs) == [runs / "r00", runs / "r01", runs / "r02"]
    with pytest.raises(FileNotFoundError, match=r"no model\.safetensors"):
        ensemble_from_runs(repeat_folders(runs, [0, 7]))
    other = _fake_runs(tmp_path, repeats=1, arch="ins")
    with pytest.raises(ValueError, match="differs from member 0"):
        ensemble_from_runs([runs / "r00", other / "r00"])


def test_ship_ensemble_writes_the_next_version(tmp_path: Path) -> None:
    runs, dest = _fake_runs(tmp_path), tmp_path / "models"
    first = ship_ensemble(repeat_folders(runs, [0, 1]), dest)
    assert first.written and first.name == "key-ens-csc" and first.version == 1
    assert first.path == dest / "key-ens-csc" / "v1.safetensors"
    again = ship_ensemble(repeat_folders(runs, [0, 1]), dest)
    assert not again.written and again.version == 1  # the same members: nothing new
    second = ship_ensemble(repeat_folders(runs, [0, 1, 2]), dest)
    assert second.written and second.version == 2 and first.path.exists()
    loaded = load_checkpoint(second.path)
    assert loaded.name == "key-ens-csc" and loaded.member_count == 3
    meta = loaded.metadata
    assert [m["repeat"] for m in meta["member_metrics"]] == [0, 1, 2]
    assert meta["member_metrics"][1]["val_reward_mse"] == pytest.approx(0.02)
    assert meta["metrics"]["members_mean_val_return_mse"] == pytest.approx(0.2)
    assert len(meta["training"]["members"]) == 3
    assert json.loads(second.path.with_suffix(".json").read_text())["members"] == 3


def test_the_cli_writes_an_ensemble(tmp_path: Path) -> None:
    runs, dest = _fake_runs(tmp_path), tmp_path / "models"
    args = ["models", "ensemble", "--runs", str(runs), "--out", str(dest)]
    result = runner.invoke(app, [*args, "--repeats", "0,1,2"])
    assert result.exit_code == 0, result.output
    assert "wrote key-ens-csc v1" in result.output and "r00, r01, r02" in result.output
    assert load_checkpoint(dest / "key-ens-csc" / "v1.safetensors").member_count == 3
    result = runner.invoke(app, args)  # every repeat with weights: the same three
    assert result.exit_code == 0 and "nothing new" in result.output
    shown = runner.invoke(app, ["models", "show", str(dest / "key-ens-csc" / "v1.safetensors")])
    assert shown.exit_code == 0 and "key-ens-csc" in shown.output and "3 members" in shown.output
    missing = runner.invoke(app, [*args, "--repeats", "5"])
    assert missing.exit_code == 1 and "no model.safetensors" in missing.output
    bad = runner.invoke(app, [*args, "--repeats", "0 1"])
    assert bad.exit_code == 2 and "separated by commas" in bad.output


def test_members_on_one_split_record_the_ensembles_own_figures(tmp_path: Path) -> None:
    from spectator.training.datasets import generate_dataset, save_dataset, split_indices
    from spectator.training.metrics import evaluate_bags
    from spectator.training.runs import dataset_bags

    data = tmp_path / "push_switch.npz"
    save_dataset(generate_dataset("push_switch", 120, seed=2), data)
    base = ["train", "--task", "push_switch", "--model", "csc", "--data", str(data),
            "--max-epochs", "2", "--quiet", "--repeats", "3"]  # fmt: skip
    for out, extra in (("shared", ["--split-seed", "1"]), ("own", [])):
        result = runner.invoke(app, [*base, "--out", str(tmp_path / out), *extra])
        assert result.exit_code == 0, result.output
    shipped = ship_ensemble(
        repeat_folders(tmp_path / "shared" / "push_switch" / "csc"), tmp_path / "models"
    )
    bags, _ = dataset_bags(data)
    _, val_idx, test_idx = split_indices(len(bags), seed=1)
    ensemble = load_checkpoint(shipped.path).model
    test = evaluate_bags(ensemble, bags.subset(test_idx))
    metrics = shipped.metadata["metrics"]
    assert metrics["test_return_mse"] == pytest.approx(test.return_mse, rel=1e-6)
    assert metrics["test_reward_mse"] == pytest.approx(test.reward_mse, rel=1e-6)
    val = evaluate_bags(ensemble, bags.subset(val_idx))
    assert metrics["val_return_mse"] == pytest.approx(val.return_mse, rel=1e-6)
    # Each member on its own split: no test split is the ensemble's, so no figure of its own.
    own = ship_ensemble(repeat_folders(tmp_path / "own" / "push_switch" / "csc"), tmp_path / "m2")
    assert "test_return_mse" not in own.metadata["metrics"]
    assert "members_mean_test_return_mse" in own.metadata["metrics"]


def test_best_takes_the_runs_with_the_lowest_validation_return_mse(tmp_path: Path) -> None:
    from spectator.training.ensembles import best_by_validation

    runs = _fake_runs(tmp_path, repeats=4)  # val_return_mse 0.1, 0.2, 0.3, 0.4
    write_json(runs / "r00" / "metrics.json", {"val_return_mse": 0.9, "repeat": 0})
    assert best_by_validation(repeat_folders(runs), 2) == [runs / "r01", runs / "r02"]
    with pytest.raises(ValueError, match="best 5 of 4"):
        best_by_validation(repeat_folders(runs), 5)
    dest = tmp_path / "models"
    result = runner.invoke(
        app, ["models", "ensemble", "--runs", str(runs), "--out", str(dest), "--best", "3"]
    )
    assert result.exit_code == 0, result.output
    shipped = load_checkpoint(dest / "key-ens-csc" / "v1.safetensors")
    assert [m["repeat"] for m in shipped.metadata["member_metrics"]] == [1, 2, 3]


def test_most_agreeing_takes_the_cluster_that_agrees_and_leaves_the_outliers() -> None:
    from spectator.training.ensembles import most_agreeing

    # members 1, 3 and 4 agree closely; 0 and 2 each disagree with everyone in their own way
    a = np.full((5, 5), 0.80)
    for i, j in ((1, 3), (1, 4), (3, 4)):
        a[i, j] = a[j, i] = 0.97
    a[0, 2] = a[2, 0] = 0.85
    np.fill_diagonal(a, 1.0)
    assert most_agreeing(a, 3) == [1, 3, 4]
    assert most_agreeing(a, 2) == [1, 3]  # the first of the tied pairs
    assert most_agreeing(a, 1) == [1]  # the highest mean agreement with the others
    assert most_agreeing(a, 4) == [0, 1, 3, 4]  # 0 and 2 tie with the chosen: the lower index
    assert most_agreeing(a, 5) == [0, 1, 2, 3, 4]
    with pytest.raises(ValueError, match="asked for 6 of 5"):
        most_agreeing(a, 6)
    with pytest.raises(ValueError, match="square"):
        most_agreeing(a[:3], 2)


def _toy_bags(n: int = 12, steps: int = 6) -> Bags:
    gen = np.random.default_rng(3)
    rewards = gen.normal(size=(n, steps)).astype(np.float32)
    lengths = np.full(n, steps, np.int64)
    lengths[::3] = steps - 2
    for i, length in enumerate(lengths):
        rewards[i, length:] = 0.0
    obs = gen.normal(size=(n, steps, 2)).astype(np.float32)
    return Bags(obs, lengths, rewards.sum(axis=1), rewards)


def test_member_agreement_is_the_correlation_of_the_members_rewards_on_real_steps() -> None:
    from spectator.training.ensembles import member_agreement
    from spectator.training.metrics import predict_bags

    config = ModelConfig.from_preset("csc", "toy")
    models = []
    for seed in (0, 0, 1):  # the first two the same member
        torch.manual_seed(seed)
        models.append(build_model(config))
    bags = _toy_bags()
    a = member_agreement(models, bags)
    assert a.shape == (3, 3)
    np.testing.assert_allclose(a, a.T)
    assert a[0, 1] == pytest.approx(1.0)
    mask = np.arange(6)[None, :] < bags.lengths[:, None]
    r0, r2 = (predict_bags(models[k], bags)[1][mask] for k in (0, 2))
    assert a[0, 2] == pytest.approx(np.corrcoef(r0, r2)[0, 1], abs=1e-6)
    assert a[0, 2] < 0.999  # padded steps (zeros for both) are not counted as agreement
    with pytest.raises(ValueError, match="at least two"):
        member_agreement(models[:1], bags)


def test_the_cli_picks_the_runs_that_agree_on_the_episodes(tmp_path: Path) -> None:
    from spectator.training.ensembles import member_agreement, most_agreeing, most_agreeing_runs
    from spectator.training.runs import dataset_bags

    runs = _fake_runs(tmp_path, repeats=4)
    data = tmp_path / "episodes.npz"
    made = runner.invoke(app, ["data", "generate", "key", "-n", "30", "-s", "1", "-o", str(data),
                               "-q"])  # fmt: skip
    assert made.exit_code == 0, made.output
    bags, _ = dataset_bags(data)
    folders = repeat_folders(runs)
    models = [ensemble_from_runs([f]).members[0] for f in folders]
    expected = most_agreeing(member_agreement(models, bags), 2)
    assert most_agreeing_runs(folders, bags, 2) == [folders[k] for k in expected]
    dest = tmp_path / "models"
    args = ["models", "ensemble", "--runs", str(runs), "--out", str(dest), "--best", "2"]
    result = runner.invoke(app, [*args, "--by", "agreement", "--episodes", str(data)])
    assert result.exit_code == 0, result.output
    shipped = load_checkpoint(dest / "key-ens-csc" / "v1.safetensors")
    assert [m["repeat"] for m in shipped.metadata["member_metrics"]] == expected
    # bad input: a clear error, nothing written
    for extra, message in (
        (["--by", "agreement"], "needs --best N and --episodes"),
        (["--episodes", str(data)], "read by --by agreement only"),
        (["--by", "vote", "--episodes", str(data)], "'validation' or 'agreement'"),
        (["--by", "agreement", "--episodes", str(tmp_path / "none.npz")], "no dataset at"),
    ):
        bad = runner.invoke(app, [*args, *extra, "--out", str(tmp_path / "other")])
        assert bad.exit_code != 0 and message in bad.output, (extra, bad.output)
        assert not (tmp_path / "other").exists()
    with pytest.raises(ValueError, match="of task 'charger', the runs of 'key'"):
        most_agreeing_runs(folders, bags, 2, task="charger")


def test_agreement_reads_a_label_stores_episodes_of_the_task(
    label_store: Any, counting: Any, rng: np.random.Generator, tmp_path: Path
) -> None:
    from spectator.training.ensembles import agreement_episodes, most_agreeing_runs

    label_store.add_episodes("key", counting(40, rng, obs_dim=2))
    bags = agreement_episodes(label_store.url, "key")
    assert len(bags) == 40 and bags.observations.shape[2] == 2
    runs = _fake_runs(tmp_path, repeats=3)
    folders = repeat_folders(runs)
    chosen = most_agreeing_runs(folders, bags, 2)
    dest = tmp_path / "models"
    result = runner.invoke(app, ["models", "ensemble", "--runs", str(runs), "--out", str(dest),
                                 "--best", "2", "--by", "agreement", "--episodes",
                                 label_store.url])  # fmt: skip
    assert result.exit_code == 0, result.output
    shipped = load_checkpoint(dest / "key-ens-csc" / "v1.safetensors")
    assert [m["repeat"] for m in shipped.metadata["member_metrics"]] == [
        folders.index(f) for f in chosen
    ]
    empty = runner.invoke(app, ["models", "ensemble", "--runs", str(runs), "--out", str(dest),
                                "--best", "2", "--by", "agreement", "--episodes",
                                f"sqlite:///{tmp_path / 'none.sqlite'}"])  # fmt: skip
    assert empty.exit_code == 1 and "error:" in empty.output

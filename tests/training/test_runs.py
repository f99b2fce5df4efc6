"""``spectator train`` and ``spectator evaluate`` end to end on a tiny generated dataset."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from spectator.cli import app
from spectator.models import load_checkpoint, save_checkpoint
from spectator.training.datasets import generate_dataset, load_dataset, save_dataset, split_indices

runner = CliRunner()


@pytest.fixture(scope="module")
def dataset_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("data") / "push_switch.npz"
    save_dataset(generate_dataset("push_switch", 200, seed=1), path)
    return path


def _train(dataset_path: Path, out: Path, *extra: str) -> str:
    result = runner.invoke(
        app,
        [
            "train", "--task", "push_switch", "--model", "csc", "--data", str(dataset_path),
            "--out", str(out), "--max-epochs", "4", "--quiet", *extra,
        ],
    )  # fmt: skip
    assert result.exit_code == 0, result.output
    return result.output


@pytest.mark.slow
def test_train_writes_runs_and_skips_finished_ones(dataset_path: Path, tmp_path: Path) -> None:
    out = tmp_path / "runs"
    output = _train(dataset_path, out, "--repeats", "2")
    assert "test return MSE" in output and "mean" in output
    run = out / "push_switch" / "csc" / "r01"
    metrics = json.loads((run / "metrics.json").read_text())
    assert metrics["repeat"] == 1 and metrics["split_seed"] == 1 and metrics["epochs_run"] <= 4
    assert len(json.loads((run / "history.json").read_text())) == metrics["epochs_run"]

    # The checkpoint reproduces the recorded test metric on the same split.
    ckpt = load_checkpoint(run / "model.safetensors")
    assert ckpt.name == "push_switch-csc"
    assert ckpt.metadata["metrics"]["test_return_mse"] == metrics["test_return_mse"]
    ds = load_dataset(dataset_path)
    _, _, test = split_indices(len(ds), seed=1)
    preds = ckpt.model.predict([ds.bag(int(i))[0] for i in test])
    mse = np.mean([(p.returns - ds.returns[i]) ** 2 for p, i in zip(preds, test, strict=True)])
    assert mse == pytest.approx(metrics["test_return_mse"], rel=1e-4)

    again = _train(dataset_path, out, "--repeats", "2")
    assert again.count("skipped") == 2


def test_evaluate_prints_figures_and_ships_the_best_validation_repeat(
    dataset_path: Path, tmp_path: Path
) -> None:
    out = tmp_path / "runs"
    _train(dataset_path, out, "--repeats", "2")
    ship = tmp_path / "checkpoints"
    result = runner.invoke(app, ["evaluate", "--runs", str(out), "--ship", str(ship)])
    assert result.exit_code == 0, result.output
    runs = [json.loads(p.read_text()) for p in out.glob("push_switch/csc/r*/metrics.json")]
    from spectator.training.shipping import selection

    metric, _ = selection(runs)
    best = min(runs, key=lambda r: r[metric])
    row = next(line for line in result.output.splitlines() if line.startswith("push_switch-csc"))
    assert f"r{best['repeat']:02d} ({metric}" in row and " 2 " in row
    shipped = ship / "push_switch-csc" / "v1.safetensors"
    record = json.loads(shipped.with_suffix(".json").read_text())
    assert record["repeat"] == best["repeat"]
    assert load_checkpoint(shipped).name == "push_switch-csc"
    assert f"shipped push_switch-csc v1 (repeat {best['repeat']}" in result.output


def test_the_results_pages_are_written_from_the_runs(dataset_path: Path, tmp_path: Path) -> None:
    from experiments.results_table import main as results_main

    out = tmp_path / "runs"
    _train(dataset_path, out, "--repeats", "2")
    results = tmp_path / "results.md"
    readme = tmp_path / "README.md"
    readme.write_text("# X\n<!-- BEGIN results -->\nstale\n<!-- END results -->\nkept\n")
    args = ["--runs", str(out), "--out", str(results), "--readme", str(readme)]
    assert results_main(args) == 0
    summary = readme.read_text()
    assert "stale" not in summary and summary.endswith("kept\n")
    assert "(0.012 ± 0.004) n=2" in summary and "--readme" in summary
    text = results.read_text()
    assert "Push" in text and "n=2" in text and "(0.140 ± 0.065)" in text
    assert results_main(["--runs", str(tmp_path / "none"), "--out", str(results)]) == 2


def test_train_explains_a_missing_dataset(tmp_path: Path) -> None:
    result = runner.invoke(
        app, ["train", "--task", "key", "--model", "csc", "--data", str(tmp_path / "no.npz")]
    )
    assert result.exit_code == 2
    assert "spectator data generate key" in result.output


def test_train_rejects_unknown_names() -> None:
    result = runner.invoke(app, ["train", "--task", "nope", "--model", "csc"])
    assert result.exit_code == 2 and "nope" in result.output
    result = runner.invoke(app, ["train", "--task", "key", "--model", "gru"])
    assert result.exit_code == 2 and "isnn" in result.output


def test_label_noise_permutes_the_chosen_fraction(rng: np.random.Generator) -> None:
    from spectator.training.runs import permute_labels

    returns = np.arange(1000, dtype=np.float32)
    noisy = permute_labels(returns, 0.3, rng)
    assert sorted(noisy.tolist()) == returns.tolist()  # a permutation: same multiset
    moved = np.count_nonzero(noisy != returns)
    assert 250 <= moved <= 300  # 300 chosen, a few land on themselves
    assert np.array_equal(permute_labels(returns, 0.0, rng), returns)
    with pytest.raises(ValueError, match="fraction"):
        permute_labels(returns, 1.5, rng)


def test_label_noise_runs_go_to_their_own_folder(dataset_path: Path, tmp_path: Path) -> None:
    out = tmp_path / "runs"
    _train(dataset_path, out, "--label-noise", "0.2")
    metrics = json.loads((out / "push_switch/csc/noise0.2/r00/metrics.json").read_text())
    assert metrics["label_noise"] == 0.2
    assert not (out / "push_switch/csc/r00").exists()


def test_shipping_again_keeps_the_version_until_the_best_run_changes(
    dataset_path: Path, tmp_path: Path
) -> None:
    from spectator.training.shipping import collect_runs, ship_best

    out, ship = tmp_path / "runs", tmp_path / "checkpoints"
    _train(dataset_path, out)
    first = ship_best(collect_runs(out), ship)
    assert [r["version"] for _, _, r in first] == [1]
    assert ship_best(collect_runs(out), ship) == []  # nothing new
    # The run's file is rewritten with other metadata but the same weights (as when a
    # second start trains and is not kept): still version 1, its sidecar brought up to date.
    run = out / "push_switch" / "csc" / "r00"
    ckpt = load_checkpoint(run / "model.safetensors")
    save_checkpoint(ckpt.model, run / "model.safetensors", task="push_switch", extra={"x": 1})
    metrics = json.loads((run / "metrics.json").read_text())
    (run / "metrics.json").write_text(json.dumps({**metrics, "train_seconds": 123.0}))
    assert ship_best(collect_runs(out), ship) == []
    sidecar = json.loads((ship / "push_switch-csc" / "v1.json").read_text())
    assert sidecar["version"] == 1 and sidecar["train_seconds"] == 123.0
    # Other weights from the same run are a new version.
    with torch.no_grad():
        next(ckpt.model.parameters()).add_(0.5)
    save_checkpoint(ckpt.model, run / "model.safetensors", task="push_switch")
    [(_, path, record)] = ship_best(collect_runs(out), ship)
    assert record["version"] == 2 and path.name == "v2.safetensors"
    # A better repeat appears: version 3 replaces version 2.
    _train(dataset_path, out, "--first-repeat", "1")
    found = collect_runs(out)
    for run_record in found[("push_switch", "csc")]:
        # The per-step fit decides where every repeat has one, not the return fit.
        run_record["val_reward_mse"] = 0.0 if run_record["repeat"] == 1 else 1.0
        run_record["val_return_mse"] = 1.0 if run_record["repeat"] == 1 else 0.0
    [(_, path, record)] = ship_best(found, ship)
    assert record["repeat"] == 1 and record["selected_by"] == "lowest validation reward MSE"
    assert record["version"] == 3 and path.name == "v3.safetensors"
    assert sorted(p.name for p in (ship / "push_switch-csc").iterdir()) == [
        "v3.json",
        "v3.safetensors",
    ]
    assert load_checkpoint(path).version == 3


def test_restarts_keep_the_start_with_the_best_validation_loss(
    dataset_path: Path, tmp_path: Path
) -> None:
    out = tmp_path / "runs"
    _train(dataset_path, out, "--restarts", "3", "--first-repeat", "2")
    run = out / "push_switch" / "csc" / "r02"
    metrics = json.loads((run / "metrics.json").read_text())
    starts = metrics["starts"]
    assert [s["seed"] for s in starts] == [2, 2 + 100_003, 2 + 2 * 100_003]
    # The three starts trained together: their times overlap, the run took its longest.
    assert metrics["trained_with"] == 3
    assert max(s["seconds"] for s in starts) == pytest.approx(metrics["train_seconds"], abs=0.01)
    kept = min(starts, key=lambda s: s["best_val_return_mse"])
    assert metrics["seed"] == kept["seed"] and metrics["best_epoch"] == kept["best_epoch"]
    assert metrics["val_return_mse"] == pytest.approx(kept["best_val_return_mse"], rel=1e-5)
    assert len({s["best_val_return_mse"] for s in starts}) == 3  # three different models
    ckpt = load_checkpoint(run / "model.safetensors")
    assert ckpt.metadata["training"]["restarts"] == 3
    assert ckpt.metadata["training"]["seed"] == kept["seed"]
    assert len(json.loads((run / "history.json").read_text())) == kept["epochs_run"]

    # One start is the plain run: the same model as a run trained without the option.
    _train(dataset_path, out / "one", "--restarts", "1", "--first-repeat", "2")
    _train(dataset_path, out / "plain", "--first-repeat", "2")
    one, plain = (json.loads((out / d / "push_switch/csc/r02/metrics.json").read_text())
                  for d in ("one", "plain"))  # fmt: skip
    # (To float rounding: three starts run their recurrences in the joint LSTM, one start in
    # the compiled loop; training/member_training.py, KERNEL_MAX_MEMBERS.)
    assert "starts" not in one
    assert one["test_return_mse"] == pytest.approx(plain["test_return_mse"], rel=1e-5)


def test_a_run_with_fewer_starts_than_its_recipe_is_extended_not_retrained(
    dataset_path: Path, tmp_path: Path
) -> None:
    out = tmp_path / "runs"
    run = out / "push_switch" / "csc" / "r01"
    _train(dataset_path, out, "--restarts", "1", "--first-repeat", "1")
    one = json.loads((run / "metrics.json").read_text())

    # Asking for three starts trains the two missing ones (start 0 is the run above)...
    output = _train(dataset_path, out, "--restarts", "2", "--first-repeat", "1")
    assert "1 of 2 starts done" in output
    output = _train(dataset_path, out, "--restarts", "3", "--first-repeat", "1")
    assert "2 of 3 starts done" in output
    extended = json.loads((run / "metrics.json").read_text())
    assert extended["starts"][0]["seed"] == one["seed"]
    assert extended["starts"][0]["epochs_run"] == one["epochs_run"]
    assert extended["starts"][0]["seconds"] == one["train_seconds"]
    assert load_checkpoint(run / "model.safetensors").metadata["training"]["restarts"] == 3

    # ...and ends where a run trained with three starts from the beginning does.
    _train(dataset_path, out / "fresh", "--restarts", "3", "--first-repeat", "1", "--one-by-one")
    fresh = json.loads((out / "fresh/push_switch/csc/r01/metrics.json").read_text())
    assert [s["best_val_return_mse"] for s in extended["starts"]] == [
        s["best_val_return_mse"] for s in fresh["starts"]
    ]
    for key in ("seed", "best_epoch", "test_return_mse", "test_reward_mse"):
        assert extended[key] == fresh[key], key
    timeless = [{k: v for k, v in s.items() if k != "seconds"} for s in fresh["starts"]]
    assert [{k: v for k, v in s.items() if k != "seconds"} for s in extended["starts"]] == timeless
    assert timeless[0]["test_reward_mse"] == one["test_reward_mse"]  # start 0: the one-start run
    kept_history = json.loads((run / "history.json").read_text())
    assert kept_history == json.loads((out / "fresh/push_switch/csc/r01/history.json").read_text())

    # Finished now: asking again, or for fewer starts, trains nothing.
    for restarts in ("3", "1"):
        assert "done already" in _train(
            dataset_path, out, "--restarts", restarts, "--first-repeat", "1"
        )
    assert json.loads((run / "metrics.json").read_text()) == extended


def test_a_run_trained_under_another_recipe_is_kept_and_says_why(
    dataset_path: Path, tmp_path: Path
) -> None:
    out = tmp_path / "runs"
    _train(dataset_path, out, "--lr", "0.02", "--restarts", "1")
    metrics = (out / "push_switch/csc/r00/metrics.json").read_text()
    output = _train(dataset_path, out, "--lr", "0.01", "--restarts", "2")
    assert "done already" in output and "another recipe: lr 0.02 (asked 0.01)" in output
    assert (out / "push_switch/csc/r00/metrics.json").read_text() == metrics


def test_pending_lists_the_runs_a_sweep_still_has_to_train(
    dataset_path: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import spectator.cli.train_runner as train_cli
    from spectator.training.recipes import recipe_for

    out = tmp_path / "runs"
    _train(dataset_path, out, "--restarts", "1")  # r00: one start, 4 epochs
    queue = ["push_switch csc 0\n", "\n", "push_switch csc 1\n"]
    # Under the shipped recipe (150 epochs) r00 is a finished run of another recipe: kept.
    assert list(train_cli.pending_runs(queue, out)) == ["push_switch csc 1"]
    # Under a recipe that differs only in asking for three starts, r00 still needs two.
    monkeypatch.setattr(
        train_cli, "recipe_for", lambda task, arch: recipe_for(task, arch, max_epochs=4)
    )
    assert list(train_cli.pending_runs(queue, out)) == ["push_switch csc 0", "push_switch csc 1"]

    for bad in ("push_switch csc x\n", "push_switch csc ²\n", "push_switch csc ٢\n"):
        result = runner.invoke(app, ["pending", "--out", str(out)], input=bad)
        assert result.exit_code == 2 and "TASK ARCH REPEAT" in result.output, bad
    result = runner.invoke(app, ["pending", "--out", str(out)], input="push_switch cnn 0\n")
    assert result.exit_code == 2 and "unknown model 'cnn'" in result.output


def test_the_return_fit_picks_the_repeat_where_one_has_no_per_step_figure() -> None:
    from spectator.training.shipping import selection

    runs = [{"val_return_mse": 1.0, "val_reward_mse": 0.1}, {"val_return_mse": 2.0}]
    assert selection(runs) == ("val_return_mse", "lowest validation return MSE")
    runs[1]["val_reward_mse"] = 0.2
    assert selection(runs) == ("val_reward_mse", "lowest validation reward MSE")
    runs[1]["val_reward_mse"] = None  # as metrics.json writes a missing figure
    assert selection(runs)[0] == "val_return_mse"


def test_runs_without_their_weights_ship_as_shipped_and_train_again(
    dataset_path: Path, tmp_path: Path
) -> None:
    """The repository keeps runs' metrics but not their weights (a fresh clone)."""
    from spectator.training.shipping import MissingRunWeightsError, collect_runs, ship_best

    out, ship = tmp_path / "runs", tmp_path / "checkpoints"
    _train(dataset_path, out, "--repeats", "2")
    [(_, _, record)] = ship_best(collect_runs(out), ship)
    for weights in out.glob("push_switch/csc/r*/model.safetensors"):
        weights.unlink()
    # The shipped repeat is still the best: nothing to ship, no error.
    assert ship_best(collect_runs(out), ship) == []
    # Another repeat becomes the best but its weights are gone: a clear error, nothing lost.
    found = collect_runs(out)
    other = next(r for r in found[("push_switch", "csc")] if r["repeat"] != record["repeat"])
    for run_record in found[("push_switch", "csc")]:
        run_record["val_reward_mse"] = run_record["val_return_mse"] = float(run_record is not other)
    with pytest.raises(MissingRunWeightsError, match="train it again"):
        ship_best(found, ship)
    assert (ship / "push_switch-csc" / f"v{record['version']}.safetensors").exists()
    # The sweep trains such runs again instead of skipping them as finished.
    again = _train(dataset_path, out, "--repeats", "2")
    assert "skipped" not in again
    assert len(list(out.glob("push_switch/csc/r*/model.safetensors"))) == 2


def test_split_seed_gives_every_repeat_one_split_and_guards_its_folder(
    dataset_path: Path, tmp_path: Path
) -> None:
    out = tmp_path / "ensemble"
    _train(dataset_path, out, "--repeats", "2", "--split-seed", "3", "--max-epochs", "1")
    records = [
        json.loads((out / "push_switch" / "csc" / f"r0{k}" / "metrics.json").read_text())
        for k in (0, 1)
    ]
    assert [m["split_seed"] for m in records] == [3, 3]
    assert records[0]["seed"] != records[1]["seed"]
    # One split: the members were scored on the same test bags (seed 3's).
    ds = load_dataset(dataset_path)
    _, _, test = split_indices(len(ds), seed=3)
    for k, m in enumerate(records):
        model = load_checkpoint(out / "push_switch" / "csc" / f"r0{k}" / "model.safetensors").model
        preds = model.predict([ds.bag(int(i))[0] for i in test])
        mse = np.mean([(p.returns - ds.returns[i]) ** 2 for p, i in zip(preds, test, strict=True)])
        assert mse == pytest.approx(m["test_return_mse"], rel=1e-4)
    # Runs on another split do not reuse (or overwrite) these.
    result = runner.invoke(
        app,
        [
            "train", "--task", "push_switch", "--model", "csc", "--data", str(dataset_path),
            "--out", str(out), "--max-epochs", "1", "--quiet", "--split-seed", "4",
        ],
    )  # fmt: skip
    assert result.exit_code == 2
    assert "trained on split 3, not split 4" in result.output


def test_train_forget_bias_starts_the_lstm_there_and_is_recorded(
    dataset_path: Path, tmp_path: Path
) -> None:
    out = tmp_path / "runs"
    _train(dataset_path, out, "--forget-bias", "2", "--lr", "0")  # lr 0: what it started from
    run = out / "push_switch" / "csc" / "r00"
    ckpt = load_checkpoint(run / "model.safetensors")
    h = ckpt.model.hidden_size
    b_ih, b_hh = ckpt.model.lstm.bias_ih_l0.detach(), ckpt.model.lstm.bias_hh_l0.detach()
    assert torch.equal(b_ih[h : 2 * h], torch.full((h,), 2.0))
    assert torch.equal(b_hh[h : 2 * h], torch.zeros(h))
    assert ckpt.metadata["training"]["forget_bias"] == 2.0
    plain = tmp_path / "plain"
    _train(dataset_path, plain, "--lr", "0")
    model = load_checkpoint(plain / "push_switch" / "csc" / "r00" / "model.safetensors").model
    assert torch.equal(model.lstm.bias_ih_l0.detach()[h : 2 * h], torch.full((h,), 1.0))


def test_a_huber_return_loss_is_trained_on_recorded_and_checked(
    dataset_path: Path, tmp_path: Path
) -> None:
    out = tmp_path / "runs"
    _train(dataset_path, out, "--return-huber", "0.5", "--first-repeat", "1")
    run = out / "push_switch" / "csc" / "r01"
    assert load_checkpoint(run / "model.safetensors").metadata["training"]["return_huber"] == 0.5
    history = json.loads((run / "history.json").read_text())
    # the criterion is the validation Huber loss, never above the MSE recorded beside it
    assert all(h["val_loss"] <= h["val_return_mse"] + 1e-9 for h in history)
    result = runner.invoke(
        app,
        [
            "train", "--task", "push_switch", "--data", str(dataset_path),
            "--out", str(tmp_path / "bad"), "--return-huber", "0", "--quiet",
        ],
    )  # fmt: skip
    assert result.exit_code == 2 and "return-huber" in result.output
    assert not (tmp_path / "bad").exists()

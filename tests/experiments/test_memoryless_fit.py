"""The least-squares memoryless fit: exact on a Markovian reward, far off where history counts."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from experiments.memoryless_fit import additive_fit_mse, main, memoryless_table
from spectator.training.datasets import generate_dataset, save_dataset


@pytest.fixture(scope="module")
def toy_data(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("data")
    for task in ("toggle_switch", "push_switch", "dial"):
        save_dataset(generate_dataset(task, 600, seed=1), folder / f"{task}.npz")
    return folder


def test_a_memoryless_reward_is_fitted_exactly(toy_data: Path) -> None:
    # Toggle pays switch · v, a function of the instance alone: degree 2 holds it exactly,
    # degree 1 (no product term) cannot.
    assert additive_fit_mse(toy_data / "toggle_switch.npz", repeat=0, degree=2) < 1e-12
    assert additive_fit_mse(toy_data / "toggle_switch.npz", repeat=0, degree=1) > 0.05


def test_a_reward_that_needs_history_leaves_a_floor(toy_data: Path) -> None:
    # Push pays v while a switch flipped by past pushes is on: no additive f recovers it.
    data = np.load(toy_data / "push_switch.npz")
    variance = float(np.var(data["returns"]))
    fit = additive_fit_mse(toy_data / "push_switch.npz", repeat=0, degree=3)
    assert 0.2 * variance < fit < variance


def test_the_table_reads_the_runs_of_each_repeat(toy_data: Path, tmp_path: Path) -> None:
    run = tmp_path / "runs" / "dial" / "isnn" / "r01"
    run.mkdir(parents=True)
    (run / "metrics.json").write_text(json.dumps({"split_seed": 1, "test_return_mse": 9.25}))
    table = memoryless_table(tmp_path / "runs", toy_data, degree=1)
    dial = next(line for line in table.splitlines() if line.startswith("| dial"))
    fit = additive_fit_mse(toy_data / "dial.npz", repeat=1, degree=1)
    assert dial.startswith(f"| dial | {fit:.3f} | {fit:.3f} ± 0.000 | 9.250 | 9.250 ± 0.000 |")
    assert "5.489 ± 0.157" in dial  # the paper's figure beside ours


def test_main_writes_its_section_into_a_new_page(toy_data: Path, tmp_path: Path) -> None:
    doc = tmp_path / "memoryless.md"
    main(["--runs", str(tmp_path / "none"), "--data", str(toy_data), "--doc", str(doc)])
    text = doc.read_text()
    assert text.startswith("# A memoryless model's floor")
    assert "<!-- BEGIN memoryless-fit -->" in text and "| push_switch |" in text
    with pytest.raises(SystemExit):
        main(["--degree", "0"])

"""benchmarks/own_task_labels.py: the memoryless yardstick, the summary line and a tiny run
of the whole pipeline (label store → training → held-out score → JSON and section)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from benchmarks.label_recipe import held_out_bags
from benchmarks.own_task_labels import (
    HEADING,
    memoryless_mse,
    run_benchmark,
    section_text,
    square_index,
)
from experiments.own_task.fetch import fetch_rewards

THIRD = 1 / 3


def test_square_index_reads_row_and_col() -> None:
    obs = np.array([[0, 0], [0, THIRD], [0, 1], [THIRD, 0], [1, 1]], np.float32)
    np.testing.assert_array_equal(square_index(obs), [0, 1, 3, 4, 15])


def test_memoryless_mse_by_hand() -> None:
    # A: home, right, key, home, home -> rewards 0 0 0 1 1; B: home x3 -> 0 0 0 (padded to 5,
    # and the padding, at "home" with reward 0, must not count).
    a = np.array([[0, 0], [0, THIRD], [0, 1], [0, 0], [0, 0]], np.float32)
    b = np.zeros((3, 2), np.float32)
    np.testing.assert_array_equal(fetch_rewards(a), [0, 0, 0, 1, 1])
    bags = held_out_bags([(a, fetch_rewards(a)), (b, fetch_rewards(b))])
    # E[r | home] = 2/6; home's squared errors: A 1/9 + 4/9 + 4/9, B 3 * 1/9 (sum 4/3); the
    # other squares always pay 0. Over 8 steps: 1/6.
    assert memoryless_mse(bags) == pytest.approx(1 / 6)
    # Each square gets its own mean: 2 and 4 on square 4 (mean 3), 0 on home.
    c = np.array([[THIRD, 0], [THIRD, 0], [0, 0]], np.float32)
    bags = held_out_bags([(c, np.array([2.0, 4.0, 0.0], np.float32))])
    assert memoryless_mse(bags) == pytest.approx(2 / 3)


def _run(n: int, seed: int, ratio: float) -> dict[str, object]:
    return {
        "labels": n, "seed": seed, "status": "ok", "split": {"train": 8, "val": 1, "test": 1},
        "batch_size": 8, "max_epochs": 200, "best_epoch": 5, "epochs_run": 9,
        "wall_seconds": 1.0, "held_out_reward_mse": ratio * 0.2, "held_out_return_mse": 1.0,
    }  # fmt: skip


def test_smallest_n_for_every_seed_and_for_the_median() -> None:
    runs = [_run(10, s, q) for s, q in enumerate([0.1, 0.5, 0.2])]
    runs += [_run(20, s, q) for s, q in enumerate([0.1, 0.2, 0.25])]
    runs += [{"labels": 5, "seed": s, "status": "refused", "error": "too few"} for s in range(3)]
    text = section_text(
        runs, [5, 10, 20], [0, 1, 2], 0.2, 3.0, arch="csc", held_out=10, machine="M",
        command="C",
    )  # fmt: skip
    assert "every seed reaches ≤ ¼ of the memoryless MSE: N = 20;" in text
    assert "the median over seeds does: N = 10." in text
    assert "refused: too few" in text
    assert "| 10 | 8/1/1 | 8 | 0.04 (0.02–0.1) | 0.2 (0.1–0.5) | 2/3 |" in text


def test_pipeline_trains_scores_and_writes_the_section(tmp_path: Path) -> None:
    out, path = tmp_path / "benchmarks.md", tmp_path / "sub" / "labels.json"
    out.write_text("# Benchmarks\n\n<!-- BEGIN other -->\nkeep me\n<!-- END other -->\n")
    lines: list[str] = []
    kwargs = {"held_out_n": 30, "max_epochs": 2, "log": lines.append}
    text = run_benchmark([40], [0], "csc", out, path, **kwargs)  # type: ignore[arg-type]
    [run] = json.loads(path.read_text())["runs"]
    assert run["status"] == "ok", run
    assert run["split"] == {"train": 29, "val": 2, "test": 9}  # sha256 of ep-0 … ep-39
    assert run["epochs_run"] <= 2
    assert math.isfinite(run["held_out_reward_mse"]) and run["held_out_reward_mse"] >= 0
    assert math.isfinite(run["held_out_return_mse"])
    page = out.read_text()
    assert "<!-- BEGIN other -->\nkeep me\n<!-- END other -->" in page
    body = page.split("<!-- BEGIN own_task_labels -->\n", 1)[1].split("<!-- END own_task_labels")
    assert body[0].startswith(HEADING) and body[0].strip() == text.strip()
    assert any(line.startswith("N=40 seed=0: split") for line in lines)
    # A rerun with the same settings skips the run; other settings train it again.
    lines.clear()
    run_benchmark([40], [0], "csc", out, path, **kwargs)  # type: ignore[arg-type]
    assert any("skipped" in line for line in lines)
    assert len(json.loads(path.read_text())["runs"]) == 1
    assert page.count("<!-- BEGIN own_task_labels -->") == 1

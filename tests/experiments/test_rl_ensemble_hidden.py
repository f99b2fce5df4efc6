"""The ensemble-hidden RL table: read from the runs' summaries, written into its section."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from experiments.rl.ensemble_hidden import hidden_table, read_finals


def _runs(folder: Path, finals: list[float]) -> None:
    for seed, value in enumerate(finals):
        (folder / f"s{seed:02d}").mkdir(parents=True)
        (folder / f"s{seed:02d}" / "summary.json").write_text(
            json.dumps({"final_oracle_return": value})
        )


def test_the_table_reads_every_source_and_divides_by_the_oracle(tmp_path: Path) -> None:
    runs, oracle = tmp_path / "rl-ensemble", tmp_path / "rl"
    _runs(runs / "key" / "csc-local", [80.0, 82.0, 84.0])
    _runs(runs / "key" / "csc-local-first", [40.0, 44.0])
    _runs(oracle / "key" / "oracle", [85.0, 85.0, 85.0])
    (runs / "key" / "csc-local" / "s03").mkdir()  # unfinished: no summary
    assert read_finals(runs / "key" / "csc-local") == [80.0, 82.0, 84.0]
    body, figures = hidden_table(runs, oracle, ["key"])
    lines = body.splitlines()
    every = next(line for line in lines if "every member's h" in line)
    assert "| 3 | 82.0 ± 1.2 | 0.96 |" in every
    first = next(line for line in lines if "member 0's h alone" in line)
    assert "| 2 | 42.0 ± 2.0 | 0.49 |" in first
    alone = next(line for line in lines if "own reward" in line)
    assert "| 0 | – | – |" in alone
    assert figures["key"]["oracle"] == pytest.approx([85.0] * 3)

"""benchmarks/train_time.py: the seconds of runs trained together are their share of the batch."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

from benchmarks import train_time


def _write(root: Path, task: str, repeat: int, metrics: dict[str, object]) -> None:
    folder = root / task / "csc" / f"r{repeat:02d}"
    folder.mkdir(parents=True)
    (folder / "metrics.json").write_text(json.dumps(metrics))


def _rows(text: str) -> dict[str, list[str]]:
    rows = [line.strip("|").split("|") for line in text.splitlines() if line.startswith("| ")]
    return {r[0].strip(): [c.strip() for c in r] for r in rows if r[0].strip() != "task"}


def test_runs_trained_together_report_their_share_and_no_target(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """Five repeats of a two-start recipe trained as ten members: each run's seconds are 2/10
    of the batch's wall time, and the 120 s target is not read against a wall time that was
    ten members'; runs trained alone keep their own seconds and their target."""
    for r, seconds in enumerate((1000.0, 1200.0, 1100.0)):
        starts = [{"epochs_run": 100, "seconds": seconds}, {"epochs_run": 150, "seconds": 900.0}]
        _write(
            tmp_path, "moving", r, {"train_seconds": seconds, "trained_with": 10, "starts": starts}
        )
    for r, seconds in enumerate((100.0, 140.0)):
        _write(tmp_path, "key", r, {"train_seconds": seconds, "epochs_run": 50})
    monkeypatch.setattr(sys, "argv", ["train_time", "--runs", str(tmp_path)])
    train_time.main()
    rows = _rows(capsys.readouterr().out)
    moving, key = rows["moving"], rows["key"]
    # task, runs, members together, median wall, median share, share range, epochs, s/epoch, target
    assert moving[1:6] == ["3", "10", "1100", "220", "200–240"]
    assert moving[7] == f"{220 / 250:.2f}"
    assert moving[8] == "– (trained with others)"
    assert key[1:6] == ["2", "1", "120", "120", "100–140"]
    assert key[8] == "120 met"

"""``spectator labels import``: episodes and their returns from .npz, JSONL or parquet into the
label store's EPISODES and RETURNS, idempotent by episode_id, checked against the task (built-in
or in TASKS) before anything is written, and every refusal one line with nothing stored."""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from sqlalchemy import func, insert, select
from typer.testing import CliRunner

from spectator.cli import app
from spectator.labelstore import (
    EPISODES,
    METADATA,
    RETURNS,
    TASKS,
    make_engine,
    make_reader_engine,
    read_task_labels,
)
from spectator.training.datasets import generate_dataset, save_dataset

runner = CliRunner()


def _import(path: Path, url: str, task: str, *extra: str, code: int = 0) -> str:
    result = runner.invoke(
        app, ["labels", "import", str(path), "--task", task, "--labels", url, *extra]
    )
    assert result.exit_code == code, result.output
    return result.output


def _error(output: str) -> str:
    lines = [line for line in output.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: ") and "Traceback" not in output, output
    return lines[0]


def _store_with_task(
    tmp_path: Path, name: str = "counting", obs_dim: int = 3, url: str | None = None
) -> str:
    url = url or f"sqlite:///{tmp_path / 'labels.sqlite'}"
    engine = make_engine(url)
    METADATA.create_all(engine)
    with engine.begin() as conn:
        conn.execute(
            insert(TASKS).values(
                name=name, obs_dim=obs_dim, obs_names=None, description=None, digest="0" * 64,
                created_at=time.time(),
            )
        )  # fmt: skip
    engine.dispose()
    return url


def _counts(url: str) -> tuple[int, int]:
    engine = make_reader_engine(url)
    with engine.connect() as conn:
        episodes = conn.execute(select(func.count()).select_from(EPISODES)).scalar_one()
        returns = conn.execute(select(func.count()).select_from(RETURNS)).scalar_one()
    engine.dispose()
    return int(episodes), int(returns)


def _labels(url: str, task: str) -> list[tuple[str, float]]:
    engine = make_reader_engine(url)
    found = [(label.episode_id, label.return_value) for label in read_task_labels(engine, task)]
    engine.dispose()
    return found


def test_a_dataset_file_imports_once_into_a_new_store(tmp_path: Path) -> None:
    dataset = generate_dataset("toggle_switch", 12, seed=0)
    path = save_dataset(dataset, tmp_path / "toggle.npz")
    url = f"sqlite:///{tmp_path / 'new' / 'labels.sqlite'}"  # a built-in task: created
    output = _import(path, url, "toggle_switch", "--source", "rater-a")
    assert "12 episodes of task 'toggle_switch' (12 new, 0 already stored)" in output
    assert "12 return labels (12 new, 0 already stored)" in output
    engine = make_reader_engine(url)
    stored = read_task_labels(engine, "toggle_switch")
    engine.dispose()
    assert [label.source for label in stored] == ["rater-a"] * 12
    np.testing.assert_allclose([label.return_value for label in stored], dataset.returns)
    first = stored[0]
    np.testing.assert_array_equal(first.observations, dataset.bag(0)[0])
    assert first.episode_id.startswith("import-") and len(first.episode_id) == 39

    again = _import(path, url, "toggle_switch")
    assert "(0 new, 12 already stored)" in again and _counts(url) == (12, 12)
    line = _error(_import(path, url, "dial", code=2))
    assert "holds task 'toggle_switch', not 'dial'" in line and _counts(url) == (12, 12)


def test_jsonl_with_and_without_returns_and_ids(tmp_path: Path, label_url: str) -> None:
    url = _store_with_task(tmp_path, url=label_url)  # SQLite, and PostgreSQL where it runs
    lines = [
        {"observations": [[1, 0, 0], [0, 0.5, 1]], "return": 1.0, "episode_id": "a"},
        {"observations": [[0, 0, 0]], "return": 0},
        {"observations": [[0, 1, 2], [3, 4, 5], [6, 7, 8]]},  # unlabelled, to label later
        {"observations": [[0, 0, 0]], "return": 2.5},  # the same trajectory again: its own id
    ]
    path = tmp_path / "episodes.jsonl"
    path.write_text("\n".join(json.dumps(line) for line in lines) + "\n\n")
    output = _import(path, url, "counting")
    assert "4 episodes of task 'counting' (4 new" in output and "3 return labels (3 new" in output
    assert _counts(url) == (4, 3)
    labels = dict(_labels(url, "counting"))
    assert labels["a"] == 1.0 and sorted(labels.values()) == [0.0, 1.0, 2.5]
    assert sum(k.endswith("-2") for k in labels) == 1  # the second copy of [[0, 0, 0]]
    assert "(0 new, 4 already stored)" in _import(path, url, "counting")
    stats = runner.invoke(app, ["labels", "stats", "--labels", url])
    assert stats.exit_code == 0, stats.output
    assert "task counting: 4 episodes (7 steps), 3 labelled, 1 unlabelled" in stats.output
    assert "labels by source: import 3" in stats.output
    as_json = json.loads(runner.invoke(app, ["labels", "stats", "--labels", url, "--json"]).output)
    assert as_json["models"] == []
    assert as_json["tasks"] == [
        {"task": "counting", "episodes": 4, "labelled": 3, "unlabelled": 1, "steps": 7,
         "sources": {"import": 3}, "preferences": 0, "preference_sources": {}, "ratings": 0,
         "rating_sources": {}, "scale": ["bad", "neutral", "good"],
         "rating_levels": {"bad": 0, "neutral": 0, "good": 0}}
    ]  # fmt: skip

    conflict = tmp_path / "conflict.jsonl"
    conflict.write_text(
        json.dumps({"observations": [[9, 9, 9]], "return": 1.0, "episode_id": "new"})
        + "\n"
        + json.dumps({"observations": [[1, 0, 0], [0, 0.5, 1]], "return": 7.0, "episode_id": "a"})
    )
    line = _error(_import(conflict, url, "counting", code=2))
    assert "conflict.jsonl line 2" in line and "labelled 1.0 already, not 7.0" in line
    assert _counts(url) == (4, 3)  # nothing of the file was stored, not even line 1


@pytest.mark.parametrize(
    ("line", "message"),
    [
        (
            '{"observations": [[1, 2]], "return": 1}',
            "observes 2 features; task 'counting' observes 3",
        ),
        ('{"observations": [[1, 2, 3]], "retrun": 1}', "unknown field 'retrun'"),
        ('{"observations": [[1, 2, 3], [1]]}', "rows of D numbers"),
        ('{"observations": [[1, "x", 3]]}', "rows of D numbers"),
        ('{"observations": [[1, 2, 1e39]]}', "observation 0 is not finite in float32"),
        ('{"observations": [[1, 2, 3]], "return": "high"}', "return must be a number"),
        ('{"observations": [[1, 2, 3]], "episode_id": ""}', "episode_id must be a string"),
        ("[1, 2, 3]", "expected a JSON object"),
        ("{not json", "not JSON"),
    ],
)
def test_a_bad_line_is_named_and_nothing_is_stored(tmp_path: Path, line: str, message: str) -> None:
    url = _store_with_task(tmp_path)
    path = tmp_path / "bad.jsonl"
    path.write_text(json.dumps({"observations": [[0, 0, 0]], "return": 1.0}) + "\n" + line + "\n")
    error = _error(_import(path, url, "counting", code=2))
    assert message in error, error
    assert _counts(url) == (0, 0)


def test_an_unknown_task_or_format_is_refused_without_creating_a_store(tmp_path: Path) -> None:
    path = tmp_path / "e.jsonl"
    path.write_text(json.dumps({"observations": [[0.0]], "return": 1.0}) + "\n")
    url = f"sqlite:///{tmp_path / 'none.sqlite'}"
    line = _error(_import(path, url, "mine", code=2))
    assert "unknown task 'mine'" in line and "POST /v1/tasks" in line
    assert not (tmp_path / "none.sqlite").exists()
    other = tmp_path / "e.csv"
    other.write_text("1,2\n")
    assert "unknown format '.csv'" in _error(_import(other, url, "key", code=2))
    assert "no file at" in _error(_import(tmp_path / "gone.jsonl", url, "key", code=2))


def test_parquet_without_pyarrow_says_to_install_it(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setitem(sys.modules, "pyarrow", None)  # as if it were not installed
    monkeypatch.setitem(sys.modules, "pyarrow.parquet", None)
    path = tmp_path / "episodes.parquet"
    path.write_bytes(b"PAR1")
    url = _store_with_task(tmp_path)
    assert "needs pyarrow: pip install pyarrow" in _error(_import(path, url, "counting", code=2))


def test_parquet_imports_the_same_fields(tmp_path: Path) -> None:
    pa = pytest.importorskip("pyarrow", reason="pyarrow is not installed (an optional reader)")
    import pyarrow.parquet as pq

    table = pa.table(
        {
            "observations": [[[1.0, 0.0, 0.0], [0.0, 1.0, 2.0]], [[0.5, 0.5, 0.5]]],
            "return": [1.0, None],
            "episode_id": ["p1", "p2"],
        }
    )
    path = tmp_path / "episodes.parquet"
    pq.write_table(table, path)
    url = _store_with_task(tmp_path)
    output = _import(path, url, "counting")
    assert "2 episodes" in output and "1 return labels (1 new" in output
    assert _labels(url, "counting") == [("p1", 1.0)] and _counts(url) == (2, 1)

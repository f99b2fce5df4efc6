"""``spectator labels stats / export --task / import`` with every label kind (issue 21): a store
written by the real service exports to JSONL and imports into another store as it was
(episodes, returns of both forms, ratings, preferences, the scale, with their sources), again
without storing anything twice; a file of the first format still imports as before; bad
lines of the new kinds are one line each and store nothing."""

from __future__ import annotations

import json
import time
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from sqlalchemy import func, insert, select
from typer.testing import CliRunner

from spectator.cli import app
from spectator.labelstore import (
    EPISODES,
    LABELS,
    METADATA,
    PREFERENCES,
    RATINGS,
    RETURNS,
    TASK_SCALES,
    TASKS,
    content_digest,
    encode_observations,
    make_engine,
    make_reader_engine,
    read_task_episodes,
    read_task_labels,
    read_task_preferences,
    read_task_ratings,
    read_task_scale,
)
from spectator.service import Settings, create_app

with warnings.catch_warnings():
    warnings.filterwarnings("ignore", message=".*install `httpx2`", category=UserWarning)
    from fastapi.testclient import TestClient

runner = CliRunner()
X1 = [[0.0, 0.5], [0.25, 0.75]]
X2 = [[1.0, -1.0]]
X3 = [[2.0, 2.0], [3.0, 3.0], [4.0, 4.0]]


def _invoke(*args: str, code: int = 0) -> str:
    result = runner.invoke(app, list(args))
    assert result.exit_code == code, result.output
    return result.output


def _error(output: str) -> str:
    lines = [line for line in output.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: ") and "Traceback" not in output, output
    return lines[0]


def _task_row(url: str, name: str = "pair", obs_dim: int = 2) -> None:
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


def _served_store(tmp_path: Path) -> str:
    """A store written through the service: task pair, a scale, episodes, returns (both
    forms), ratings and preferences from several sources."""
    url = f"sqlite:///{tmp_path / 'served.sqlite'}"
    (tmp_path / "models").mkdir()
    with TestClient(create_app(Settings(models_dir=tmp_path / "models", label_store=url))) as c:
        writes: list[tuple[str, str, dict[str, Any]]] = [
            ("POST", "/v1/tasks", {"name": "pair", "obs_dim": 2}),
            ("PUT", "/v1/tasks/pair/scale", {"scale": ["no", "meh", "yes", "wow"]}),
            ("POST", "/v1/episodes", {"task": "pair", "observations": X1, "episode_id": "e1",
                                      "source": "ppo"}),
            ("POST", "/v1/episodes", {"task": "pair", "observations": X2, "episode_id": "e2"}),
            ("POST", "/v1/labels", {"episode_id": "e1", "return": 1.5, "source": "oracle"}),
            ("POST", "/v1/labels", {"task": "pair", "observations": X3, "return": -2.0,
                                    "episode_id": "e3", "source": "human"}),
            ("POST", "/v1/ratings", {"task": "pair", "episode_id": "e1", "rating": "wow",
                                     "source": "ann"}),
            ("POST", "/v1/ratings", {"task": "pair", "episode_id": "e3", "rating": 0,
                                     "source": "human"}),
            ("POST", "/v1/ratings", {"task": "pair", "observations": [[9.0, 9.0]], "rating": 1}),
            ("POST", "/v1/preferences", {"task": "pair", "a": "e1", "b": "e2", "preferred": "a",
                                         "preference_id": "p1", "source": "ann"}),
            ("POST", "/v1/preferences", {"task": "pair", "a": "e3", "b": [[7.0, 7.0]],
                                         "preferred": "tie", "source": "bo"}),
            ("POST", "/v1/preferences", {"task": "pair", "a": "e2", "b": "e3", "preferred": "b",
                                         "source": "bo"}),
        ]  # fmt: skip
        for method, path, body in writes:
            answer = c.request(method, path, json=body)
            assert answer.status_code == 201, (path, answer.text)
    # A model-form label of the task's model (no served model needed to write the row).
    engine = make_engine(url)
    x = np.float32([[5.0, 5.0], [6.0, 6.0]])
    with engine.begin() as conn:
        conn.execute(
            insert(LABELS).values(
                episode_id="m1", model="pair-csc", model_version=1, source="api", return_value=4.0,
                steps=2, obs_dim=2, observations=encode_observations(x),
                digest=content_digest("pair-csc", "api", 4.0, x), session_id=None,
                created_at=time.time(),
            )
        )  # fmt: skip
    engine.dispose()
    return url


def _everything(url: str, task: str = "pair") -> dict[str, Any]:
    engine = make_reader_engine(url)
    try:
        episodes = read_task_episodes(engine, task)
        with engine.connect() as conn:
            episode_sources = dict(
                conn.execute(
                    select(EPISODES.c.episode_id, EPISODES.c.source).where(EPISODES.c.task == task)
                ).all()
            )
        return {
            "returns": [
                (t.episode_id, t.observations.tolist(), t.return_value, t.source)
                for t in read_task_labels(engine, task)
            ],
            "preferences": read_task_preferences(engine, task),
            "ratings": read_task_ratings(engine, task),
            "scale": read_task_scale(engine, task),
            "episodes": {k: v.tolist() for k, v in episodes.items()},
            "episode_sources": episode_sources,
        }
    finally:
        engine.dispose()


def _rows(url: str) -> dict[str, int]:
    engine = make_reader_engine(url)
    with engine.connect() as conn:
        counts = {
            t.name: int(conn.execute(select(func.count()).select_from(t)).scalar_one())
            for t in (EPISODES, RETURNS, RATINGS, PREFERENCES, TASK_SCALES)
        }
    engine.dispose()
    return counts


def test_every_kind_exports_and_imports_into_another_store_as_it_was(tmp_path: Path) -> None:
    served = _served_store(tmp_path)
    out = tmp_path / "export" / "pair.jsonl"
    said = _invoke("labels", "export", "--task", "pair", "--out", str(out), "--labels", served)
    assert "6 episodes of task 'pair' with 3 return labels, 3 ratings and 3 preferences" in said
    assert "scale no, meh, yes, wow" in said
    lines = [json.loads(line) for line in out.read_text().splitlines()]
    assert lines[0] == {"kind": "scale", "scale": ["no", "meh", "yes", "wow"]}
    e1 = next(line for line in lines if line.get("episode_id") == "e1")
    assert e1 == {"episode_id": "e1", "observations": X1, "source": "ppo", "return": 1.5,
                  "return_source": "oracle", "rating": "wow", "rating_source": "ann"}  # fmt: skip
    assert [line["kind"] for line in lines if "kind" in line] == ["scale"] + ["preference"] * 3

    target = f"sqlite:///{tmp_path / 'target.sqlite'}"
    _task_row(target)
    output = _invoke("labels", "import", str(out), "--task", "pair", "--labels", target)
    assert "6 episodes of task 'pair' (6 new, 0 already stored)" in output
    assert "3 return labels (3 new" in output and "3 ratings (3 new" in output
    assert "3 preferences (3 new" in output and "scale is now no, meh, yes, wow" in output
    before, after = _everything(served), _everything(target)
    # The model-form label is an episode with its return in the target: the same to training.
    m1 = {"m1": [[5.0, 5.0], [6.0, 6.0]]}
    assert after == before | {
        "episodes": before["episodes"] | m1,
        "episode_sources": before["episode_sources"] | {"m1": "api"},
    }
    assert list(after["episodes"]) == [*before["episodes"], "m1"]
    assert len(after["preferences"]) == 3 and after["ratings"][0].rating == 3

    stored = _rows(target)
    again = _invoke("labels", "import", str(out), "--task", "pair", "--labels", target)
    assert "(0 new, 6 already stored)" in again and "3 preferences (0 new, 3 already" in again
    assert "scale is now" not in again and _rows(target) == stored

    stats = _invoke("labels", "stats", "--labels", target)
    assert "preferences: 3; by source: ann 1, bo 2" in stats
    assert "ratings: 3 (no 1, meh 1, yes 0, wow 1); by source: ann 1, api 1, human 1" in stats
    as_json = json.loads(_invoke("labels", "stats", "--labels", target, "--json"))
    (task,) = as_json["tasks"]
    assert task["preferences"] == 3 and task["preference_sources"] == {"ann": 1, "bo": 2}
    assert task["rating_levels"] == {"no": 1, "meh": 1, "yes": 0, "wow": 1}
    assert task["scale"] == ["no", "meh", "yes", "wow"] and task["ratings"] == 3

    only = tmp_path / "ann.jsonl"
    said = _invoke(
        "labels", "export", "--task", "pair", "--out", str(only), "--labels", served,
        "--source", "ann",
    )  # fmt: skip
    assert "with 0 return labels, 1 ratings and 1 preferences" in said


def test_a_file_of_the_first_format_still_imports(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 'labels.sqlite'}"
    _task_row(url, "counting", 3)
    path = tmp_path / "old.jsonl"
    path.write_text(
        '{"observations": [[1, 0, 0], [0, 0.5, 1]], "return": 1.0, "episode_id": "a"}\n'
        '{"observations": [[0, 0, 0]], "return": null}\n'
        '{"observations": [[0, 1, 2]]}\n'
    )
    output = _invoke("labels", "import", str(path), "--task", "counting", "--labels", url)
    assert output.strip().endswith(
        "3 episodes of task 'counting' (3 new, 0 already stored), 1 return labels (1 new, "
        "0 already stored)"
    )
    assert _rows(url) == {
        "spectator_episodes": 3,
        "spectator_returns": 1,
        "spectator_ratings": 0,
        "spectator_preferences": 0,
        "spectator_task_scales": 0,  # no rating: no scale fixed
    }
    found = _everything(url, "counting")
    assert found["returns"] == [("a", [[1.0, 0.0, 0.0], [0.0, 0.5, 1.0]], 1.0, "import")]
    assert set(found["episode_sources"].values()) == {"import"}


def test_ratings_without_a_scale_fix_the_default_and_preferences_reach_stored_episodes(
    tmp_path: Path,
) -> None:
    url = f"sqlite:///{tmp_path / 'labels.sqlite'}"
    _task_row(url)
    first = tmp_path / "first.jsonl"
    first.write_text(json.dumps({"observations": X1, "episode_id": "s1", "rating": "good"}) + "\n")
    assert "the task's rating scale is now bad, neutral, good" in _invoke(
        "labels", "import", str(first), "--task", "pair", "--labels", url, "--source", "r1"
    )
    second = tmp_path / "second.jsonl"
    second.write_text(
        json.dumps({"observations": X2, "episode_id": "s2", "rating": 0, "source": "r2"}) + "\n"
        + json.dumps({"kind": "preference", "a": "s1", "b": "s2", "preferred": "b"}) + "\n"
    )  # fmt: skip
    output = _invoke("labels", "import", str(second), "--task", "pair", "--labels", url)
    assert "1 preferences (1 new" in output and "scale is now" not in output
    found = _everything(url)
    assert [(r.episode_id, r.rating, r.source) for r in found["ratings"]] == [
        ("s1", 2, "r1"),
        ("s2", 0, "r2"),
    ]
    (preference,) = found["preferences"]
    assert (preference.a, preference.b, preference.preferred) == ("s1", "s2", "b")
    assert preference.preference_id.startswith("import-") and preference.source == "import"
    again = _invoke("labels", "import", str(second), "--task", "pair", "--labels", url)
    assert again.count("(0 new, 1 already stored)") == 3  # episode, rating, preference


def _bad(line: str | list[str]) -> str:
    return "\n".join([line] if isinstance(line, str) else line) + "\n"


@pytest.mark.parametrize(
    ("text", "message"),
    [
        (_bad('{"observations": [[1, 2]], "rating": "great"}'), "rating 'great' is not on"),
        (_bad('{"observations": [[1, 2]], "rating": 3}'), "rating 3 is not on"),
        (_bad('{"observations": [[1, 2]], "rating": -1}'), "rating must be a level's name"),
        (_bad('{"observations": [[1, 2]], "rating": true}'), "rating must be a level's name"),
        (_bad('{"kind": "preference", "a": "x1", "b": "x1", "preferred": "a"}'), "the same"),
        (_bad('{"kind": "preference", "a": "x1", "b": "x2", "preferred": "c"}'), "preferred"),
        (_bad('{"kind": "preference", "a": "x1", "preferred": "a"}'), "a preference needs b"),
        (_bad('{"kind": "preference", "a": "e1", "b": "nope", "preferred": "a"}'),
         "b 'nope' is neither an episode of the file nor a stored episode"),
        (_bad('{"kind": "preference", "a": "e1", "b": "o1", "preferred": "a"}'),
         "b 'o1' is an episode of task 'other'"),
        (_bad('{"kind": "preference", "a": "e1", "b": "e2", "preferred": "a", "x": 1}'),
         "unknown field 'x'"),
        (_bad('{"kind": "rating"}'), "unknown kind 'rating'"),
        (_bad(['{"kind": "scale", "scale": ["a", "b"]}'] * 2), "holds 2 scales"),
        (_bad('{"kind": "scale", "scale": ["a"]}'), "scale must be a list of 2"),
        (_bad('{"kind": "scale", "scale": ["a", "a"]}'), "scale must be a list of 2"),
        (_bad('{"kind": "scale", "scale": ["lo", "hi"]}'), "is not the one of task 'pair'"),
        (_bad('{"observations": [[0.0, 0.5], [0.25, 0.75]], "episode_id": "e1", "rating": 0}'),
         "is rated 'good' already, not 'bad'"),
        (_bad(['{"kind": "preference", "preference_id": "p1", "a": "e1", "b": "e2", '
               '"preferred": "b"}']), "preference_id 'p1' is stored already"),
    ],
)  # fmt: skip
def test_a_bad_line_of_a_new_kind_is_named_and_nothing_is_stored(
    tmp_path: Path, text: str, message: str
) -> None:
    url = f"sqlite:///{tmp_path / 'labels.sqlite'}"
    _task_row(url)
    engine = make_engine(url)  # a second task, for a preference across tasks
    with engine.begin() as conn:
        conn.execute(
            insert(TASKS).values(
                name="other", obs_dim=2, obs_names=None, description=None, digest="1" * 64,
                created_at=time.time(),
            )
        )  # fmt: skip
    engine.dispose()
    setup = tmp_path / "setup.jsonl"
    setup.write_text(
        json.dumps({"observations": X1, "episode_id": "e1", "rating": "good"}) + "\n"
        + json.dumps({"observations": X2, "episode_id": "e2"}) + "\n"
        + json.dumps({"kind": "preference", "preference_id": "p1", "a": "e1", "b": "e2",
                      "preferred": "a"}) + "\n"
    )  # fmt: skip
    _invoke("labels", "import", str(setup), "--task", "pair", "--labels", url)
    other = tmp_path / "other.jsonl"
    other.write_text(json.dumps({"observations": X3, "episode_id": "o1"}) + "\n")
    _invoke("labels", "import", str(other), "--task", "other", "--labels", url)
    before = _rows(url)
    path = tmp_path / "bad.jsonl"
    path.write_text(json.dumps({"observations": [[8.0, 8.0]], "episode_id": "fresh"}) + "\n" + text)
    line = _error(_invoke("labels", "import", str(path), "--task", "pair", "--labels", url, code=2))
    assert message in line, line
    assert _rows(url) == before  # not even the good first line


def test_export_refuses_what_it_cannot_write(tmp_path: Path) -> None:
    served = _served_store(tmp_path)
    out = str(tmp_path / "x.jsonl")
    assert "one of --model" in _error(
        _invoke("labels", "export", "--out", out, "--labels", served, code=2)
    )
    assert "one of --model" in _error(
        _invoke(
            "labels",
            "export",
            "--model",
            "pair-csc",
            "--task",
            "pair",
            "--out",
            out,
            "--labels",
            served,
            code=2,
        )
    )
    assert ".jsonl" in _error(
        _invoke(
            "labels",
            "export",
            "--task",
            "pair",
            "--out",
            str(tmp_path / "x.npz"),
            "--labels",
            served,
            code=2,
        )
    )
    assert "no stored episodes" in _error(
        _invoke("labels", "export", "--task", "nothing", "--out", out, "--labels", served, code=2)
    )
    assert not Path(out).exists()

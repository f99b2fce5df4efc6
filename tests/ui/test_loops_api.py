"""The online loops a server shows (``spectator serve --loop DIR``): ``GET /v1/loops`` and
``GET /v1/loops/{name}`` in-process over loop folders written here (a torn last line, a
missing episodes file, a folder not started yet, a long loop sampled, a loop finished and
resumed), their token rule, ``--loop`` on the command line, and the loop's own server
showing its folder."""

from __future__ import annotations

import json
import os
import time
import warnings
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from ui_helpers import write_loop

from spectator.service import Settings, create_app
from spectator.service.ui.loop_schemas import LoopList, LoopSeries
from spectator.service.ui.loops import LoopFolders

with warnings.catch_warnings():
    warnings.filterwarnings("ignore", message=".*install `httpx2`", category=UserWarning)
    from fastapi.testclient import TestClient

TOKEN = "loops-token-0123456789abcdef"


def _client(tmp_path: Path, loops: list[Path], **settings: Any) -> Iterator[TestClient]:
    values: dict[str, Any] = {
        "models_dir": tmp_path / "no-models",
        "poll_interval_s": 0,
        "label_store": f"sqlite:///{tmp_path / 'labels.sqlite'}",
        "loops": loops,
    }
    with TestClient(create_app(Settings(**values, **settings))) as client:
        yield client


@pytest.fixture
def folders(tmp_path: Path) -> dict[str, Path]:
    """key-test (torn last line), a loop without episodes.jsonl, one not started."""
    out = {"full": tmp_path / "loops" / "a", "bare": tmp_path / "loops" / "b"}
    write_loop(out["full"])
    write_loop(out["bare"], episodes=False, torn=False)
    state = json.loads((out["bare"] / "state.json").read_text())
    (out["bare"] / "state.json").write_text(json.dumps(dict(state, loop_id="bare one!")))
    out["later"] = tmp_path / "loops" / "not-yet"
    return out


@pytest.fixture
def client(tmp_path: Path, folders: dict[str, Path]) -> Iterator[TestClient]:
    yield from _client(tmp_path, [folders["full"], folders["bare"], folders["later"]])


def test_the_listing_sums_up_each_loop(client: TestClient, folders: dict[str, Path]) -> None:
    answer = client.get("/v1/loops").json()
    LoopList.model_validate(answer)
    full, bare, later = answer["loops"]
    assert full["name"] == "key-test" and full["directory"] == str(folders["full"])
    assert (full["task"], full["kind"], full["labeller"], full["model"], full["algo"]) == (
        "key",
        "return",
        "oracle",
        "key-csc",
        "dqn",
    )
    assert full["status"] == "running" and full["budget"] == 60 and full["labels"] == 25
    assert full["env_steps"] == 2501 and full["env_steps_target"] == 3000
    assert full["episodes"] == 25 and full["versions"] == [1, 2]
    assert full["mean_env_return"] == pytest.approx(0.4)
    assert full["started_at"] == "2026-12-17T04:33:20.000Z" and full["idle_s"] >= 0
    # Its loop_id, made a name; no episodes file: no episodes, the rest as written.
    assert bare["name"] == "bare-one" and bare["episodes"] == 0 and bare["versions"] == [1, 2]
    assert later == dict(
        later,
        name="not-yet",
        status="not started",
        task=None,
        labels=0,
        env_steps=0,
        episodes=0,
        versions=[],
        updated_at=None,
    )


def test_one_loop_s_series_skips_the_torn_last_line(client: TestClient) -> None:
    answer = client.get("/v1/loops/key-test").json()
    LoopSeries.model_validate(answer)
    assert answer["loop"]["name"] == "key-test" and answer["config"]["budget"] == 60
    rounds = answer["labels"]
    assert [r["env_steps"] for r in rounds] == [501, 1001, 1501, 2001, 2501]  # not the torn one
    assert [r["labels"] for r in rounds] == [5, 10, 15, 20, 25]
    assert rounds[2]["version"] == 1 and rounds[0]["version"] is None
    versions = answer["versions"]
    assert [(v["version"], v["at_env_steps"], v["labels"]) for v in versions] == [
        (1, 1001, 10),
        (2, 2001, 20),
    ]
    assert versions[1]["gate"]["candidate"] == 0.4 and versions[1]["gate"]["current"] == 0.5
    assert versions[0]["relabel"]["transitions"] == 1000
    assert [(r["status"], r["version"]) for r in answer["retrains"]] == [
        ("published", 1),
        ("published", 2),
        ("refused", None),
    ]
    assert answer["retrains"][2]["gate"]["passed"] is False
    episodes = answer["episodes"]
    assert episodes["total"] == 25 and episodes["every"] == 1 and episodes["mean_over"] == 10
    assert episodes["env_steps"] == [100 * (i + 1) for i in range(25)]
    assert episodes["version"][:3] == [None, None, None] and episodes["version"][-1] == 2
    env = np.array([float(i % 3 == 0) for i in range(25)])
    assert episodes["env_return"] == env.tolist()
    want = [env[max(0, i - 9) : i + 1].mean() for i in range(25)]
    assert np.allclose(episodes["env_return_mean"], want)
    assert episodes["served_return"][-1] == pytest.approx(0.48)
    assert answer["done"] is None and answer["resumes"] == []


def test_a_loop_without_files_has_empty_series(client: TestClient) -> None:
    bare = client.get("/v1/loops/bare-one").json()
    assert bare["episodes"]["total"] == 0 and bare["episodes"]["env_steps"] == []
    assert len(bare["labels"]) == 5  # its status file is whole
    later = client.get("/v1/loops/not-yet").json()
    LoopSeries.model_validate(later)
    assert later["labels"] == [] and later["versions"] == [] and later["config"] == {}


def test_an_unknown_loop_is_a_404_problem(client: TestClient) -> None:
    missing = client.get("/v1/loops/nope")
    assert missing.status_code == 404
    assert missing.headers["content-type"] == "application/problem+json"
    body = missing.json()
    assert body["type"] == "urn:spectator:problem:loop-not-found" and body["loop"] == "nope"
    assert "key-test, bare-one, not-yet" in body["detail"]
    assert client.get("/v1/loops/" + "x" * 65).status_code == 422


def test_without_loops_the_listing_is_empty(tmp_path: Path) -> None:
    for client in _client(tmp_path, []):
        assert client.get("/v1/loops").json() == {"loops": []}
        detail = client.get("/v1/loops/key-test").json()["detail"]
        assert "spectator serve --loop DIR" in detail


def test_lines_are_read_as_the_loop_writes_them(tmp_path: Path) -> None:
    folder = tmp_path / "loop"
    write_loop(folder)
    loops = LoopFolders([folder])
    assert len(loops.series("key-test")["labels"]) == 5  # type: ignore[index]
    # The torn line finished, and another round after it.
    with (folder / "status.jsonl").open("a") as out:
        out.write('01, "labels": 30, "time": 1797482030.0}\n')
        out.write(json.dumps({"event": "labels", "env_steps": 3000, "labels": 35}) + "\n")
        out.write("not json at all\n")
    with (folder / "episodes.jsonl").open("a") as out:
        out.write(json.dumps({"env_steps": 2600, "env_return": None, "served_return": 1.0}))
    series = loops.series("key-test")
    assert series is not None
    assert [r["labels"] for r in series["labels"]][-2:] == [30, 35]
    # A last line without its newline is read when it is a whole record already.
    episodes = series["episodes"]
    assert episodes["total"] == 26 and episodes["env_return"][-1] is None
    assert episodes["env_return_mean"][-1] == pytest.approx(
        np.mean([float(i % 3 == 0) for i in range(16, 25)])
    )
    # A file replaced by a shorter one is read again from its start.
    (folder / "episodes.jsonl").write_text(json.dumps({"env_steps": 50, "env_return": 2.0}) + "\n")
    assert loops.series("key-test")["episodes"]["env_steps"] == [50]  # type: ignore[index]


def test_a_long_loop_is_sampled_to_2000_points(tmp_path: Path) -> None:
    folder = tmp_path / "long"
    write_loop(folder, episodes=False)
    rows = [
        json.dumps({"env_steps": 10 * (i + 1), "env_return": float(i), "served_return": 0.5})
        for i in range(5001)
    ]
    (folder / "episodes.jsonl").write_text("\n".join(rows) + "\n")
    episodes = LoopFolders([folder]).series("key-test")["episodes"]  # type: ignore[index]
    assert episodes["total"] == 5001 and episodes["every"] == 3
    assert len(episodes["env_steps"]) == 1667 and episodes["env_steps"][-1] == 50010
    assert episodes["env_steps"][0] == 30  # every third, the last one kept
    assert episodes["env_return"][-1] == 5000.0
    assert episodes["env_return_mean"][-1] == pytest.approx(np.mean(np.arange(4991, 5001)))


def test_a_finished_loop_and_a_resumed_one(tmp_path: Path) -> None:
    folder = tmp_path / "done"
    write_loop(folder, torn=False)
    done = {"event": "done", "env_steps": 3000, "labels": 30, "versions": [1, 2], "episodes": 30}
    with (folder / "status.jsonl").open("a") as out:
        out.write(json.dumps(done) + "\n")
    loops = LoopFolders([folder, folder])  # the same folder twice is shown once
    series = loops.series("key-test")
    assert series is not None and len(loops.summaries()) == 1
    assert series["loop"]["status"] == "finished" and series["done"]["labels"] == 30
    with (folder / "status.jsonl").open("a") as out:
        out.write(json.dumps({"event": "resume", "env_steps": 3000, "time": 1.0}) + "\n")
    series = loops.series("key-test")
    assert series is not None and series["loop"]["status"] == "running"
    assert series["done"] is None and series["resumes"] == [{"env_steps": 3000, "time": 1.0}]


def test_two_loops_of_one_id_get_two_names(tmp_path: Path) -> None:
    write_loop(tmp_path / "one")
    write_loop(tmp_path / "two")
    loops = LoopFolders([tmp_path / "one", tmp_path / "two"], clock=lambda: 1797482100.0)
    assert [s["name"] for s in loops.summaries()] == ["key-test", "key-test-2"]
    assert loops.series("key-test-2")["loop"]["directory"] == str(tmp_path / "two")  # type: ignore[index]


def test_with_scope_all_the_loop_reads_need_the_token(tmp_path: Path) -> None:
    write_loop(tmp_path / "loop")
    auth = {"Authorization": f"Bearer {TOKEN}"}
    for client in _client(tmp_path, [tmp_path / "loop"], api_tokens=TOKEN, auth_scope="all"):
        for path in ("/v1/loops", "/v1/loops/key-test"):
            refused = client.get(path)
            assert refused.status_code == 401 and refused.json()["type"].endswith(":unauthorized")
            assert client.get(path, headers=auth).status_code == 200
    for client in _client(tmp_path, [tmp_path / "loop"], api_tokens=TOKEN):  # scope admin
        assert client.get("/v1/loops/key-test").status_code == 200


def test_the_routes_are_documented(client: TestClient) -> None:
    paths = client.get("/openapi.json").json()["paths"]
    listing, one = paths["/v1/loops"]["get"], paths["/v1/loops/{name}"]["get"]
    assert listing["responses"]["200"]["content"]["application/json"]["schema"]["$ref"].endswith(
        "/LoopList"
    )
    assert "404" in one["responses"] and "401" in one["responses"]


def test_spectator_serve_loop_names_the_folders(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import uvicorn
    from typer.testing import CliRunner

    from spectator.cli import app

    monkeypatch.delenv("SPECTATOR_LOOPS", raising=False)
    monkeypatch.setattr(uvicorn, "run", lambda *a, **k: None)
    monkeypatch.chdir(tmp_path)
    try:
        result = CliRunner().invoke(app, ["serve", "--loop", "a", "--loop", str(tmp_path / "b")])
        assert result.exit_code == 0, result.output
        a, b = (tmp_path / "a").resolve(), (tmp_path / "b").resolve()
        assert os.environ["SPECTATOR_LOOPS"] == f"{a}{os.pathsep}{b}"
        assert Settings().loops == [a, b]
    finally:
        os.environ.pop("SPECTATOR_LOOPS", None)


def test_the_loop_s_own_server_shows_its_folder(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from spectator.training.online import LoopConfig, OnlineLoop, OracleLabeller
    from spectator.training.online import loop as loop_module
    from spectator.training.online.labellers import builtin_return_fn
    from spectator.training.online.own_server import serve_command

    command = serve_command(8123, Path("loops/key"))
    assert command[-4:] == ["--port", "8123", "--loop", str(Path("loops/key").absolute())]
    assert "--loop" not in serve_command(8123)
    made: dict[str, Any] = {}

    class Server:
        url = "http://127.0.0.1:8123"

        def __init__(self, models: Path, labels: str, log: Path, *, loop: Path) -> None:
            made["loop"] = loop

        def wait_ready(self) -> None:
            pass

    class Client:
        def __init__(self, url: str, token: str | None = None) -> None:
            pass

        def ready(self) -> bool:
            return True

    monkeypatch.setattr(loop_module, "OwnServer", Server)
    monkeypatch.setattr(loop_module, "RewardClient", Client)
    said: list[str] = []
    config = LoopConfig(task="key", directory=tmp_path / "key")
    loop = OnlineLoop(config, labeller=OracleLabeller(builtin_return_fn("key")), echo=said.append)
    loop._connect()
    assert made["loop"] == tmp_path / "key"
    assert said == [
        "the loop's server: http://127.0.0.1:8123; watch it at http://127.0.0.1:8123/ui#/loops"
    ]


def test_reading_a_loop_is_quick(tmp_path: Path) -> None:
    """A page polls every 5 s: a poll of a 20,000-episode loop reads the new lines only."""
    folder = tmp_path / "big"
    write_loop(folder, episodes=False)
    line = json.dumps({"env_steps": 1, "env_return": 0.5, "served_return": 0.25}) + "\n"
    (folder / "episodes.jsonl").write_text(line * 20_000)
    loops = LoopFolders([folder])
    loops.series("key-test")
    start = time.perf_counter()
    for _ in range(3):
        loops.series("key-test")
    assert (time.perf_counter() - start) / 3 < 0.25

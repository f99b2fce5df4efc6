"""``spectator tasks create | list | show`` against a MockTransport-backed client that answers
as the service contract says (GET/POST /v1/tasks, GET /v1/tasks/{name})."""

from __future__ import annotations

import json
import re
from typing import Any

import httpx
import pytest
from typer.testing import CliRunner

from spectator.cli import app, tasks_cmd
from spectator.client import RetryPolicy, RewardClient

runner = CliRunner()

NAME = re.compile(r"^[a-z][a-z0-9_]{0,63}$")
KEY = {
    "name": "key",
    "obs_dim": 2,
    "obs_names": ["x", "y"],
    "description": "Key and treasure",
    "builtin": True,
    "episodes": 4,
    "labels": {"return": 3},
    "models": ["key-csc", "key-ins"],
}


def _problem(status: int, slug: str, detail: str) -> httpx.Response:
    body = {
        "type": f"urn:spectator:problem:{slug}",
        "title": slug.replace("-", " ").capitalize(),
        "status": status,
        "detail": detail,
    }
    return httpx.Response(
        status, content=json.dumps(body), headers={"content-type": "application/problem+json"}
    )


class TaskServer:
    """The contract's task routes, in memory; ``token`` is the admin token writes need."""

    def __init__(self, token: str | None = None) -> None:
        self.token = token
        self.user: dict[str, dict[str, Any]] = {}
        self.seen: list[tuple[str, str, Any, str | None]] = []

    def obj(self, spec: dict[str, Any]) -> dict[str, Any]:
        return spec | {"builtin": False, "episodes": 0, "labels": {"return": 0}, "models": []}

    def __call__(self, request: httpx.Request) -> httpx.Response:
        body = json.loads(request.content) if request.content else None
        auth = request.headers.get("authorization")
        self.seen.append((request.method, request.url.path, body, auth))
        path = request.url.path
        if request.method == "GET" and path == "/v1/tasks":
            tasks = [KEY] + [self.obj(self.user[n]) for n in sorted(self.user)]
            return httpx.Response(200, json={"tasks": tasks})
        if request.method == "GET" and path.startswith("/v1/tasks/"):
            name = path.rsplit("/", 1)[1]
            if name == "key":
                return httpx.Response(200, json=KEY)
            if name in self.user:
                return httpx.Response(200, json=self.obj(self.user[name]))
            return _problem(404, "task-not-found", f"no task {name!r}: GET /v1/tasks lists them")
        if request.method == "POST" and path == "/v1/tasks":
            if self.token is not None and auth != f"Bearer {self.token}":
                return _problem(401, "unauthorized", "creating a task needs the admin token")
            if not NAME.match(body["name"]):
                return _problem(422, "invalid-request", f"bad task name {body['name']!r}")
            spec = {
                "name": body["name"],
                "obs_dim": body["obs_dim"],
                "obs_names": body.get("obs_names"),
                "description": body.get("description"),
            }
            if body["name"] == "key":
                return _problem(409, "task-conflict", "'key' is a built-in task")
            if body["name"] in self.user:
                if self.user[body["name"]] != spec:
                    return _problem(409, "task-conflict", f"task {body['name']!r} has another spec")
                return httpx.Response(200, json={"task": self.obj(spec)})
            self.user[body["name"]] = spec
            return httpx.Response(201, json={"task": self.obj(spec)})
        return _problem(404, "not-found", "no such endpoint")


@pytest.fixture
def server(monkeypatch: pytest.MonkeyPatch) -> TaskServer:
    fake = TaskServer()
    made: list[tuple[str | None, str | None]] = []

    def make_client(url: str | None, token: str | None) -> RewardClient:
        made.append((url, token))
        return RewardClient(
            url or "http://fake.test",
            token=token,
            transport=httpx.MockTransport(fake),
            retries=RetryPolicy(retries=0),
        )

    monkeypatch.setattr(tasks_cmd, "make_client", make_client)
    monkeypatch.delenv("SPECTATOR_URL", raising=False)
    monkeypatch.delenv("SPECTATOR_TOKEN", raising=False)
    fake.made = made  # type: ignore[attr-defined]
    return fake


def test_tasks_is_a_verb() -> None:
    result = runner.invoke(app, ["tasks", "--help"])
    assert result.exit_code == 0
    assert all(verb in result.output for verb in ("create", "list", "show"))


def test_create_then_create_again(server: TaskServer) -> None:
    args = ["tasks", "create", "pick", "--obs-dim", "3", "--obs-names", "a, b,c"]
    result = runner.invoke(app, [*args, "--description", "pick and place"])
    assert result.exit_code == 0, result.output
    assert result.output.strip() == "created task pick: observation 3: [a, b, c]"
    assert server.user["pick"] == {
        "name": "pick",
        "obs_dim": 3,
        "obs_names": ["a", "b", "c"],
        "description": "pick and place",
    }
    again = runner.invoke(app, [*args, "--description", "pick and place"])
    assert again.exit_code == 0, again.output
    assert "exists with this spec" in again.output


def test_a_conflict_is_a_one_line_error_with_status_2(server: TaskServer) -> None:
    runner.invoke(app, ["tasks", "create", "pick", "--obs-dim", "3"])
    result = runner.invoke(app, ["tasks", "create", "pick", "--obs-dim", "4"])
    assert result.exit_code == 2
    lines = result.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: 409")
    assert "another spec" in lines[0]
    builtin = runner.invoke(app, ["tasks", "create", "key", "--obs-dim", "2"])
    assert builtin.exit_code == 2 and "built-in" in builtin.output


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--obs-dim", "3", "--obs-names", "a,b"], "2 names for --obs-dim 3"),
        (["--obs-dim", "2", "--obs-names", "a,a"], "unique non-empty"),
        (["--obs-dim", "2", "--obs-names", "a,"], "unique non-empty"),
        (["--obs-dim", "0"], "greater than or equal to 1"),
        ([], "--obs-dim"),
    ],
)
def test_usage_errors_exit_2_before_any_request(
    args: list[str], message: str, server: TaskServer
) -> None:
    result = runner.invoke(app, ["tasks", "create", "pick", *args])
    assert result.exit_code == 2
    assert message in result.output
    assert not server.seen


def test_a_bad_name_and_a_missing_token_exit_2(server: TaskServer) -> None:
    bad = runner.invoke(app, ["tasks", "create", "Pick", "--obs-dim", "2"])
    assert bad.exit_code == 2 and "bad task name" in bad.output
    server.token = "admin"
    refused = runner.invoke(app, ["tasks", "create", "pick", "--obs-dim", "2"])
    assert refused.exit_code == 2 and "401" in refused.output
    allowed = runner.invoke(app, ["tasks", "create", "pick", "--obs-dim", "2", "--token", "admin"])
    assert allowed.exit_code == 0, allowed.output
    assert server.seen[-1][3] == "Bearer admin"


def test_url_and_token_come_from_the_environment(
    server: TaskServer, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("SPECTATOR_URL", "http://elsewhere:9000")
    monkeypatch.setenv("SPECTATOR_TOKEN", "from-env")
    assert runner.invoke(app, ["tasks", "list"]).exit_code == 0
    assert runner.invoke(app, ["tasks", "list", "--url", "http://flag:1"]).exit_code == 0
    assert server.made == [  # type: ignore[attr-defined]
        ("http://elsewhere:9000", "from-env"),
        ("http://flag:1", "from-env"),
    ]


def test_list(server: TaskServer) -> None:
    runner.invoke(app, ["tasks", "create", "pick", "--obs-dim", "1", "--obs-names", "grip"])
    result = runner.invoke(app, ["tasks", "list"])
    assert result.exit_code == 0, result.output
    lines = result.output.strip().splitlines()
    assert lines[0].split() == ["name", "kind", "observation", "episodes", "labels"]
    assert lines[1].split()[:2] == ["key", "built-in"] and "2: [x, y]" in lines[1]
    assert "return 3" in lines[1]
    assert lines[2].split()[:2] == ["pick", "user"] and "1: [grip]" in lines[2]
    as_json = runner.invoke(app, ["tasks", "list", "--json"])
    assert [t["name"] for t in json.loads(as_json.output)] == ["key", "pick"]


def test_show(server: TaskServer) -> None:
    result = runner.invoke(app, ["tasks", "show", "key"])
    assert result.exit_code == 0, result.output
    rows = dict(line.split(None, 1) for line in result.output.strip().splitlines())
    assert rows == {
        "name": "key",
        "kind": "built-in",
        "observation": "2: [x, y]",
        "description": "Key and treasure",
        "episodes": "4",
        "labels": "return 3",
        "models": "key-csc, key-ins",
    }
    assert json.loads(runner.invoke(app, ["tasks", "show", "key", "--json"]).output) == KEY
    runner.invoke(app, ["tasks", "create", "bare", "--obs-dim", "2"])
    bare = runner.invoke(app, ["tasks", "show", "bare"])
    assert "observation  2\n" in bare.output and "models       -" in bare.output


def test_show_gives_the_ratings_per_level(
    server: TaskServer, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setitem(KEY, "labels", {"return": 3, "preference": 5, "rating": 3})
    monkeypatch.setitem(KEY, "ratings", {"bad": 1, "neutral": 0, "good": 2})
    result = runner.invoke(app, ["tasks", "show", "key"])
    assert result.exit_code == 0, result.output
    rows = dict(line.split(None, 1) for line in result.output.strip().splitlines())
    assert rows["labels"] == "preference 5, rating 3, return 3"
    assert rows["ratings"] == "bad 1, neutral 0, good 2"
    assert list(rows)[-2:] == ["ratings", "models"]


def test_an_unknown_task_exits_2(server: TaskServer) -> None:
    result = runner.invoke(app, ["tasks", "show", "nosuch"])
    assert result.exit_code == 2
    assert result.output.strip().splitlines() == [
        "error: 404 Task not found: no task 'nosuch': GET /v1/tasks lists them"
    ]


def test_an_unreachable_server_exits_1(monkeypatch: pytest.MonkeyPatch) -> None:
    def refuse(request: httpx.Request) -> httpx.Response:
        raise httpx.ConnectError("[Errno 111] Connection refused")

    monkeypatch.setattr(
        tasks_cmd,
        "make_client",
        lambda url, token: RewardClient(
            "http://127.0.0.1:9", transport=httpx.MockTransport(refuse), retries=0
        ),
    )
    for args in (["list"], ["show", "key"], ["create", "pick", "--obs-dim", "2"]):
        result = runner.invoke(app, ["tasks", *args])
        assert result.exit_code == 1, result.output
        lines = result.output.strip().splitlines()
        assert len(lines) == 1 and "cannot reach http://127.0.0.1:9" in lines[0]


def test_a_server_error_exits_1(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(
        tasks_cmd,
        "make_client",
        lambda url, token: RewardClient(
            "http://t",
            transport=httpx.MockTransport(lambda r: _problem(500, "internal-error", "boom")),
            retries=0,
        ),
    )
    result = runner.invoke(app, ["tasks", "list"])
    assert result.exit_code == 1 and "failed" in result.output


def test_the_default_client_talks_to_the_url(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("SPECTATOR_URL", raising=False)
    client = tasks_cmd.make_client(None, "tok")
    assert client.base_url == "http://127.0.0.1:8000"
    client.close()
    client = tasks_cmd.make_client("http://h:1/", None)
    assert client.base_url == "http://h:1"
    client.close()

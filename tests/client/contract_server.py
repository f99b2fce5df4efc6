"""An ``httpx.MockTransport`` handler that answers as the service contract for tasks, stored
episodes and labels says (/tmp/brief/contract.md, docs/guide/service.md): the client's
side of the contract is tested against it, without the real app.

It also serves one tiny model (``key-csc``: D = 2, H = 1; reward = the observation's sum,
h = the step index after it) with sessions, so that ``RemoteReward(record=True)`` can be
tested end to end: a recorded session becomes a stored episode when it is deleted.
"""

from __future__ import annotations

import json
import math
import re
import uuid
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import httpx
import numpy as np

__all__ = ["ContractServer"]

NAME = re.compile(r"^[a-z][a-z0-9_]{0,63}$")
BUILTIN = {"key": ["x", "y"], "dial": ["angle"]}
MODELS = {"key-csc": "key"}
PREFIX = "urn:spectator:problem:"
CREATED_AT = "2025-01-01T00:00:00Z"


class ProblemError(Exception):
    def __init__(self, status: int, slug: str, detail: str) -> None:
        super().__init__(detail)
        self.status = status
        self.slug = slug
        self.detail = detail

    def body(self) -> dict[str, Any]:
        return {
            "type": PREFIX + self.slug,
            "title": self.slug.replace("-", " ").capitalize(),
            "status": self.status,
            "detail": self.detail,
        }


@dataclass
class Call:
    method: str
    path: str
    body: Any


@dataclass
class ContractServer:
    """The contract's server, in memory.

    Args:
        body_limit: answer 413 ``body-too-large`` to bodies over this many bytes.
        max_steps: the most steps a stored episode may have (422 ``label-too-long``).
        write_token: writes need ``Authorization: Bearer <write_token>`` (401 otherwise).
        before: called with each request before it is answered; may raise (an
            ``httpx.TransportError`` loses the request) or return a response.
        after: called with each request and its response; may raise to lose the answer.
    """

    body_limit: int | None = None
    max_steps: int = 10_000
    write_token: str | None = None
    before: Callable[[Call], httpx.Response | None] | None = None
    after: Callable[[Call, httpx.Response], None] | None = None
    tasks: dict[str, dict[str, Any]] = field(default_factory=dict)
    episodes: dict[str, dict[str, Any]] = field(default_factory=dict)
    returns: dict[str, dict[str, Any]] = field(default_factory=dict)
    sessions: dict[str, dict[str, Any]] = field(default_factory=dict)
    calls: list[Call] = field(default_factory=list)

    # -- transport ---------------------------------------------------------------------------
    def __call__(self, request: httpx.Request) -> httpx.Response:
        body = json.loads(request.content) if request.content else None
        call = Call(request.method, request.url.path, body)
        self.calls.append(call)
        if self.before is not None:
            early = self.before(call)
            if early is not None:
                return early
        try:
            if self.body_limit is not None and len(request.content) > self.body_limit:
                raise ProblemError(413, "body-too-large", f"body over {self.body_limit} bytes")
            token = request.headers.get("authorization")
            needs_token = self.write_token is not None and request.method != "GET"
            if needs_token and token != f"Bearer {self.write_token}":
                raise ProblemError(401, "unauthorized", "writes need the bearer token")
            status, answer = self.route(request.method, request.url.path, body)
            response = httpx.Response(status, json=answer)
        except ProblemError as exc:
            response = httpx.Response(
                exc.status,
                content=json.dumps(exc.body()),
                headers={"content-type": "application/problem+json"},
            )
        if self.after is not None:
            self.after(call, response)
        return response

    def transport(self) -> httpx.MockTransport:
        return httpx.MockTransport(self)

    def count(self, method: str, path: str) -> int:
        return sum(1 for c in self.calls if c.method == method and c.path == path)

    def route(self, method: str, path: str, body: Any) -> tuple[int, Any]:
        parts = path.strip("/").split("/")
        if method == "GET" and path == "/v1/tasks":
            return 200, {"tasks": [self.task_object(n) for n in self.task_names()]}
        if method == "GET" and parts[:2] == ["v1", "tasks"] and len(parts) == 3:
            return 200, self.task_object(parts[2])
        if method == "POST" and path == "/v1/tasks":
            return self.create_task(body)
        if method == "POST" and path == "/v1/episodes":
            return self.batch_or_one(body, "episodes", self.store_episode)
        if method == "POST" and path == "/v1/labels":
            return self.batch_or_one(body, "labels", self.store_label)
        if method == "GET" and parts[:2] == ["v1", "models"] and len(parts) == 3:
            return 200, self.model(parts[2])
        if method == "POST" and path == "/v1/sessions":
            return self.create_session(body)
        if parts[:2] == ["v1", "sessions"] and len(parts) == 4 and parts[3] == "steps":
            return self.steps(parts[2], body)
        if method == "DELETE" and parts[:2] == ["v1", "sessions"] and len(parts) == 3:
            return self.close_session(parts[2])
        raise ProblemError(404, "not-found", f"no endpoint {method} {path}")

    # -- tasks -------------------------------------------------------------------------------
    def task_names(self) -> list[str]:
        return [*BUILTIN, *sorted(self.tasks)]

    def spec(self, name: str) -> dict[str, Any]:
        if name in BUILTIN:
            names = BUILTIN[name]
            return {"name": name, "obs_dim": len(names), "obs_names": names, "description": None}
        if name in self.tasks:
            return self.tasks[name]
        raise ProblemError(404, "task-not-found", f"no task {name!r}: GET /v1/tasks lists them")

    def task_object(self, name: str) -> dict[str, Any]:
        spec = self.spec(name)
        episodes = [e for e in self.episodes.values() if e["task"] == name]
        labelled = sum(1 for e in episodes if e["episode_id"] in self.returns)
        return spec | {
            "builtin": name in BUILTIN,
            "episodes": len(episodes),
            "labels": {"return": labelled},
            "models": [m for m, t in MODELS.items() if t == name],
        }

    def create_task(self, body: dict[str, Any]) -> tuple[int, Any]:
        name = body.get("name")
        obs_dim = body.get("obs_dim")
        if not isinstance(name, str) or not NAME.match(name):
            raise ProblemError(422, "invalid-request", f"bad task name {name!r}")
        if not isinstance(obs_dim, int) or not 1 <= obs_dim <= 4096:
            raise ProblemError(422, "invalid-request", "obs_dim must be 1..4096")
        names = body.get("obs_names")
        if names is not None and (len(names) != obs_dim or len(set(names)) != obs_dim):
            raise ProblemError(422, "invalid-request", "obs_names: obs_dim unique names")
        spec = {
            "name": name,
            "obs_dim": obs_dim,
            "obs_names": names,
            "description": body.get("description"),
        }
        if name in BUILTIN:
            raise ProblemError(409, "task-conflict", f"{name!r} is a built-in task")
        if name in self.tasks:
            if self.tasks[name] != spec:
                raise ProblemError(409, "task-conflict", f"task {name!r} exists with another spec")
            return 200, {"task": self.task_object(name)}
        self.tasks[name] = spec
        return 201, {"task": self.task_object(name)}

    # -- episodes and labels -----------------------------------------------------------------
    def batch_or_one(
        self,
        body: dict[str, Any],
        key: str,
        store: Callable[[dict[str, Any]], tuple[int, dict[str, Any]]],
    ) -> tuple[int, Any]:
        if key not in body:
            return store(body)
        items = body[key]
        if not 1 <= len(items) <= 1000:
            raise ProblemError(422, "too-many-items", f"{key}: 1 to 1000 items")
        answers = []
        for item in items:
            try:
                answers.append(store(item)[1])
            except ProblemError as exc:
                answers.append(exc.body())
        return 200, {"items": answers, "errors": sum(1 for a in answers if "type" in a)}

    def check_observations(self, task: str, observations: Any) -> np.ndarray:
        obs_dim = self.spec(task)["obs_dim"]
        x = np.asarray(observations, dtype=np.float32)
        if x.ndim != 2 or x.shape[0] == 0 or x.shape[1] != obs_dim:
            raise ProblemError(
                422, "invalid-observations", f"expected (T, {obs_dim}), got {list(x.shape)}"
            )
        if x.shape[0] > self.max_steps:
            raise ProblemError(
                422, "label-too-long", f"{x.shape[0]} steps, at most {self.max_steps}"
            )
        return x

    def put_episode(
        self, task: str, x: np.ndarray, episode_id: str, source: str, slug: str
    ) -> tuple[bool, dict[str, Any]]:
        """(created, the stored episode); 409 ``slug`` for other content under the id."""
        held = self.episodes.get(episode_id)
        if held is not None:
            if held["task"] != task or not np.array_equal(held["x"], x):
                raise ProblemError(409, slug, f"episode {episode_id} is stored with other content")
            return False, held
        stored = {
            "episode_id": episode_id,
            "task": task,
            "x": x,
            "steps": int(x.shape[0]),
            "source": source,
            "session_id": None,
        }
        self.episodes[episode_id] = stored
        return True, stored

    def store_episode(self, item: dict[str, Any]) -> tuple[int, dict[str, Any]]:
        task = str(item.get("task"))
        x = self.check_observations(task, item.get("observations"))
        episode_id = str(item.get("episode_id") or uuid.uuid4().hex)
        created, stored = self.put_episode(
            task, x, episode_id, str(item.get("source") or "api"), "episode-conflict"
        )
        answer = {
            "episode_id": episode_id,
            "task": task,
            "steps": stored["steps"],
            "source": stored["source"],
            "created_at": CREATED_AT,
            "duplicate": not created,
        }
        return (201 if created else 200), answer

    def store_label(self, item: dict[str, Any]) -> tuple[int, dict[str, Any]]:
        ret = item.get("return")
        if not isinstance(ret, int | float) or not math.isfinite(ret):
            raise ProblemError(422, "return-not-finite", "return must be a finite number")
        source = str(item.get("source") or "api")
        if "model" in item or "task" in item:
            task = MODELS.get(str(item["model"])) if "model" in item else str(item["task"])
            if task is None:
                raise ProblemError(404, "model-not-found", f"no model {item['model']!r}")
            x = self.check_observations(task, item.get("observations"))
            episode_id = str(item.get("episode_id") or uuid.uuid4().hex)
            self.put_episode(task, x, episode_id, source, "label-conflict")
        else:
            episode_id = str(item.get("episode_id"))
            if episode_id not in self.episodes:
                raise ProblemError(404, "episode-not-found", f"no stored episode {episode_id}")
        episode = self.episodes[episode_id]
        held = self.returns.get(episode_id)
        if held is not None:
            if held["return"] != float(ret):
                raise ProblemError(409, "label-conflict", f"{episode_id} has another return")
            duplicate = True
        else:
            self.returns[episode_id] = {"return": float(ret), "source": source}
            duplicate = False
        answer = {
            "episode_id": episode_id,
            "task": episode["task"],
            "return": float(ret),
            "source": self.returns[episode_id]["source"],
            "steps": episode["steps"],
            "created_at": CREATED_AT,
            "duplicate": duplicate,
        }
        return (200 if duplicate else 201), answer

    # -- one model and its sessions ----------------------------------------------------------
    def model(self, name: str) -> dict[str, Any]:
        if name not in MODELS:
            raise ProblemError(404, "model-not-found", f"no model {name!r}")
        version = {"version": 1, "obs_dim": 2, "obs_names": ["x", "y"], "hidden_size": 1}
        return {"name": name, "task": MODELS[name], "versions": [version | {"h0": [0.0]}]}

    def create_session(self, body: dict[str, Any]) -> tuple[int, Any]:
        self.model(str(body["model"]))
        session_id = uuid.uuid4().hex
        self.sessions[session_id] = {
            "model": body["model"],
            "record": bool(body.get("record")),
            "x": [],
        }
        answer = {
            "session_id": session_id,
            "model": body["model"],
            "version": 1,
            "hidden": [0.0],
            "t": 0,
            "expires_at": CREATED_AT,
            "record": bool(body.get("record")),
        }
        return 201, answer

    def session(self, session_id: str) -> dict[str, Any]:
        if session_id not in self.sessions:
            raise ProblemError(404, "session-not-found", f"no session {session_id}")
        return self.sessions[session_id]

    def steps(self, session_id: str, body: dict[str, Any]) -> tuple[int, Any]:
        session = self.session(session_id)
        t = len(session["x"])
        if body["t"] != t:
            raise ProblemError(409, "step-out-of-order", f"expected t = {t}")
        x = np.asarray(body["observations"], dtype=np.float32).reshape(-1, 2)
        session["x"].extend(x)
        rewards = [float(row.sum()) for row in x]
        hidden = [[float(t + i + 1)] for i in range(len(x))]
        return 200, {"rewards": rewards, "hidden": hidden, "t": t + len(x)}

    def close_session(self, session_id: str) -> tuple[int, Any]:
        session = self.session(session_id)
        del self.sessions[session_id]
        steps = len(session["x"])
        if session["record"] and steps:
            task = MODELS[session["model"]]
            _, stored = self.put_episode(
                task, np.stack(session["x"]), session_id, "session", "episode-conflict"
            )
            stored["session_id"] = session_id
        return 200, {"session_id": session_id, "steps": steps, "predicted_return": 0.0}

    def lose_session(self, session_id: str) -> None:
        """As a restarted in-memory server would: forgets it, stores nothing."""
        del self.sessions[session_id]

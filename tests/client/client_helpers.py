"""What the client tests share: tiny perturbed checkpoints, a recording forwarder transport,
problem bodies, a fake clock and episode runners."""

from __future__ import annotations

import json
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import torch

from spectator.client import RetryPolicy
from spectator.models import ModelConfig, NormaliserSpec, build_model, save_checkpoint

#: Retries without waiting, so tests that lose answers on purpose stay fast.
FAST_RETRIES = RetryPolicy(retries=3, backoff_s=0.0, jitter=False)

#: ``make_app(clock=None, **settings) -> TestClient`` (the conftest fixture).
AppFactory = Callable[..., Any]

__all__ = [
    "FAST_RETRIES",
    "AppFactory",
    "FakeClock",
    "Forwarder",
    "problem",
    "run_episodes",
    "write_checkpoints",
]


def write_checkpoints(root: Path) -> Path:
    """key-csc, key-ins, key-emb and key-isnn (nav2d size, observe [x, y]), every parameter
    perturbed (h0 and c0 too), so that rewards and hidden states vary from step to step."""
    for i, arch in enumerate(("csc", "ins", "emb", "isnn")):
        gen = np.random.default_rng(100 + i)
        config = ModelConfig.from_preset(
            arch,  # type: ignore[arg-type]
            "nav2d",
            obs_names=("x", "y"),
            normaliser=NormaliserSpec(
                "zscore",
                tuple(gen.uniform(0.3, 0.7, 2).tolist()),
                tuple(gen.uniform(0.2, 0.4, 2).tolist()),
            ),
        )
        torch.manual_seed(100 + i)
        model = build_model(config)
        with torch.no_grad():
            for p in model.parameters():
                p.add_(torch.randn_like(p) * 0.3)
        save_checkpoint(model.eval(), root / f"key-{arch}" / "v1.safetensors", task="key")
    return root


def nav2d_member(seed: int) -> Any:
    """A nav2d-size CSC model with its own z-score normaliser and weights moved off their
    initialisation (so that an ensemble of them disagrees), in eval mode."""
    gen = np.random.default_rng(seed)
    config = ModelConfig.from_preset(
        "csc",
        "nav2d",
        obs_names=("x", "y"),
        normaliser=NormaliserSpec(
            "zscore",
            tuple(gen.uniform(0.3, 0.7, 2).tolist()),
            tuple(gen.uniform(0.2, 0.4, 2).tolist()),
        ),
    )
    torch.manual_seed(seed)
    model = build_model(config)
    with torch.no_grad():
        for p in model.parameters():
            p.add_(torch.randn_like(p) * 0.3)
    return model.eval()


def problem(status: int, slug: str, detail: str = "what to do", **extra: Any) -> httpx.Response:
    """A problem+json response like the service's."""
    body = {
        "type": f"urn:spectator:problem:{slug}",
        "title": slug.replace("-", " ").capitalize(),
        "status": status,
        "detail": detail,
        **extra,
    }
    return httpx.Response(
        status, content=json.dumps(body), headers={"content-type": "application/problem+json"}
    )


@dataclass
class Seen:
    method: str
    path: str
    body: Any


@dataclass
class Forwarder:
    """An ``httpx.MockTransport`` handler that passes requests to a real app (a Starlette
    ``TestClient``), records them, and can fail on purpose.

    ``before(request)`` may return a response (or raise) instead of forwarding; ``after``
    sees each forwarded request and the app's response and may raise to lose the answer.
    """

    app: httpx.Client
    before: Callable[[Seen], httpx.Response | None] | None = None
    after: Callable[[Seen, httpx.Response], None] | None = None
    seen: list[Seen] = field(default_factory=list)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def __call__(self, request: httpx.Request) -> httpx.Response:
        body = json.loads(request.content) if request.content else None
        seen = Seen(request.method, request.url.path, body)
        with self.lock:
            self.seen.append(seen)
        if self.before is not None:
            early = self.before(seen)
            if early is not None:
                return early
        query = request.url.query.decode()
        response = self.app.request(
            request.method,
            request.url.path + (f"?{query}" if query else ""),  # GET /v1/queries' parameters
            content=request.content,
            headers={k: v for k, v in request.headers.items() if k.lower() != "host"},
        )
        if self.after is not None:
            self.after(seen, response)
        return httpx.Response(
            response.status_code, content=response.content, headers=response.headers
        )

    def paths(self, method: str | None = None) -> list[str]:
        with self.lock:
            return [s.path for s in self.seen if method is None or s.method == method]

    def count(self, method: str, path_suffix: str) -> int:
        with self.lock:
            return sum(1 for s in self.seen if s.method == method and s.path.endswith(path_suffix))


class FakeClock:
    """A clock the test moves by hand (the app's session expiry reads it)."""

    def __init__(self) -> None:
        self.now = 1_700_000_000.0

    def __call__(self) -> float:
        return self.now

    def advance(self, seconds: float) -> None:
        self.now += seconds


def run_episodes(
    env: Any, seeds: Sequence[int], actions: np.ndarray
) -> tuple[list[np.ndarray], list[np.ndarray], list[list[Any]]]:
    """Runs one episode per seed with a fixed action sequence (T,); per episode the
    observations (T + 1, D + H), rewards (T,) and infos."""
    all_obs, all_rewards, all_infos = [], [], []
    for seed in seeds:
        obs, info = env.reset(seed=seed)
        observations, rewards, infos = [obs], [], [info]
        for action in actions:
            obs, reward, terminated, truncated, info = env.step(int(action))
            observations.append(obs)
            rewards.append(reward)
            infos.append(info)
            if terminated or truncated:
                break
        all_obs.append(np.stack(observations))
        all_rewards.append(np.asarray(rewards, dtype=np.float64))
        all_infos.append(infos)
    return all_obs, all_rewards, all_infos


class LiveServer:
    """An ASGI app under a real uvicorn on 127.0.0.1 and a free port, in a thread of the test
    process (real sockets: the client's default transport and its overlap are exercised)."""

    def __init__(self, app: Any) -> None:
        import socket

        import uvicorn

        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            self.port = int(s.getsockname()[1])
        self.url = f"http://127.0.0.1:{self.port}"
        config = uvicorn.Config(app, host="127.0.0.1", port=self.port, log_level="warning")
        self.server = uvicorn.Server(config)
        self.thread = threading.Thread(target=self.server.run, daemon=True)

    def __enter__(self) -> LiveServer:
        import time

        self.thread.start()
        deadline = time.monotonic() + 30
        while True:
            try:
                if httpx.get(self.url + "/readyz", timeout=1).status_code == 200:
                    return self
            except httpx.TransportError:
                pass
            assert time.monotonic() < deadline, "the live server did not start"
            time.sleep(0.02)

    def __exit__(self, *exc: object) -> None:
        self.server.should_exit = True
        self.thread.join(10)


class StepGate:
    """ASGI middleware that runs ``before(t)`` (in a thread) before each session steps call
    reaches the app; ``before`` returns False to answer 500 instead."""

    def __init__(self, app: Any, before: Callable[[int], bool]) -> None:
        self.app = app
        self.before = before

    async def __call__(self, scope: dict[str, Any], receive: Any, send: Any) -> None:
        import asyncio

        path = scope.get("path", "")
        if scope["type"] != "http" or not path.endswith("/steps") or path == "/v1/steps":
            await self.app(scope, receive, send)
            return
        chunks, more = [], True
        while more:
            message = await receive()
            chunks.append(message.get("body", b""))
            more = message.get("more_body", False)
        body = b"".join(chunks)
        if not await asyncio.to_thread(self.before, int(json.loads(body)["t"])):
            await send(
                {
                    "type": "http.response.start",
                    "status": 500,
                    "headers": [(b"content-type", b"application/json")],
                }
            )
            await send({"type": "http.response.body", "body": b'{"detail": "gate closed"}'})
            return
        replayed = False

        async def replay() -> dict[str, Any]:
            nonlocal replayed
            if not replayed:
                replayed = True
                return {"type": "http.request", "body": body, "more_body": False}
            return dict(await receive())

        await self.app(scope, replay, send)

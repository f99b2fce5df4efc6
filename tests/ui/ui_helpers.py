"""What the page's tests share: test models and episodes, a ``spectator serve`` process, and
finding the browser.

The browser is Debian's ``chromium`` (``apt-get install chromium chromium-driver``), driven
by Playwright's Python package through its bundled driver: nothing is downloaded.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import torch

from spectator.models import load_checkpoint, save_checkpoint
from spectator.tasks import KeyOracle, nav_transition, sample_spawn

__all__ = [
    "AUTH",
    "ROOT",
    "SHIPPED",
    "TOKEN",
    "PageErrors",
    "UIServer",
    "chromium_or_skip",
    "key_episodes",
    "make_models",
    "seed_episodes",
    "write_loop",
]

ROOT = Path(__file__).resolve().parents[2]
SHIPPED = ROOT / "models" / "checkpoints"
CHROMIUM = os.environ.get("SPECTATOR_CHROMIUM", "/usr/bin/chromium")
#: The API token of the test server that has one.
TOKEN = "ui-test-token-0123456789abcdef"
AUTH = {"Authorization": f"Bearer {TOKEN}"}


def chromium_or_skip() -> str:
    """The chromium binary; skips the test without it (fails under
    ``SPECTATOR_REQUIRE_SERVICES=1``, as CI sets)."""
    import pytest

    missing = []
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        missing.append("the playwright package (pip install -e '.[dev]')")
    if not (Path(CHROMIUM).is_file() and os.access(CHROMIUM, os.X_OK)):
        missing.append(f"chromium at {CHROMIUM} (apt-get install chromium chromium-driver)")
    if missing:
        message = f"browser tests need {' and '.join(missing)}"
        if os.environ.get("SPECTATOR_REQUIRE_SERVICES") == "1":
            pytest.fail(message + " (SPECTATOR_REQUIRE_SERVICES=1 makes this a failure)")
        pytest.skip(message)
    return CHROMIUM


def make_models(root: Path) -> Path:
    """The shipped key-csc and key-ens-csc, and a second key-csc version (its weights
    perturbed), under ``root``: two versions to compare, an ensemble to query and probe."""
    for name in ("key-csc", "key-ens-csc"):
        shutil.copytree(SHIPPED / name, root / name)
    ckpt = load_checkpoint(next((SHIPPED / "key-csc").glob("v*.safetensors")))
    model = ckpt.model
    gen = torch.Generator().manual_seed(3)
    with torch.no_grad():
        for p in model.parameters():
            p.add_(torch.randn(p.shape, generator=gen) * 0.05)
    version = ckpt.version + 1
    path = root / "key-csc" / f"v{version}.safetensors"
    save_checkpoint(model.eval(), path, task="key", version=version)
    return root


def key_episodes(n: int, seed: int = 0) -> list[tuple[np.ndarray, float]]:
    """``n`` Key episodes of 100 steps, random walks from the spawn boxes (one in three
    heading for the key first), with their oracle returns."""
    rng = np.random.default_rng(seed)
    oracle = KeyOracle()
    out = []
    for i in range(n):
        pos = sample_spawn(rng, 1)[0]
        rows = []
        for t in range(100):
            rows.append(pos)
            if i % 3 == 0 and t < 40:
                action = 3 if pos[1] > 0.2 else (2 if pos[0] < 0.5 else 1)
            elif i % 3 == 0:
                action = 4 if pos[1] < 0.8 else 0
            else:
                action = int(rng.integers(0, 5))
            pos = nav_transition(pos, action, rng.normal(0, 0.02, 2))
        states = np.array(rows, np.float32)
        out.append((states, float(oracle.run(states).returns)))
    return out


def seed_episodes(
    url: str, episodes: list[tuple[np.ndarray, float]], headers: dict[str, str]
) -> list[str]:
    """Stores the episodes as key-0000 … (unlabelled); their ids."""
    items = [
        {"task": "key", "episode_id": f"key-{i:04d}", "observations": s.tolist(), "source": "walk"}
        for i, (s, _) in enumerate(episodes)
    ]
    answer = httpx.post(f"{url}/v1/episodes", json={"episodes": items}, headers=headers, timeout=30)
    answer.raise_for_status()
    assert answer.json()["errors"] == 0, answer.text
    return [item["episode_id"] for item in items]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class UIServer:
    """A ``spectator serve [ARGS]`` process on 127.0.0.1 and a free port, in its own process
    group (stopped by its PID, which leads the group)."""

    def __init__(
        self, models: Path, labels: str, log: Path, *, args: tuple[str, ...] = (), **env: str
    ) -> None:
        self.port = _free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.labels = labels
        self.log = log
        full = {k: v for k, v in os.environ.items() if not k.startswith("SPECTATOR_")}
        full.update(
            {
                "SPECTATOR_MODELS_DIR": str(models),
                "SPECTATOR_LABEL_STORE": labels,
                "SPECTATOR_POLL_INTERVAL_S": "0",
            }
        )
        full.update({f"SPECTATOR_{k.upper()}": v for k, v in env.items()})
        cmd = [sys.executable, "-m", "spectator.cli", "serve", "--port", str(self.port), *args]
        with log.open("ab") as out:
            self.proc = subprocess.Popen(
                cmd,
                cwd=ROOT,
                env=full,
                stdout=out,
                stderr=subprocess.STDOUT,
                start_new_session=True,
            )

    def wait_ready(self, timeout: float = 60.0) -> UIServer:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise AssertionError(f"server exited with {self.proc.returncode}:\n{self.output()}")
            try:
                if httpx.get(f"{self.url}/readyz", timeout=1).status_code == 200:
                    return self
            except httpx.TransportError:
                pass
            time.sleep(0.1)
        raise AssertionError(f"server not ready after {timeout} s:\n{self.output()}")

    def output(self) -> str:
        return self.log.read_text(errors="replace")[-4000:]

    def stop(self) -> None:
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGTERM)
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait(5)


class PageErrors(list[str]):
    """Every page script error and console error of one page, but those a test expects
    (``expect``: a refused request is logged by the browser as a console error)."""

    def __init__(self) -> None:
        super().__init__()
        self.expected: list[str] = []

    def expect(self, text: str) -> None:
        self.expected.append(text)

    def watch(self, page: Any) -> None:
        page.on("pageerror", lambda exc: self.append(f"page error: {exc}"))
        page.on("console", self._console)

    def _console(self, msg: Any) -> None:
        if msg.type == "error" and not any(text in msg.text for text in self.expected):
            self.append(f"console {msg.type}: {msg.text}")


def _gate(current: float | None, candidate: float, passed: bool) -> dict[str, Any]:
    return {
        "bags": 4,
        "candidate": candidate,
        "current": current,
        "current_version": None if current is None else 1,
        "metric": "label_test_return_mse",
        "passed": passed,
        "split": "bags of the labels' test split (sha256(episode_id) 80/10/10)",
        "threshold": current,
        "tolerance": 0.0,
    }


def write_loop(folder: Path, *, episodes: bool = True, torn: bool = True) -> dict[str, int]:
    """A loop's folder as ``spectator loop`` leaves it part way (docs/guide/loop.md, "The
    status file"): Key, return labels, 5 labelling rounds, v1 published at step 1,000 and v2
    at 2,000, a third retrain refused at 2,500, 25 episodes of 100 steps (``episodes``), and
    (``torn``) a last status line half written. What it wrote, counted."""
    folder.mkdir(parents=True, exist_ok=True)
    config = {
        "task": "key", "kind": "return", "labeller": "oracle", "arch": "csc", "algo": "dqn",
        "budget": 60, "env_steps": 3000, "loop_id": "key-test", "label_every": 500,
    }  # fmt: skip
    t0 = 1797482000.0
    events: list[dict[str, Any]] = [
        {"event": "start", "env_steps": 0, "time": t0, "config": config}
    ]
    versions = 0
    for k, steps in enumerate((501, 1001, 1501, 2001, 2501)):
        labels = 5 * (k + 1)
        events.append(
            {"event": "labels", "env_steps": steps, "time": t0 + steps / 100, "labels": labels,
             "budget": 60, "asked": 5, "answered": 5, "declined": 0, "sent": 5,
             "unavailable": None, "version": versions or None, "episodes": steps // 100,
             "mean_env_return": 0.1 * k}
        )  # fmt: skip
        if steps in (1001, 2001, 2501):
            passed = steps != 2501
            gate = _gate(None if steps == 1001 else 0.5, 0.6 if steps == 1001 else 0.4, passed)
            if steps == 2501:
                gate["candidate"] = 0.7
            events.append(
                {"event": "retrain", "env_steps": steps, "time": t0 + steps / 100 + 5,
                 "labels": labels, "status": "published" if passed else "refused",
                 "version": versions + 1 if passed else None, "gate": gate, "message": None,
                 "seconds": 4.5}
            )  # fmt: skip
            if passed:
                versions += 1
                events.append(
                    {"event": "version", "env_steps": steps, "time": t0 + steps / 100 + 6,
                     "version": versions, "labels": labels, "at_env_steps": steps,
                     "gate": gate, "seconds": 4.5}
                )  # fmt: skip
                events.append(
                    {"event": "relabel", "env_steps": steps, "time": t0 + steps / 100 + 7,
                     "version": versions, "episodes": steps // 100, "transitions": steps - 1,
                     "requests": 1, "seconds": 0.05, "reward_change": 0.01,
                     "hidden_change": 0.1}
                )  # fmt: skip
    lines = [json.dumps(e, sort_keys=True) + "\n" for e in events]
    text = "".join(lines) + ('{"event": "labels", "env_steps": 30' if torn else "")
    (folder / "status.jsonl").write_text(text)
    n_episodes = 0
    if episodes:
        rows = []
        for i in range(25):
            steps = 100 * (i + 1)
            version = 0 if steps <= 1001 else 1 if steps <= 2001 else 2
            rows.append(
                {"episode_id": f"loop-key-test-s1-{i:06d}", "version": version or None,
                 "steps": 100, "served_return": round(0.02 * i, 6),
                 "env_return": float(i % 3 == 0), "env_steps": steps, "stored": True}
            )  # fmt: skip
        (folder / "episodes.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
        n_episodes = len(rows)
    state = {"format": 1, "loop_id": "key-test", "config": config, "env_steps": 2500}
    (folder / "state.json").write_text(json.dumps(state))
    return {"rounds": 5, "versions": versions, "retrains": 3, "episodes": n_episodes}

"""Labels survive a SIGKILL: 1,000 labels from concurrent clients that retry on failure, the
server killed (SIGKILL) and restarted mid-way. Afterwards every acknowledged label is stored
exactly once, with the content its client sent, and every unacknowledged one (a tenth are
sent once, without retries) is either stored whole or absent: never half-written.

Runs against an SQLite file (the default store: WAL, ``synchronous=FULL``) and the real
PostgreSQL (skipped when absent, unless SPECTATOR_REQUIRE_SERVICES=1).
"""

from __future__ import annotations

import queue
import sqlite3
import threading
import time
import uuid
from dataclasses import dataclass, field

import httpx
import numpy as np
import pytest
from e2e_helpers import Server, StartServer

from spectator.training.label_export import read_labels

pytestmark = pytest.mark.slow

LABELS = 1000
CLIENTS = 8
KILL_AFTER = 400
DEADLINE_S = 150.0


@dataclass(frozen=True)
class Label:
    episode_id: str
    observations: np.ndarray
    ret: float
    retry: bool

    def body(self) -> dict:
        return {
            "model": "key-csc",
            "observations": self.observations.tolist(),
            "return": self.ret,
            "episode_id": self.episode_id,
            "source": "fault-test",
        }


@dataclass
class Outcome:
    acked: set[str] = field(default_factory=set)
    unacked: set[str] = field(default_factory=set)
    failures: int = 0
    errors: list[str] = field(default_factory=list)
    lock: threading.Lock = field(default_factory=threading.Lock)


def _labels(rng: np.random.Generator) -> list[Label]:
    return [
        Label(
            episode_id=f"fault-{i:04d}-{uuid.uuid4().hex[:8]}",
            observations=rng.uniform(size=(int(rng.integers(5, 41)), 2)).astype(np.float32),
            ret=float(rng.normal(0, 10)),
            retry=i % 10 != 0,
        )
        for i in range(LABELS)
    ]


def _client(work: queue.Queue[Label], url: list[str], out: Outcome, deadline: float) -> None:
    with httpx.Client(timeout=5.0) as http:
        while True:
            try:
                label = work.get_nowait()
            except queue.Empty:
                return
            while time.monotonic() < deadline:
                try:
                    answer = http.post(f"{url[0]}/v1/labels", json=label.body())
                except httpx.TransportError:
                    answer = None
                if answer is not None and answer.status_code in (200, 201):
                    with out.lock:
                        out.acked.add(label.episode_id)
                    break
                if answer is not None and answer.status_code < 500:
                    with out.lock:
                        out.errors.append(f"{label.episode_id}: {answer.status_code} {answer.text}")
                    break
                with out.lock:
                    out.failures += 1
                if not label.retry:
                    with out.lock:
                        out.unacked.add(label.episode_id)
                    break
                time.sleep(0.05)


def test_acknowledged_labels_survive_sigkill_exactly_once(
    label_url: str, start_server: StartServer, rng: np.random.Generator
) -> None:
    server: Server = start_server(label_store=label_url)
    labels = _labels(rng)
    work: queue.Queue[Label] = queue.Queue()
    for label in labels:
        work.put(label)
    url = [server.url]
    out = Outcome()
    deadline = time.monotonic() + DEADLINE_S
    threads = [
        threading.Thread(target=_client, args=(work, url, out, deadline), daemon=True)
        for _ in range(CLIENTS)
    ]
    for t in threads:
        t.start()
    while len(out.acked) < KILL_AFTER and time.monotonic() < deadline:
        time.sleep(0.005)
    acked_at_kill = len(out.acked)
    server.kill()  # SIGKILL, with requests in flight
    replacement = start_server(label_store=label_url)
    url[0] = replacement.url
    for t in threads:
        t.join(max(0.0, deadline - time.monotonic()))
    assert not any(t.is_alive() for t in threads), "clients did not finish in time"
    assert not out.errors, out.errors[:5]
    assert KILL_AFTER <= acked_at_kill < LABELS, "the kill did not land mid-way"
    assert out.failures > 0, "no request failed: the kill was not felt"
    sent = {label.episode_id: label for label in labels}
    retried = {e for e, label in sent.items() if label.retry}
    assert retried <= out.acked, "a retrying client gave up"
    assert out.acked | out.unacked == set(sent)

    # read_labels verifies every row's content digest against its stored bytes.
    stored = read_labels(label_url, "key-csc", sources=["fault-test"])
    assert len(stored.episode_ids) == len(set(stored.episode_ids)), "a label stored twice"
    assert out.acked <= set(stored.episode_ids), "an acknowledged label is missing"
    assert set(stored.episode_ids) <= set(sent)
    for episode_id, x, ret in zip(
        stored.episode_ids, stored.observations, stored.returns, strict=True
    ):
        np.testing.assert_array_equal(x, sent[episode_id].observations)
        assert ret == sent[episode_id].ret
    if label_url.startswith("sqlite:///"):
        with sqlite3.connect(label_url.removeprefix("sqlite:///")) as conn:
            assert conn.execute("PRAGMA integrity_check").fetchone()[0] == "ok"

    # The restarted server counts what is stored.
    stats = httpx.get(f"{replacement.url}/v1/labels/stats", params={"model": "key-csc"}).json()
    assert stats["models"]["key-csc"]["sources"]["fault-test"] == len(stored)

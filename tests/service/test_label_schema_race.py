"""Several processes meeting a fresh label database at once (``spectator serve --workers N``)
create its tables once, and none of their first writes fails (hardening round 2, defect 3:
``table spectator_labels already exists`` answered 503 on SQLite; PostgreSQL had the same
window between create_all's check and its CREATE). With the tables created under a lock, a
second race showed: new SQLite connections switching the fresh file to WAL at once got
``database is locked`` (SQLite does not wait its busy timeout for that switch).

The processes are spawned (a fresh interpreter each, as uvicorn's workers are), wait on one
barrier per round, then write at once to a database nobody has touched; each round is a new
database. The HTTP test does the same with two apps (two workers) in this process.
"""

from __future__ import annotations

import multiprocessing
import threading
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import psycopg
import pytest
from sqlalchemy import func, select

from spectator.labelstore import EPISODES, LABELS, RETURNS, TASKS

if TYPE_CHECKING:  # service_helpers imports torch: the spawned writers import this module
    from service_helpers import AppFactory

PROCESSES = 4
ROUNDS = {"sqlite": 16, "postgresql": 8}  # fresh databases in a row


def _writer(urls: list[str], index: int, barrier: Any, errors: Any) -> None:
    """One 'worker': per round, a fresh store, then at the barrier its first writes."""
    from spectator.labelstore import content_digest, encode_observations, episode_digest
    from spectator.service.labels.episode_store import (
        AddLabelledEpisode,
        EpisodeStore,
        NewEpisode,
        NewReturn,
    )
    from spectator.service.labels.label_store import LabelStore, NewLabel
    from spectator.service.labels.task_store import TaskDef, TaskStore

    x = np.arange(6, dtype=np.float32).reshape(3, 2)
    found: list[str] = []
    for r, url in enumerate(urls):
        labels = LabelStore(url)
        episodes, tasks = EpisodeStore(labels), TaskStore(labels)
        barrier.wait()
        try:
            # Each worker's first call differs, as the first requests to a server do.
            first = (r + index) % 3
            if first == 0:
                tasks.create(TaskDef("cart", 2))
            elif first == 1:
                labels.stats()
            eid = f"ep-{r}-{index}"
            ep = NewEpisode(
                eid, "cart", "api", 3, 2, encode_observations(x), episode_digest("cart", x)
            )
            (written,) = episodes.write([AddLabelledEpisode(ep, NewReturn(eid, 1.0, "api"))])
            if isinstance(written, Exception):
                raise written
            digest = content_digest("key-csc", "api", 2.0, x)
            labels.add(
                NewLabel(
                    f"m-{r}-{index}", "key-csc", 1, "api", 2.0, 3, 2, encode_observations(x), digest
                )
            )
            tasks.create(TaskDef("cart", 2))
        except Exception as exc:  # every error is the finding
            found.append(f"round {r}, worker {index}: {type(exc).__name__}: {exc}")
        finally:
            labels.close()
    errors.put(found)


def _count(url: str, table: Any) -> int:
    from spectator.service.labels.label_store import LabelStore

    store = LabelStore(url)
    try:
        with store.engine.connect() as conn:
            return int(conn.execute(select(func.count()).select_from(table)).scalar_one())
    finally:
        store.close()


@pytest.fixture(params=["sqlite", pytest.param("postgresql", marks=pytest.mark.services)])
def fresh_urls(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[list[str]]:
    """Fresh, untouched label databases of one kind (SQLite files whose folders do not exist
    yet, or PostgreSQL schemas of their own, dropped afterwards)."""
    rounds = ROUNDS[request.param]
    if request.param == "sqlite":
        yield [f"sqlite:///{tmp_path / f'round-{r}' / 'labels.sqlite'}" for r in range(rounds)]
        return
    base = request.getfixturevalue("postgres_url")
    schemas = [f"spectator_race_{uuid.uuid4().hex[:12]}" for _ in range(rounds)]
    with psycopg.connect(base, autocommit=True) as conn:
        for schema in schemas:
            conn.execute(f'CREATE SCHEMA "{schema}"')
    sep = "&" if "?" in base else "?"
    try:
        yield [f"{base}{sep}options=-csearch_path%3D{schema}" for schema in schemas]
    finally:
        with psycopg.connect(base, autocommit=True) as conn:
            for schema in schemas:
                conn.execute(f'DROP SCHEMA "{schema}" CASCADE')


def test_processes_creating_a_fresh_schema_at_once_all_succeed(fresh_urls: list[str]) -> None:
    ctx = multiprocessing.get_context("spawn")
    barrier, errors = ctx.Barrier(PROCESSES), ctx.Queue()
    workers = [
        ctx.Process(target=_writer, args=(fresh_urls, i, barrier, errors), daemon=True)
        for i in range(PROCESSES)
    ]
    for w in workers:
        w.start()
    found = [e for _ in workers for e in errors.get(timeout=90)]
    for w in workers:
        w.join(timeout=30)
        assert w.exitcode == 0
    assert found == []
    for url in fresh_urls:
        assert _count(url, EPISODES) == PROCESSES
        assert _count(url, RETURNS) == PROCESSES
        assert _count(url, LABELS) == PROCESSES
        assert _count(url, TASKS) == 1


def test_two_workers_answer_their_first_concurrent_labels(
    make_client: AppFactory, tmp_path: Path
) -> None:
    """40 concurrent ``POST /v1/labels`` to two apps (two workers) on one fresh SQLite file:
    every one is stored (201), none is a 503; five fresh files in a row."""
    for r in range(5):
        url = f"sqlite:///{tmp_path / f'http-{r}' / 'labels.sqlite'}"
        clients = [make_client(label_store=url), make_client(label_store=url)]
        barrier = threading.Barrier(40)
        codes: list[tuple[int, str]] = []  # list.append is atomic

        def post(i: int, clients: list[Any], barrier: Any, codes: list[tuple[int, str]]) -> None:
            body = {"model": "key-csc", "observations": [[0.1, 0.2]], "return": 1.0}
            barrier.wait()
            answer = clients[i % 2].post("/v1/labels", json=body | {"episode_id": f"e{i}"})
            codes.append((answer.status_code, answer.text))

        threads = [
            threading.Thread(target=post, args=(i, clients, barrier, codes)) for i in range(40)
        ]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        assert [c for c in codes if c[0] != 201] == [], f"fresh store {r}"
        assert _count(url, LABELS) == 40

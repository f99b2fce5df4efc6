"""Creating the label database's schema is safe when several writers meet a fresh database
at once (hardening round 2, defect 3): ``create_schema`` under the database's lock, a racing
"already exists" taken as success, and a new SQLite connection that waits for another's lock
before switching a fresh file to WAL. The cross-process tests are
tests/service/test_label_schema_race.py."""

from __future__ import annotations

import sqlite3
import threading
import time
from pathlib import Path
from typing import Any

import pytest
from sqlalchemy import inspect
from sqlalchemy.exc import OperationalError, SQLAlchemyError

from spectator.labelstore import METADATA, make_engine
from spectator.labelstore import engine as engine_module
from spectator.labelstore.engine import create_schema

TABLES = {
    "spectator_labels",
    "spectator_tasks",
    "spectator_episodes",
    "spectator_returns",
    "spectator_preferences",
    "spectator_ratings",
    "spectator_task_scales",
}


def test_engines_creating_one_fresh_schema_at_once_all_succeed(tmp_path: Path) -> None:
    """Four engines (four writers) on a fresh file, released together, 20 files in a row:
    ``METADATA.create_all`` alone failed on every one (``table … already exists``)."""
    for r in range(20):
        url = f"sqlite:///{tmp_path / f'{r}.sqlite'}"
        engines = [make_engine(url) for _ in range(4)]
        barrier = threading.Barrier(len(engines))
        errors: list[str] = []

        def create(engine: Any, barrier: Any = barrier, errors: list[str] = errors) -> None:
            barrier.wait()
            try:
                create_schema(engine)
            except SQLAlchemyError as exc:
                errors.append(str(exc))

        threads = [threading.Thread(target=create, args=(e,)) for e in engines]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        assert errors == [], f"file {r}"
        assert set(inspect(engines[0]).get_table_names()) == TABLES
        for e in engines:
            e.dispose()


def test_a_creator_that_took_no_lock_winning_the_race_is_success(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    engine = make_engine(f"sqlite:///{tmp_path / 'labels.sqlite'}")
    original = METADATA.create_all
    calls = 0

    def raced(bind: Any, checkfirst: bool = True) -> None:
        nonlocal calls
        calls += 1
        if calls == 1:  # another process created a table between the check and the CREATE
            original(bind, checkfirst=checkfirst)
            raise OperationalError("CREATE TABLE", {}, Exception("table x already exists"))
        original(bind, checkfirst=checkfirst)

    monkeypatch.setattr(METADATA, "create_all", raced)
    create_schema(engine)
    assert calls == 2
    assert set(inspect(engine).get_table_names()) == TABLES

    def broken(bind: Any, checkfirst: bool = True) -> None:
        raise OperationalError("CREATE TABLE", {}, Exception("disk I/O error"))

    monkeypatch.setattr(METADATA, "create_all", broken)
    with pytest.raises(OperationalError, match="disk I/O"):  # other errors are not success
        create_schema(engine)
    engine.dispose()


def test_a_new_connection_waits_to_switch_a_fresh_file_to_wal(tmp_path: Path) -> None:
    """SQLite answers a WAL switch that meets another connection's write lock with
    "database is locked" at once, without its busy timeout; the writer's engine retries."""
    path = tmp_path / "labels.sqlite"
    # A fresh file, rollback journal; committed from the timer thread.
    other = sqlite3.connect(path, isolation_level=None, check_same_thread=False)
    other.execute("BEGIN IMMEDIATE")  # as a creator holds the lock
    releaser = threading.Timer(0.3, lambda: other.execute("COMMIT"))
    releaser.start()
    engine = make_engine(f"sqlite:///{path}")
    started = time.monotonic()
    try:
        with engine.connect() as conn:
            mode = conn.exec_driver_sql("PRAGMA journal_mode").scalar()
    finally:
        releaser.join()
        other.close()
        engine.dispose()
    assert mode == "wal"
    assert time.monotonic() - started >= 0.25  # it waited for the lock, then switched


def test_the_wal_switch_gives_up_after_its_wait(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = tmp_path / "labels.sqlite"
    other = sqlite3.connect(path, isolation_level=None)
    other.execute("BEGIN IMMEDIATE")
    monkeypatch.setattr(engine_module, "_WAL_WAIT_S", 0.2)
    engine = make_engine(f"sqlite:///{path}")
    try:
        with pytest.raises(OperationalError, match="locked"), engine.connect():
            pass
    finally:
        other.execute("COMMIT")
        other.close()
        engine.dispose()

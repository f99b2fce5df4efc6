"""Shared fixtures: a seeded numpy generator, torch seeded per test, the PostgreSQL URL, a
fresh label database of each kind, an untrained 2D-task checkpoint."""

from __future__ import annotations

import json
import os
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import psycopg
import pytest
import torch


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)


@pytest.fixture(autouse=True)
def _seed_torch() -> None:
    torch.manual_seed(0)


@pytest.fixture(scope="session")
def postgres_url() -> str:
    """``SPECTATOR_POSTGRES_URL`` (or the local default) once a server answers there; skips
    the test otherwise, or fails it under ``SPECTATOR_REQUIRE_SERVICES=1`` (CI)."""
    url = os.environ.get("SPECTATOR_POSTGRES_URL", "postgresql://postgres@127.0.0.1:5432/test")
    try:
        psycopg.connect(url, connect_timeout=2).close()
    except psycopg.Error as exc:
        message = f"no PostgreSQL server answers at {url} ({exc}); set SPECTATOR_POSTGRES_URL"
        if os.environ.get("SPECTATOR_REQUIRE_SERVICES") == "1":
            pytest.fail(message + " (SPECTATOR_REQUIRE_SERVICES=1 makes this a failure)")
        pytest.skip(message)
    return url


@pytest.fixture(params=["sqlite", pytest.param("postgresql", marks=pytest.mark.services)])
def label_url(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[str]:
    """A fresh, empty label database of each kind: a SQLite file, or a PostgreSQL schema of
    its own (dropped afterwards)."""
    if request.param == "sqlite":
        yield f"sqlite:///{tmp_path / 'labels.sqlite'}"
        return
    base = request.getfixturevalue("postgres_url")
    schema = f"spectator_test_{uuid.uuid4().hex[:12]}"
    with psycopg.connect(base, autocommit=True) as conn:
        conn.execute(f'CREATE SCHEMA "{schema}"')
    try:
        yield f"{base}{'&' if '?' in base else '?'}options=-csearch_path%3D{schema}"
    finally:
        with psycopg.connect(base, autocommit=True) as conn:
            conn.execute(f'DROP SCHEMA "{schema}" CASCADE')


@pytest.fixture
def nav_checkpoint(tmp_path: Path) -> Callable[[str], Path]:
    """``nav_checkpoint(task)`` → an untrained CSC checkpoint of a 2D task (observes x, y),
    saved as ``<tmp>/<task>-csc/v1.safetensors``."""
    from spectator.models import ModelConfig, build_model, save_checkpoint

    def make(task: str) -> Path:
        path = tmp_path / f"{task}-csc" / "v1.safetensors"
        path.parent.mkdir()
        model = build_model(ModelConfig.from_preset("csc", "nav2d", obs_names=("x", "y")))
        save_checkpoint(model, path, task=task, seed=0)
        return path

    return make


# The per-page counts of the docs examples (tests/docs/doc_examples.py), after the tests. Here,
# not in tests/docs/conftest.py: under xdist the controller, which prints the summary, loads
# only the top conftest.
def pytest_terminal_summary(terminalreporter: pytest.TerminalReporter) -> None:
    rows = []
    for kind in ("passed", "failed"):
        for report in terminalreporter.stats.get(kind, []):
            for name, value in getattr(report, "user_properties", []):
                if name == "doc_examples" and report.when == "call":
                    rows.append((kind, json.loads(value)))
    if not rows:
        return
    terminalreporter.section("docs examples")
    for kind, row in sorted(rows, key=lambda r: r[1]["page"]):
        terminalreporter.line(
            f"{'ok    ' if kind == 'passed' else 'FAILED'} {row['page']}: {row['ran']} ran as "
            f"written, {row['cut_down']} ran in cut-down form, {row['output_only']} output-only"
            f" ({row['seconds']} s)"
        )

"""A ``spectator serve`` for the loop tests (the library's own starter, stopped by its PID)."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

from spectator.training.online.own_server import OwnServer


@pytest.fixture
def server(tmp_path: Path) -> Iterator[OwnServer]:
    """A server of an empty models folder and an SQLite store, both in ``tmp_path``."""
    served = OwnServer(
        tmp_path / "models", f"sqlite:///{tmp_path / 'labels.sqlite'}", tmp_path / "server.log"
    )
    served.wait_ready()
    yield served
    served.stop()

"""The page's files are package data: every file under service/ui/static/ is matched by
pyproject.toml's package-data patterns, so an installed (not editable) package serves it."""

from __future__ import annotations

import fnmatch
import tomllib
from pathlib import Path

from spectator.service.ui.pages import static_files

ROOT = Path(__file__).resolve().parents[2]


def test_every_file_of_the_page_is_package_data() -> None:
    setuptools = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    patterns = setuptools["package-data"]["spectator.service.ui"]
    static = ROOT / "service" / "ui" / "static"
    files = [p.relative_to(static.parent).as_posix() for p in static.rglob("*") if p.is_file()]
    assert files
    for name in files:
        assert any(
            fnmatch.fnmatch(name, p) and name.count("/") == p.count("/") for p in patterns
        ), name


def test_the_router_serves_every_file() -> None:
    static = ROOT / "service" / "ui" / "static"
    on_disk = {p.relative_to(static).as_posix() for p in static.rglob("*") if p.is_file()}
    assert set(static_files()) == on_disk

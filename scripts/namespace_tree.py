"""Build ``build/namespace/``: the ``spectator`` package laid out as it installs, by links.

The library's packages keep their top-level folders (``models/``, ``client/``, ...) and
install as ``spectator.models``, ``spectator.client``, ... (pyproject.toml's
``package-dir``). Python reaches them through setuptools' import finder, but mypy and
import-linter read packages from disk, so ``scripts/check`` runs them on this tree of
links (directories link to the real folders, so new files appear without rebuilding).
Run from anywhere: ``python scripts/namespace_tree.py`` prints the tree's path.
"""

from __future__ import annotations

import os
import shutil
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TREE = ROOT / "build" / "namespace"
# Trees that import spectator.* but are not installed; linked beside it for the checks.
SIBLINGS = ("experiments", "benchmarks")


def _link(target: Path, link: Path) -> None:
    link.symlink_to(os.path.relpath(target, link.parent), target_is_directory=target.is_dir())


def build() -> Path:
    config = tomllib.loads((ROOT / "pyproject.toml").read_text())
    package_dir: dict[str, str] = config["tool"]["setuptools"]["package-dir"]
    if TREE.exists():
        shutil.rmtree(TREE)
    top = TREE / "spectator"
    top.mkdir(parents=True)
    for entry in sorted((ROOT / package_dir["spectator"]).iterdir()):
        if entry.name != "__pycache__":
            _link(entry, top / entry.name)
    for name, folder in sorted(package_dir.items()):
        if name != "spectator":
            parent, _, child = name.rpartition(".")
            if parent != "spectator":
                raise SystemExit(f"package-dir maps {name}: only spectator.<name> is supported")
            (top / child).unlink(missing_ok=True)
            _link(ROOT / folder, top / child)
    for sibling in SIBLINGS:
        _link(ROOT / sibling, TREE / sibling)
    return TREE


if __name__ == "__main__":
    print(build())

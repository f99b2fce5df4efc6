"""Import rules a user relies on: the client installs and imports without torch."""

from __future__ import annotations

import subprocess
import sys


def _loaded_after(statement: str) -> set[str]:
    code = f"import sys; {statement}; print(' '.join(sorted(sys.modules)))"
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True
    ).stdout
    return set(out.split())


def test_import_client_leaves_torch_unloaded() -> None:
    loaded = _loaded_after("import spectator.client")
    assert "spectator.client" in loaded
    assert "torch" not in loaded


def test_import_tasks_leaves_torch_unloaded() -> None:
    assert "torch" not in _loaded_after("import spectator.tasks")


def test_the_check_sees_torch_when_it_is_imported() -> None:
    # Guards the two tests above against passing vacuously.
    assert "torch" in _loaded_after("import spectator.models")


def test_cli_help_loads_no_heavy_package() -> None:
    loaded = _loaded_after("import spectator.cli")
    assert not {"torch", "fastapi", "gymnasium", "stable_baselines3"} & loaded

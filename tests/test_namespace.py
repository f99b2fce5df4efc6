"""One import namespace: ``spectator.*`` works from any folder, whatever the folder holds.

Every ML project has folders called ``models/``, ``client/`` or ``tasks/``; ours install as
``spectator.models``, ``spectator.client`` and ``spectator.tasks`` so that neither shadows
the other (pyproject.toml's package-dir).
"""

from __future__ import annotations

import re
import subprocess
import sys
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_a_user_folder_with_its_own_models_client_and_tasks_imports_ours(tmp_path: Path) -> None:
    for name in ("models", "client", "tasks", "training", "service"):
        (tmp_path / name).mkdir()
        (tmp_path / name / "__init__.py").write_text(f"WHO = 'the user\\'s {name}'\n")
    script = tmp_path / "agent.py"
    script.write_text(
        "from spectator.client import RemoteReward\n"
        "from spectator.tasks import make_env\n"
        "import models, client, tasks\n"
        "import spectator.client, spectator.tasks\n"
        "print(RemoteReward.__module__, make_env.__module__)\n"
        "print(models.WHO, client.WHO, tasks.WHO)\n"
        "print(spectator.client.__file__)\n"
        "from spectator.service.settings import DEFAULT_MODELS_DIR\n"
        "print(DEFAULT_MODELS_DIR)\n"
    )
    result = subprocess.run(
        [sys.executable, str(script)], cwd=tmp_path, capture_output=True, text=True, check=True
    )
    ours, theirs, where, served = result.stdout.splitlines()
    assert ours == "spectator.client.remote_reward spectator.tasks.registry"
    assert theirs == "the user's models the user's client the user's tasks"
    assert Path(where).resolve() == (ROOT / "client" / "__init__.py").resolve()
    # The server's default models are the shipped ones, not the user's models/ folder.
    assert Path(served).resolve() == (ROOT / "models" / "checkpoints").resolve()


def test_the_package_list_names_every_package_folder() -> None:
    setuptools = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    found = set()
    for name, folder in setuptools["package-dir"].items():
        for init in (ROOT / folder).rglob("__init__.py"):
            parts = init.parent.relative_to(ROOT / folder).parts
            found.add(".".join((name, *parts)))
    assert found == set(setuptools["packages"])


def test_one_version_string() -> None:
    import spectator
    from spectator import client, models, service

    assert models.__version__ == client.__version__ == service.__version__
    assert spectator.__version__ == models.__version__
    pinned = [
        path
        for path in ROOT.glob("*/**/*.py")
        if ".venv" not in path.parts and "build" not in path.parts
        if re.search(r'^__version__ = "', path.read_text(), re.MULTILINE)
    ]
    assert pinned == [ROOT / "spectator" / "__init__.py"]

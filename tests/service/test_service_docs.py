"""docs/guide/service.md stays true to the code: every problem type and every setting is there."""

from __future__ import annotations

from pathlib import Path

from spectator.service.problem import PROBLEMS
from spectator.service.settings import Settings

DOC = Path(__file__).resolve().parents[2] / "docs" / "guide" / "service.md"


def test_every_problem_type_is_documented_with_its_status() -> None:
    text = DOC.read_text()
    for slug, (status, _) in PROBLEMS.items():
        assert f"| `{slug}` | {status} |" in text, slug


def test_every_setting_is_documented() -> None:
    text = DOC.read_text()
    for name in Settings.model_fields:
        assert f"`SPECTATOR_{name.upper()}`" in text, name

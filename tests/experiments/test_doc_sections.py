"""experiments.doc_sections.write_section, for hand-written pages and for generated ones
(docs/benchmarks.md through benchmarks.report)."""

from __future__ import annotations

from pathlib import Path

import pytest

from benchmarks import report
from experiments.doc_sections import write_section


def test_a_generated_page_is_started_then_its_sections_appended_and_replaced(
    tmp_path: Path,
) -> None:
    page = tmp_path / "docs" / "bench.md"
    write_section(page, "a", "first\n", new_page="# Title\n")
    write_section(page, "b", "second", new_page="# Title\n")
    write_section(page, "a", "third", new_page="# Other title\n")
    write_section(page, "b", "second")  # present now: no new_page needed
    assert page.read_text() == (
        "# Title\n\n<!-- BEGIN a -->\nthird\n<!-- END a -->\n\n<!-- BEGIN b -->\nsecond\n"
        "<!-- END b -->\n"
    )


def test_a_hand_written_page_needs_its_markers(tmp_path: Path) -> None:
    page = tmp_path / "rl.md"
    page.write_text("prose\n")
    with pytest.raises(ValueError, match="no <!-- BEGIN x --> … <!-- END x --> markers"):
        write_section(page, "x", "y")
    assert page.read_text() == "prose\n"
    with pytest.raises(FileNotFoundError):
        write_section(tmp_path / "missing.md", "x", "y")


def test_the_benchmarks_page_keeps_its_title(tmp_path: Path) -> None:
    page = tmp_path / "benchmarks.md"
    report.write_section("speed", "fast", page)
    report.write_section("speed", "faster", page)
    text = page.read_text()
    assert text.startswith("# Benchmarks\n") and text.count("<!-- BEGIN speed -->") == 1
    assert "faster" in text and "fast\n" not in text

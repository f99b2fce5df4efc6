"""The per-page counts of the docs examples (tests/docs/doc_examples.py), after the tests."""

from __future__ import annotations

import json

import pytest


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

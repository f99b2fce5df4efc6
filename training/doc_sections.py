"""Generated sections of hand-written markdown pages: :func:`write_section`.

A page (README.md, docs/rl.md) keeps its prose; a command owns the text between
``<!-- BEGIN name -->`` and ``<!-- END name -->`` and rewrites only that, so every number
in the section comes from the command named beside it.
"""

from __future__ import annotations

from pathlib import Path

__all__ = ["write_section"]


def write_section(path: Path, name: str, body: str) -> None:
    """Replaces the text between ``<!-- BEGIN name -->`` and ``<!-- END name -->`` in ``path``."""
    begin, end = f"<!-- BEGIN {name} -->", f"<!-- END {name} -->"
    text = path.read_text()
    head, found, rest = text.partition(begin)
    _, found_end, tail = rest.partition(end)
    if not (found and found_end):
        raise ValueError(f"{path} has no {begin} … {end} markers to replace")
    path.write_text(f"{head}{begin}\n{body.rstrip()}\n{end}{tail}")

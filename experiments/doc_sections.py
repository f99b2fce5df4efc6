"""Generated sections of hand-written markdown pages: :func:`write_section`.

A page (README.md, docs/paper/rl.md) keeps its prose; a command owns the text between
``<!-- BEGIN name -->`` and ``<!-- END name -->`` and rewrites only that, so every number
in the section comes from the command named beside it.
"""

from __future__ import annotations

from pathlib import Path

__all__ = ["write_section"]


def write_section(path: Path, name: str, body: str, *, new_page: str | None = None) -> None:
    """Replaces the text between ``<!-- BEGIN name -->`` and ``<!-- END name -->`` in ``path``.

    Without ``new_page``, a page without the markers is an error (a hand-written page says
    where its generated sections go). With it (a page made only of generated sections, such
    as docs/benchmarks.md), a missing page starts as ``new_page`` and a missing section is
    appended.
    """
    begin, end = f"<!-- BEGIN {name} -->", f"<!-- END {name} -->"
    if new_page is not None and not path.exists():
        path.parent.mkdir(parents=True, exist_ok=True)
        text = new_page
    else:
        text = path.read_text()
    head, found, rest = text.partition(begin)
    _, found_end, tail = rest.partition(end)
    if not (found and found_end):
        if new_page is None:
            raise ValueError(f"{path} has no {begin} … {end} markers to replace")
        head, tail = text.rstrip() + "\n\n", "\n"
    path.write_text(f"{head}{begin}\n{body.rstrip()}\n{end}{tail}")

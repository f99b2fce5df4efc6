"""Writes one benchmark's section of ``docs/benchmarks.md``, leaving the others alone.

Each benchmark owns the text between ``<!-- BEGIN name -->`` and ``<!-- END name -->``; a
rerun replaces only its own section, so benchmarks can be run in any order.
"""

from __future__ import annotations

import platform
import subprocess
from collections.abc import Sequence
from datetime import UTC, datetime
from pathlib import Path

from experiments import doc_sections

__all__ = ["BENCHMARKS_MD", "machine_line", "markdown_table", "write_section"]

BENCHMARKS_MD = Path(__file__).resolve().parent.parent / "docs" / "benchmarks.md"
_TITLE = (
    "# Benchmarks\n\nEach section is written by the script named in it; rerun the command to "
    "refresh it. Timings are medians on the machine described; compare ratios within one run, "
    "not absolute numbers across machines.\n"
)


def cpu_name() -> str:
    """The CPU's model name (``/proc/cpuinfo``'s, else what :mod:`platform` says)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def machine_line(load_at_start: Sequence[float] | None = None) -> str:
    """Where and when: CPU model, cores, Python, torch, git revision and the load average:
    ``load_at_start`` (read when the measurement started) if given, else the load now."""
    cpu = cpu_name()
    try:
        rev = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, check=True
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        rev = "unknown"
    try:
        import torch

        torch_version = str(torch.__version__)
    except ImportError:
        torch_version = "not installed"
    import os

    when = datetime.now(UTC).strftime("%Y-%m-%d %H:%M UTC")
    return (
        f"Measured {when} on {cpu}, {os.cpu_count()} cores, Python {platform.python_version()}, "
        f"torch {torch_version}, revision {rev}, load average "
        + ", ".join(f"{v:.1f}" for v in (load_at_start or os.getloadavg()))
        + (" when it started" if load_at_start else " when this was written")
        + " (other work shares this machine)."
    )


def markdown_table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return "\n".join(lines) + "\n"


def write_section(name: str, body: str, path: Path = BENCHMARKS_MD) -> None:
    """Replaces (or appends) the section ``name`` of ``path`` with ``body``."""
    doc_sections.write_section(path, name, body, new_page=_TITLE)

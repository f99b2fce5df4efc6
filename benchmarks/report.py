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


def cpu_name(cpuinfo: Path = Path("/proc/cpuinfo")) -> str:
    """The CPU's model name (``/proc/cpuinfo``'s, else what :mod:`platform` says), with its
    family and model numbers where ``/proc/cpuinfo`` gives them: a virtual machine may name
    only the maker's line ("AMD EPYC"), and two generations under one name do not train alike
    (their vector units differ), so a record's machine says which it was."""
    try:
        text = cpuinfo.read_text()
    except OSError:
        return platform.processor() or platform.machine()
    fields: dict[str, str] = {}
    for line in text.splitlines():
        key, sep, value = line.partition(":")
        if not sep:
            if fields:  # the first processor's block only
                break
            continue
        fields.setdefault(key.strip(), value.strip())
    name = fields.get("model name") or platform.processor() or platform.machine()
    family, model = fields.get("cpu family"), fields.get("model")
    if family is None or model is None:
        return name
    return f"{name} (family {family}, model {model})"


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

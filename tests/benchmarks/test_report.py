"""benchmarks/report.py: the machine a record names."""

from __future__ import annotations

from pathlib import Path

from benchmarks.report import cpu_name


def test_cpu_name_adds_the_family_and_model_a_generic_name_leaves_out(tmp_path: Path) -> None:
    info = tmp_path / "cpuinfo"
    block = "processor\t: {}\nvendor_id\t: AuthenticAMD\ncpu family\t: {}\nmodel\t\t: 2\n"
    block += "model name\t: AMD EPYC\nflags\t\t: fpu sse\n\n"
    info.write_text(block.format(0, 26) + block.format(1, 25))
    # the first processor's fields only
    assert cpu_name(info) == "AMD EPYC (family 26, model 2)"
    info.write_text("processor\t: 0\nmodel name\t: Some CPU\n")
    assert cpu_name(info) == "Some CPU"
    assert cpu_name(tmp_path / "missing")  # no /proc: what platform says, never empty

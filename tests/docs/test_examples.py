"""Every fenced block of README.md and docs/**/*.md runs (tests/docs/doc_examples.py), and
the checks behind issue 26's list of examples that did not do what their page said."""

from __future__ import annotations

import json
import re
import shlex
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
from doc_examples import (
    ROOT,
    DocExampleError,
    failure_report,
    make_scratch,
    pages,
    parse_page,
    run_page,
)


def _has_runnable_blocks(page: str) -> bool:
    try:
        return any(b.kind != "output" for b in parse_page(page))
    except DocExampleError:
        return True  # its test fails with the page's error


# Pages without a block to run need no scratch copy; a new page with one is here at once.
RUNNABLE_PAGES = [p for p in pages() if _has_runnable_blocks(p)]


# ----------------------------------------------------------------- the pages' blocks


def test_every_block_of_every_page_is_run_cut_down_or_output() -> None:
    problems = []
    for page in pages():
        try:
            for block in parse_page(page):
                assert block.kind in ("run", "quick", "output")
        except DocExampleError as exc:
            problems.append(str(exc))
    assert not problems, "\n".join(problems)


@pytest.mark.slow
@pytest.mark.timeout(900)
@pytest.mark.parametrize("page", RUNNABLE_PAGES)
def test_the_examples_of_a_page_run(page: str, record_property: pytest.RecordProperty) -> None:
    result = run_page(page)
    record_property("doc_examples", json.dumps({"page": page, **result.counts(),
                                                "seconds": round(result.seconds)}))  # fmt: skip
    assert result.ok, failure_report(result)


# ----------------------------------------------------------------- the runner itself


def _repo(tmp_path: Path, files: dict[str, str]) -> Path:
    root = tmp_path / "repo"
    for name, text in files.items():
        (root / name).parent.mkdir(parents=True, exist_ok=True)
        (root / name).write_text(textwrap.dedent(text))
    for args in (["init", "-q"], ["add", "-A"]):
        subprocess.run(["git", *args], cwd=root, check=True)
    subprocess.run(
        ["git", "-c", "user.name=t", "-c", "user.email=t@t", "commit", "-q", "-m", "t"],
        cwd=root,
        check=True,
    )
    return root


@pytest.mark.parametrize(
    ("page", "message"),
    [
        ('```json\n{"a": 1}\n```\n', "cannot run"),
        ("```\nplain\n```\n", "without a language"),
        ("```console\nsome output\n```\n", "no `$ ` command line"),
        ("<!-- example: quick -->\n```bash\nsleep 1000\n```\n", "needs its twin"),
        ("<!-- example: fast -->\n```bash\ntrue\n```\n", "unknown word 'fast'"),
        ("<!-- example: output -->\n\nSome prose.\n\n```bash\ntrue\n```\n", "just above"),
        ("<!-- example: output continues -->\n```text\nx\n```\n", "takes no other words"),
    ],
)
def test_a_block_that_is_none_of_the_three_kinds_is_an_error(
    tmp_path: Path, page: str, message: str
) -> None:
    (tmp_path / "docs").mkdir()
    (tmp_path / "docs" / "new.md").write_text("# New\n\n" + page)
    with pytest.raises(DocExampleError, match=re.escape(message)):
        parse_page("docs/new.md", tmp_path)


def test_markers_twins_and_console_commands_are_read(tmp_path: Path) -> None:
    (tmp_path / "README.md").write_text(
        textwrap.dedent(
            """\
            <!-- example: quick timeout=30
            spectator train --epochs 1
            -->
            ```bash
            spectator train
            ```

            <!-- example: output -->
            ```json
            {}
            ```

            ```console
            $ echo one \\
                two
            one two
            ```
            <!-- BEGIN x -->
            ```python
            print(1)
            ```
            <!-- END x -->
            """
        )
    )
    quick, output, console, python = parse_page("README.md", tmp_path)
    assert (quick.kind, quick.twin, quick.timeout) == ("quick", "spectator train --epochs 1", 30)
    assert quick.code == "spectator train --epochs 1" and quick.text == "spectator train"
    assert output.kind == "output"
    from doc_examples import _console_commands

    assert _console_commands(console.text) == "echo one \\\n    two"
    assert python.kind == "run" and python.line == 19


def test_a_failing_block_and_one_that_changes_committed_files_fail_their_page(
    tmp_path: Path,
) -> None:
    root = _repo(
        tmp_path,
        {
            "README.md": """\
                ```bash
                test -f data.txt && echo more >> data.txt
                ```

                ```python
                raise SystemExit(3)
                ```

                <!-- example: quick
                echo cut-down > new-file.txt
                -->
                ```bash
                sleep 1000
                ```
                """,
            "data.txt": "committed\n",
        },
    )
    result = run_page("README.md", root)
    assert [o.ok for o in result.outcomes] == [True, False, True]
    assert "exit status 3" in result.outcomes[1].message
    assert result.counts() == {"ran": 2, "cut_down": 1, "output_only": 0, "failed": 1}
    assert len(result.errors) == 1 and "M data.txt" in result.errors[0]
    assert (root / "data.txt").read_text() == "committed\n"  # the real tree is untouched


def test_a_block_over_its_time_limit_is_stopped(tmp_path: Path) -> None:
    root = _repo(tmp_path, {"README.md": "<!-- example: timeout=1 -->\n```bash\nsleep 30\n```\n"})
    result = run_page("README.md", root)
    assert not result.ok and "timed out after 1 s" in result.outcomes[0].message
    assert result.outcomes[0].seconds < 10


def test_the_scratch_copy_holds_untracked_files_and_no_ignored_ones(tmp_path: Path) -> None:
    root = _repo(tmp_path, {".gitignore": "data/\n", "a.txt": "a"})
    (root / "new.txt").write_text("new")
    (root / "data").mkdir()
    (root / "data" / "big.npz").write_text("ignored")
    scratch = make_scratch(root)
    try:
        assert (scratch / "a.txt").is_file() and (scratch / "new.txt").is_file()
        assert not (scratch / "data").exists()
    finally:
        import shutil

        shutil.rmtree(scratch)


# ------------------------------------------------------- issue 26's items, one check each


def _ci_torch_pin() -> str:
    ci = (ROOT / ".ci" / "run").read_text()
    [version] = set(re.findall(r"torch==([0-9][^\s'\"]*)", ci))
    return version


def test_every_documented_install_that_pulls_torch_pins_the_ci_torch() -> None:
    """Item 2: `pip install ".[client]" stable-baselines3` resolved the newest torch with its
    CUDA packages; every install that brings torch pins the version CI installs, and each
    such page says where the CPU build comes from."""
    pin = f"torch=={_ci_torch_pin()}"
    unpinned, no_cpu_hint = [], []
    for page in pages():
        text = (ROOT / page).read_text()
        for block in parse_page(page):
            for line in (block.text + "\n" + (block.twin or "")).splitlines():
                if "pip install" not in line:
                    continue
                words = shlex.split(line.split("#")[0].split("pip install", 1)[1])
                packages = [w.strip("'\"") for w in words if not w.startswith("-")]
                # the project's extras other than [client] bring torch, as do SB3 and torch
                pulls_torch = any(
                    p.split("==")[0] in ("torch", "stable-baselines3")
                    or (p.startswith(".") and p != ".[client]")
                    for p in packages
                )
                if pulls_torch and pin not in packages:
                    unpinned.append(f"{block.where}: {line.strip()}")
                if pulls_torch and "download.pytorch.org/whl/cpu" not in text:
                    no_cpu_hint.append(block.where)
    assert not unpinned, "installs without the torch pin:\n" + "\n".join(unpinned)
    assert not no_cpu_hint, "pages that pin torch but do not say how to get the CPU build: " + (
        ", ".join(no_cpu_hint)
    )


def test_the_retraining_demonstration_starts_from_a_shipped_file() -> None:
    """Item 1: key-csc v1 left models/checkpoints; the demonstration's default checkpoint,
    and every checkpoint a page's python loads by path, exists."""
    sys.path.insert(0, str(ROOT))
    try:
        from experiments import retrain_demo

        args = _parse_with(retrain_demo, [])
    finally:
        sys.path.remove(str(ROOT))
    assert (ROOT / args.checkpoint).is_file(), args.checkpoint
    for page in pages():
        for block in parse_page(page):
            for path in re.findall(r"""load_checkpoint\(["']([^"']+/[^"']+)["']\)""", block.text):
                assert (ROOT / path).is_file(), f"{block.where}: {path} is not in the repository"


def _parse_with(module: object, argv: list[str]) -> object:
    saved = sys.argv
    sys.argv = ["retrain_demo", *argv]
    try:
        return module._parse()  # type: ignore[attr-defined]
    finally:
        sys.argv = saved


# One process collects every command's selection in turn (pytest.main per command): a
# subprocess per command paid the suite's imports four times (35 s against 10 s).
_COLLECT_EACH = """
import json, sys, pytest
for args in json.loads(sys.argv[1]):
    print("=== selection", flush=True)
    pytest.main(["--collect-only", "-q", "-p", "no:cacheprovider", *args])
"""


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_the_reliability_commands_select_the_test_their_row_names() -> None:
    """Item 8: `-k slow` selected all four fault tests (they are marked slow), not the
    slow-clients one: each `python -m pytest … -k EXPR` of reliability.md selects one test."""
    text = (ROOT / "docs" / "guide" / "reliability.md").read_text()
    commands = re.findall(r"`(python -m pytest [^`]* -k [^`]+)`", text)
    assert commands
    args = [[a for a in shlex.split(command)[3:] if a != "-s"] for command in commands]
    # A control: item 8's own mistake, which must select more than one.
    control = ["tests/e2e/test_faults.py", "-k", "slow"]
    out = subprocess.run(
        [sys.executable, "-c", _COLLECT_EACH, json.dumps([*args, control])],
        cwd=ROOT, capture_output=True, text=True, check=False,
    ).stdout  # fmt: skip
    selections = [
        [line for line in part.splitlines() if "::" in line]
        for part in out.split("=== selection")[1:]
    ]
    assert len(selections) == len(commands) + 1, out
    for command, selected in zip(commands, selections, strict=False):
        assert len(selected) == 1, f"`{command}` selects {len(selected)} tests: {selected}"
    assert len(selections[-1]) > 1, selections[-1]


def test_evaluate_help_names_the_figure_shipping_selects_by() -> None:
    """Item 9: `spectator evaluate --help` said --ship picks by validation return MSE; it
    picks by validation reward MSE where the runs have one."""
    from typer.testing import CliRunner

    from spectator.cli import app
    from spectator.training.shipping import selection

    out = CliRunner().invoke(app, ["evaluate", "--help"], env={"COLUMNS": "200"}).output
    flat = " ".join(out.split())
    assert "by validation reward MSE" in flat and "return MSE where runs have no per-step" in flat
    both = [{"val_return_mse": 1.0, "val_reward_mse": 0.5}]
    returns_only = [{"val_return_mse": 1.0, "val_reward_mse": None}]
    assert selection(both)[0] == "val_reward_mse"
    assert selection(returns_only)[0] == "val_return_mse"


def _train_time_section(root: Path) -> str:
    text = (root / "docs" / "benchmarks.md").read_text()
    return text[text.index("<!-- BEGIN train_time -->") : text.index("<!-- END train_time -->")]


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_train_time_writes_nothing_by_default_and_keeps_the_fresh_table() -> None:
    """Item 6: `python -m benchmarks.train_time` rewrote its section without the fresh-runs
    table (that needs `--fresh key lunar_lander`, 18 minutes). By default it prints; with
    --doc it writes, keeping the fresh table it did not remeasure."""
    import shutil

    scratch = make_scratch()
    try:
        before = _train_time_section(scratch)
        assert "Fresh CSC runs" in before
        run = subprocess.run(
            [sys.executable, "-m", "benchmarks.train_time"],
            cwd=scratch, capture_output=True, text=True, check=True,
        )  # fmt: skip
        assert "## Training time to early stop" in run.stdout
        assert _train_time_section(scratch) == before
        subprocess.run(
            [sys.executable, "-m", "benchmarks.train_time", "--doc", "docs/benchmarks.md"],
            cwd=scratch, capture_output=True, text=True, check=True,
        )  # fmt: skip
        after = _train_time_section(scratch)
        assert after.split("Fresh CSC runs")[1] == before.split("Fresh CSC runs")[1]
    finally:
        shutil.rmtree(scratch)


def test_training_and_probes_write_under_data_by_default() -> None:
    """Items 3 and 7: `spectator train` wrote into the committed runs/ (where r00..r02 are
    finished, so it trained nothing) and `spectator probe` over docs/paper/probes."""
    from typer.testing import CliRunner

    from spectator.cli import app

    for command, default in (("train", "data/runs"), ("evaluate", "data/runs"),
                             ("probe", "data/probes"), ("pending", "data/runs")):  # fmt: skip
        out = CliRunner().invoke(app, [command, "--help"], env={"COLUMNS": "200"}).output
        assert f"[default: {default}]" in out, (command, out)
    assert "/data/" in (ROOT / ".gitignore").read_text().splitlines()


_LINK = re.compile(r"\]\(([^)#\s]+)(#[^)\s]*)?\)")


def test_every_relative_link_and_cited_source_exists() -> None:
    """Item 10: pages cited sections of a design document and linked a results page of the
    workplace's shared folder, neither of them in the repository."""
    missing = []
    for page in pages():
        text = (ROOT / page).read_text()
        for target, _ in _LINK.findall(text):
            if re.match(r"[a-z]+:", target):
                continue
            if not ((ROOT / page).parent / target).exists():
                missing.append(f"{page}: ({target})")
        for cited in re.findall(r"DESIGN\s*§|shared/", text):
            missing.append(f"{page}: cites {cited!r}")
    assert not missing, "\n".join(missing)

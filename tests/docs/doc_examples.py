"""Runs the fenced code blocks of README.md and docs/**/*.md, as a reader would.

Every fenced block of a page is one of three kinds, told by an HTML comment on the line
just above its opening fence (docs/README.md, "Writing docs", is the writer's version):

- unmarked (or ``<!-- example: run -->``): run as written: ``bash``/``sh``/``shell``,
  ``console`` (its ``$`` lines) and ``python``/``py`` blocks;
- ``<!-- example: quick`` followed by a cut-down twin and ``-->``: the block is long (an
  hour of training, a 100,000-step agent) or a synopsis; the twin (the block's language;
  plain commands for a console block) runs instead;
- ``<!-- example: output -->``: output, a format or a diagram; not run.

More words in the same comment: ``continues`` (a python block run after the page's previous
python block, in one process, for code that uses its names), ``timeout=SECONDS`` (default
120), ``server`` (start a server although the block names none), ``serve="ARGS"`` (the
server the block needs is ``spectator serve ARGS``), ``serves`` (the block's own
``spectator serve`` lines are started by the runner on its port; one started with ``&``
stays up for the blocks after it, one in the foreground is stopped once it has answered).

An unmarked block the runner cannot run (``json``, ``text``, no language, a ``console``
block without a ``$`` line) is an error, so a new page is checked by being in ``docs/``.

Each page runs in its own scratch copy of the working tree (its tracked and untracked, not
ignored files, as a git repository of its own), blocks in page order, so that a block sees
what earlier blocks of the page wrote. A block that names a server (``SPECTATOR_URL``,
``127.0.0.1:8000``, ``localhost:8000``, a client class that defaults to ``$SPECTATOR_URL``,
``spectator tasks``) gets one: ``spectator serve`` started in the scratch copy on a free
port, kept for the page's later blocks and stopped by its PID after the page; blocks see its
address in ``SPECTATOR_URL``, and the documented ``127.0.0.1:8000`` / ``localhost:8000`` in
their text replaced by it. ``FREE_PORT`` is another free port, for a block that starts a
server itself; in shell blocks ``curl`` fails on an error answer (``--fail-with-body``).
After the page, a tracked file of the scratch copy that a block changed or deleted fails the
page, as does any change to ``git status`` of the real working tree.

Command line (from the repository root)::

    scripts/doc_examples --list             # every block of every page, and its kind
    scripts/doc_examples                    # run every page
    scripts/doc_examples README.md docs/guide/client.md --keep
"""

from __future__ import annotations

import argparse
import contextlib
import os
import re
import shlex
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
import urllib.error
import urllib.request
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
SHELL_LANGS = {"bash", "sh", "shell", "console"}
PYTHON_LANGS = {"python", "py", "python3"}
RUNNABLE_LANGS = SHELL_LANGS | PYTHON_LANGS
DEFAULT_TIMEOUT_S = 120.0
SERVER_START_TIMEOUT_S = 90.0
DOCUMENTED_ADDRESSES = ("http://127.0.0.1:8000", "http://localhost:8000", "127.0.0.1:8000",
                        "localhost:8000")  # fmt: skip
SERVER_HINTS = (*DOCUMENTED_ADDRESSES, "SPECTATOR_URL", "RewardClient(", "RemoteReward(",
                "EpisodeRecorder(", "spectator tasks ")  # fmt: skip
# SPECTATOR_* variables of the caller that blocks keep (database services for CI); the others
# (a token, a label store, a models folder) would make a block behave unlike the page says.
KEPT_SPECTATOR_VARS = {
    "SPECTATOR_REDIS_URL",
    "SPECTATOR_POSTGRES_URL",
    "SPECTATOR_REQUIRE_SERVICES",
}
# Shell blocks run with curl failing on an error answer (and still printing its problem), so
# a documented request the server refuses fails its block.
# (A block's own -f or --fail is left alone: curl refuses both at once.)
CURL_FAILS = (
    "curl() {\n"
    '    local a; for a in "$@"; do case "$a" in --fail | --fail-with-body | -[a-zA-Z]*f*)\n'
    '        command curl "$@"; return ;; esac; done\n'
    '    command curl --fail-with-body "$@"\n'
    "}\n"
)
MARKER = re.compile(r"^\s*<!--\s*example:(.*)$")
FENCE = re.compile(r"^(\s*)(`{3,}|~{3,})\s*([^`\s]*)[^`]*$")


class DocExampleError(Exception):
    """A page whose blocks cannot be classified (bad marker, unrunnable unmarked block)."""


@dataclass
class Block:
    page: str  # relative to the repository root
    line: int  # 1-based line of the opening fence
    lang: str
    text: str  # as the reader sees it
    kind: str = "run"  # "run", "quick" or "output"
    twin: str | None = None
    continues: bool = False
    server: bool = False
    serve_args: str | None = None
    serves: bool = False
    timeout: float = DEFAULT_TIMEOUT_S

    @property
    def where(self) -> str:
        return f"{self.page}:{self.line}"

    @property
    def code(self) -> str:
        """What the runner executes: the twin of a long block, else the block."""
        return self.twin if self.twin is not None else self.text

    def needs_server(self) -> bool:
        return (
            self.server
            or self.serves
            or self.serve_args is not None
            or any(hint in self.code for hint in SERVER_HINTS)
        )


@dataclass
class Outcome:
    block: Block
    ok: bool
    seconds: float
    message: str = ""


@dataclass
class PageResult:
    page: str
    outcomes: list[Outcome] = field(default_factory=list)
    errors: list[str] = field(default_factory=list)  # page-level failures
    output_only: int = 0
    seconds: float = 0.0

    @property
    def ok(self) -> bool:
        return not self.errors and all(o.ok for o in self.outcomes)

    def counts(self) -> dict[str, int]:
        ran = [o for o in self.outcomes if o.block.kind == "run"]
        quick = [o for o in self.outcomes if o.block.kind == "quick"]
        return {
            "ran": len(ran),
            "cut_down": len(quick),
            "output_only": self.output_only,
            "failed": sum(not o.ok for o in self.outcomes),
        }

    def summary(self) -> str:
        c = self.counts()
        return (
            f"{self.page}: {c['ran']} ran as written, {c['cut_down']} ran in cut-down form, "
            f"{c['output_only']} output-only; {c['failed']} failed ({self.seconds:.0f} s)"
        )


def pages(root: Path = ROOT) -> list[str]:
    """README.md and every page under docs/, as paths relative to ``root``."""
    docs = sorted(p.relative_to(root).as_posix() for p in (root / "docs").rglob("*.md"))
    found = ["README.md", *docs]
    return [p for p in found if (root / p).is_file()]


def _parse_marker(words: str, where: str) -> dict[str, object]:
    try:
        tokens = shlex.split(words)
    except ValueError as exc:
        raise DocExampleError(f"{where}: unreadable example marker ({exc})") from None
    options: dict[str, object] = {}
    for token in tokens:
        key, eq, value = token.partition("=")
        if not eq and key in ("run", "quick", "output"):
            if "kind" in options:
                raise DocExampleError(f"{where}: two kinds in one example marker")
            options["kind"] = key
        elif not eq and key in ("continues", "server", "serves"):
            options[key] = True
        elif eq and key == "timeout":
            try:
                options["timeout"] = float(value)
            except ValueError:
                raise DocExampleError(f"{where}: timeout={value!r} is not seconds") from None
        elif eq and key == "serve":
            options["serve_args"] = value
        else:
            raise DocExampleError(
                f"{where}: unknown word {token!r} in an example marker (known: run, quick, "
                "output, continues, server, serves, serve=ARGS, timeout=SECONDS)"
            )
    return options


def parse_page(path: str, root: Path = ROOT) -> list[Block]:
    """The fenced blocks of one page, classified; raises DocExampleError for a block that
    is not one of the three kinds (an unrunnable unmarked block, a bad marker)."""
    lines = (root / path).read_text(encoding="utf-8").splitlines()
    blocks: list[Block] = []
    pending: dict[str, object] | None = None
    pending_line = 0
    i = 0
    while i < len(lines):
        line = lines[i]
        marker = MARKER.match(line)
        if marker:
            where = f"{path}:{i + 1}"
            if pending is not None:
                raise DocExampleError(f"{where}: two example markers for one block")
            first = marker.group(1)
            body: list[str] = []
            if "-->" in first:
                first = first[: first.index("-->")]
            else:
                i += 1
                while i < len(lines) and "-->" not in lines[i]:
                    body.append(lines[i])
                    i += 1
                if i == len(lines):
                    raise DocExampleError(f"{where}: example marker without its closing -->")
                tail = lines[i][: lines[i].index("-->")]
                if tail.strip():
                    body.append(tail)
            pending = _parse_marker(first, where)
            pending_line = i + 1
            twin = "\n".join(body).strip("\n")
            if pending.get("kind") == "quick":
                if not twin.strip():
                    raise DocExampleError(f"{where}: `example: quick` needs its twin below it")
                pending["twin"] = _dedent(twin)
            elif twin.strip():
                raise DocExampleError(
                    f"{where}: only `example: quick` takes a body (the cut-down twin)"
                )
            i += 1
            continue
        if line.lstrip().startswith("<!--"):  # another comment: skip it whole
            while i < len(lines) and "-->" not in lines[i]:
                i += 1
            i += 1
            continue
        fence = FENCE.match(line)
        if fence:
            indent, ticks, lang = fence.group(1), fence.group(2), fence.group(3).lower()
            start = i
            body = []
            i += 1
            while i < len(lines) and not lines[i].strip().startswith(ticks):
                body.append(lines[i][len(indent) :] if lines[i].startswith(indent) else lines[i])
                i += 1
            if i == len(lines):
                raise DocExampleError(f"{path}:{start + 1}: fence never closed")
            block = Block(page=path, line=start + 1, lang=lang, text="\n".join(body))
            if pending is not None:
                if pending_line < start - 1 and any(
                    lines[k].strip() for k in range(pending_line, start)
                ):
                    raise DocExampleError(
                        f"{path}:{pending_line}: an example marker must be just above its block"
                    )
                for key, value in pending.items():
                    setattr(block, key, value)
                pending = None
            _check(block)
            blocks.append(block)
            i += 1
            continue
        if pending is not None and line.strip():
            raise DocExampleError(
                f"{path}:{pending_line}: an example marker must be just above its block"
            )
        i += 1
    if pending is not None:
        raise DocExampleError(f"{path}:{pending_line}: an example marker with no block after it")
    return blocks


def _dedent(text: str) -> str:
    import textwrap

    return textwrap.dedent(text)


def _check(block: Block) -> None:
    if block.kind == "output":
        if block.continues or block.server or block.serves or block.serve_args is not None:
            raise DocExampleError(f"{block.where}: an output-only block takes no other words")
        return
    if block.lang not in RUNNABLE_LANGS:
        shown = f"```{block.lang}" if block.lang else "a ``` block without a language"
        raise DocExampleError(
            f"{block.where}: {shown} that the runner cannot run: mark it "
            "`<!-- example: output -->` if it shows output or a format, or give it a "
            "runnable language (bash, console, python); docs/README.md, 'Writing docs'"
        )
    if block.lang == "console" and block.twin is None and not _console_commands(block.text):
        raise DocExampleError(
            f"{block.where}: a ```console block with no `$ ` command line: mark it "
            "`<!-- example: output -->` or write its commands as `$ command`"
        )
    if block.continues and block.lang not in PYTHON_LANGS:
        raise DocExampleError(f"{block.where}: `continues` is for python blocks")


def _console_commands(text: str) -> str:
    """The commands of a console block: its `$ ` lines and their continuations."""
    commands: list[str] = []
    open_heredoc: str | None = None
    continued = False
    for line in text.splitlines():
        if open_heredoc is not None:
            commands.append(line)
            if line.strip() == open_heredoc:
                open_heredoc = None
            continue
        if continued:
            commands.append(line)
        elif line.startswith("$ "):
            commands.append(line[2:])
        else:
            continue  # output
        continued = line.rstrip().endswith("\\") or _open_quote("\n".join(commands))
        heredoc = re.search(r"<<-?\s*['\"]?(\w+)['\"]?", line)
        if heredoc:
            open_heredoc = heredoc.group(1)
    return "\n".join(commands)


def _open_quote(command: str) -> bool:
    """Whether a shell command so far leaves a quotation open (it goes on on the next line)."""
    try:
        shlex.split(command.split("<<", 1)[0], comments=True)
    except ValueError:
        return True
    return False


# ---------------------------------------------------------------------------- running


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _git(args: list[str], cwd: Path) -> str:
    env = {
        **os.environ,
        "GIT_AUTHOR_NAME": "docs",
        "GIT_AUTHOR_EMAIL": "docs@localhost",
        "GIT_COMMITTER_NAME": "docs",
        "GIT_COMMITTER_EMAIL": "docs@localhost",
    }
    return subprocess.run(
        ["git", *args], cwd=cwd, env=env, check=True, capture_output=True, text=True
    ).stdout


def git_status(root: Path = ROOT) -> str:
    return _git(["status", "--porcelain", "--untracked-files=all"], root)


def tree_check_enabled() -> bool:
    """Whether to compare the real working tree's ``git status`` before and after a page:
    on unless ``SPECTATOR_DOCS_TREE_CHECK=0`` (for a tree that someone else edits while the
    runner runs; CI's clean clone keeps it on)."""
    return os.environ.get("SPECTATOR_DOCS_TREE_CHECK", "1") != "0"


def make_scratch(root: Path = ROOT) -> Path:
    """A copy of the working tree's tracked and untracked, not ignored files, as a git
    repository of its own with everything committed (so its ``git status`` shows what the
    blocks changed)."""
    scratch = Path(tempfile.mkdtemp(prefix="spectator-docs-"))
    listed = _git(["ls-files", "-z", "--cached", "--others", "--exclude-standard"], root)
    for rel in sorted(set(filter(None, listed.split("\0")))):
        source = root / rel
        if not source.exists() and not source.is_symlink():
            continue  # deleted in the working tree
        target = scratch / rel
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(source, target, follow_symlinks=False)
    _git(["init", "-q"], scratch)
    _git(["add", "-A"], scratch)
    _git(["commit", "-q", "--no-verify", "-m", "scratch"], scratch)
    return scratch


def block_env(server_url: str | None) -> dict[str, str]:
    env = {
        k: v
        for k, v in os.environ.items()
        if not k.startswith("SPECTATOR_") or k in KEPT_SPECTATOR_VARS
    }
    bindir = str(Path(sys.executable).parent)
    env["PATH"] = bindir + os.pathsep + env.get("PATH", "")
    env["VIRTUAL_ENV"] = str(Path(sys.executable).parent.parent)
    env.setdefault("MPLBACKEND", "Agg")
    env.setdefault("OMP_NUM_THREADS", "1")
    env["PYTHONDONTWRITEBYTECODE"] = "1"
    env["PYTHONUNBUFFERED"] = "1"
    env["FREE_PORT"] = str(free_port())
    if server_url is not None:
        env["SPECTATOR_URL"] = server_url
    return env


class Server:
    """``spectator serve`` started in the scratch copy on a free port; stopped by its PID."""

    def __init__(self, scratch: Path, command: str, log_dir: Path) -> None:
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.command = command
        self.log = log_dir / f"server-{self.port}.log"
        env = block_env(None)
        env.setdefault("SPECTATOR_POLL_INTERVAL_S", "2")
        with self.log.open("w") as log:
            # `NAME=value … spectator serve …`: the assignments go before exec, so that the
            # server is this process (stopped by its PID) and sees them.
            assignments = re.match(r"^((?:[A-Za-z_][A-Za-z0-9_]*=\S*\s+)*)(.*)$", command)
            assert assignments is not None
            prefix, rest = assignments.groups()
            self.proc = subprocess.Popen(
                ["bash", "-c", f"{prefix}exec {rest} --port {self.port}"],
                cwd=scratch,
                env=env,
                stdout=log,
                stderr=subprocess.STDOUT,
                start_new_session=True,
            )
        self._wait_ready()

    def _wait_ready(self) -> None:
        deadline = time.monotonic() + SERVER_START_TIMEOUT_S
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"`{self.command}` exited {self.proc.returncode}: {self.tail()}")
            try:
                with urllib.request.urlopen(self.url + "/readyz", timeout=2) as answer:
                    if answer.status == 200:
                        return
            except (urllib.error.URLError, OSError):
                pass
            time.sleep(0.3)
        self.stop()
        raise RuntimeError(
            f"`{self.command}` not ready in {SERVER_START_TIMEOUT_S:.0f} s: {self.tail()}"
        )

    def tail(self, chars: int = 2000) -> str:
        try:
            return self.log.read_text(errors="replace")[-chars:]
        except OSError:
            return ""

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=15)


def substitute(code: str, server: Server | None) -> str:
    if server is None:
        return code
    for address in DOCUMENTED_ADDRESSES:
        replacement = server.url if address.startswith("http") else f"127.0.0.1:{server.port}"
        code = code.replace(address, replacement)
    return code


def _serve_commands(code: str) -> Iterator[tuple[str, str | None, bool]]:
    """A ``serves`` block as (script, serve command, backgrounded) segments, in order: the
    lines before each ``spectator serve`` line run first, then the server is started. A
    server started with ``&`` stays up for the blocks after; one in the foreground (which
    would hold the shell until stopped) is stopped once it has answered."""
    before: list[str] = []
    for line in code.splitlines():
        if "spectator serve" in line and not line.lstrip().startswith("#"):
            command = line.split("#", 1)[0].strip()
            background = command.endswith("&")
            if background:
                command = command[:-1].strip()
            command = re.sub(r"\s--port[ =]\d+", "", command)
            yield "\n".join(before), command, background
            before = []
        else:
            before.append(line)
    if before:
        yield "\n".join(before), None, False


def run_script(lang: str, code: str, cwd: Path, env: dict[str, str], timeout: float,
               scripts: Path) -> tuple[bool, str]:  # fmt: skip
    """Runs one block's code; (ok, what it said when it failed)."""
    scripts.mkdir(parents=True, exist_ok=True)
    fd, name = tempfile.mkstemp(dir=scripts, suffix=".py" if lang in PYTHON_LANGS else ".sh")
    with os.fdopen(fd, "w") as f:
        if lang not in PYTHON_LANGS:
            f.write(CURL_FAILS)
        f.write(code + "\n")
    if lang in PYTHON_LANGS:
        command = [sys.executable, "-"]
    else:
        command = ["bash", "-e", "-o", "pipefail", name]
    with open(name) as stdin:
        proc = subprocess.Popen(
            command,
            cwd=cwd,
            env=env,
            stdin=stdin if lang in PYTHON_LANGS else subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
        try:
            out, _ = proc.communicate(timeout=timeout)
            timed_out = False
        except subprocess.TimeoutExpired:
            timed_out = True
            _kill_group(proc.pid)
            out, _ = proc.communicate()
        finally:
            _kill_group(proc.pid)  # whatever the block left running in the background
    text = out.decode(errors="replace")
    if timed_out:
        return False, f"timed out after {timeout:.0f} s\n{text[-3000:]}"
    if proc.returncode != 0:
        return False, f"exit status {proc.returncode}\n{text[-3000:]}"
    return True, ""


def _kill_group(pid: int) -> None:
    """The block's own process group (it was started in a session of its own)."""
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(pid, signal.SIGKILL)


class _PageRun:
    """The state one page's blocks share: its scratch copy, its server, its python chain."""

    def __init__(self, scratch: Path, work: Path) -> None:
        self.scratch = scratch
        self.work = work
        self.server: Server | None = None
        self.previous_python: str | None = None

    def start_server(self, command: str) -> Server:
        self.stop_server()
        self.server = Server(self.scratch, command, self.work)
        return self.server

    def stop_server(self) -> None:
        if self.server is not None:
            self.server.stop()
            self.server = None

    def code_of(self, block: Block) -> tuple[str, str]:
        """(language to run it in, code): a console block's commands, a python block after
        the one it continues."""
        code = block.code
        if block.lang in PYTHON_LANGS:
            if block.continues:
                if self.previous_python is None:
                    raise RuntimeError("`continues`, but no python block before it on the page")
                code = self.previous_python + "\n" + code
            self.previous_python = code
            return "python", code
        if block.lang == "console" and block.twin is None:
            code = _console_commands(code)
        return "bash", code

    def script(self, lang: str, code: str, block: Block) -> tuple[bool, str]:
        server = self.server
        ok, message = run_script(lang, substitute(code, server), self.scratch,
                                 block_env(server.url if server else None), block.timeout,
                                 self.work)  # fmt: skip
        if not ok and server is not None:
            message += f"\n--- server log ({server.command}) ---\n{server.tail(1500)}"
        return ok, message

    def run(self, block: Block) -> tuple[bool, str]:
        lang, code = self.code_of(block)
        if block.serves:  # its own `spectator serve` lines become the page's server
            for script, command, background in _serve_commands(code):
                if script.strip():
                    ok, message = self.script(lang, script, block)
                    if not ok:
                        return ok, message
                if command is not None:
                    self.start_server(command)
                    if not background:
                        self.stop_server()
            return True, ""
        if block.needs_server():
            wanted = "spectator serve" + (f" {block.serve_args}" if block.serve_args else "")
            if self.server is None or (
                block.serve_args is not None and self.server.command != wanted
            ):
                self.start_server(wanted)
        # A server the page started stays up for the blocks after, as for a reader.
        return self.script(lang, code, block)


def run_page(page: str, root: Path = ROOT, keep: bool = False,
             log: object = None) -> PageResult:  # fmt: skip
    """Runs one page's blocks, in order, in a scratch copy of ``root``."""
    started = time.monotonic()
    result = PageResult(page)
    try:
        blocks = parse_page(page, root)
    except DocExampleError as exc:
        result.errors.append(str(exc))
        return result
    result.output_only = sum(b.kind == "output" for b in blocks)
    runnable = [b for b in blocks if b.kind != "output"]
    if not runnable:
        result.seconds = time.monotonic() - started
        return result
    before = git_status(root) if tree_check_enabled() else ""
    scratch = make_scratch(root)
    work = Path(tempfile.mkdtemp(prefix="spectator-docs-work-"))
    state = _PageRun(scratch, work)
    try:
        for block in runnable:
            t0 = time.monotonic()
            try:
                ok, message = state.run(block)
            except Exception as exc:  # a server that would not start, a bad chain
                ok, message = False, f"{type(exc).__name__}: {exc}"
            outcome = Outcome(block, ok, time.monotonic() - t0, message)
            result.outcomes.append(outcome)
            _log(log, outcome)
    finally:
        state.stop_server()
        changed = [line for line in git_status(scratch).splitlines() if not line.startswith("??")]
        if changed:
            result.errors.append(
                f"{page}: blocks changed or deleted committed files (examples must write to "
                "temporary or user-chosen places): " + ", ".join(changed)
            )
        after = git_status(root) if tree_check_enabled() else ""
        if after != before:
            result.errors.append(
                f"{page}: `git status` of {root} changed while its blocks ran:\n"
                f"before:\n{before}\nafter:\n{after}\n(SPECTATOR_DOCS_TREE_CHECK=0 turns this "
                "check off in a tree that others edit meanwhile)"
            )
        if keep:
            print(f"  kept {scratch} and {work}", file=log or sys.stderr)  # type: ignore[call-overload]
        else:
            shutil.rmtree(scratch, ignore_errors=True)
            shutil.rmtree(work, ignore_errors=True)
        result.seconds = time.monotonic() - started
    return result


def _log(log: object, outcome: Outcome) -> None:
    if log is None:
        return
    block = outcome.block
    status = "ok" if outcome.ok else "FAILED"
    form = " (cut-down)" if block.kind == "quick" else ""
    print(f"  {block.where} {block.lang}{form}: {status} in {outcome.seconds:.1f} s",
          file=log, flush=True)  # type: ignore[call-overload]  # fmt: skip


def failure_report(result: PageResult) -> str:
    parts = list(result.errors)
    for o in result.outcomes:
        if not o.ok:
            form = "its cut-down twin" if o.block.kind == "quick" else "the block as written"
            parts.append(f"{o.block.where} ({o.block.lang}, {form}) failed: {o.message}")
    return "\n\n".join(parts)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description="Run the fenced code blocks of README.md and docs/**/*.md."
    )
    parser.add_argument("pages", nargs="*", help="pages to run (default: all)")
    parser.add_argument("--list", action="store_true", help="list the blocks, run nothing")
    parser.add_argument("--keep", action="store_true", help="keep the scratch copies")
    args = parser.parse_args(argv)
    chosen = args.pages or pages()
    if args.list:
        bad = 0
        for page in chosen:
            try:
                blocks = parse_page(page)
            except DocExampleError as exc:
                print(f"{page}: ERROR {exc}")
                bad += 1
                continue
            kinds = {k: sum(b.kind == k for b in blocks) for k in ("run", "quick", "output")}
            print(f"{page}: {kinds['run']} run as written, {kinds['quick']} cut-down, "
                  f"{kinds['output']} output-only")  # fmt: skip
            for b in blocks:
                extra = " +server" if b.kind != "output" and b.needs_server() else ""
                print(f"  {b.line:5d} {b.lang or '-':8s} {b.kind}{extra}")
        return 1 if bad else 0
    t0 = time.monotonic()
    failed = 0
    results = []
    for page in chosen:
        print(f"{page}:", flush=True)
        result = run_page(page, keep=args.keep, log=sys.stdout)
        results.append(result)
        if not result.ok:
            failed += 1
            print(failure_report(result), flush=True)
    print()
    for result in results:
        print(("ok     " if result.ok else "FAILED ") + result.summary())
    print(f"{len(results)} pages, {failed} failed, {time.monotonic() - t0:.0f} s")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())

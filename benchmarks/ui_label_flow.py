"""The page's labelling flow in a real browser: from a label's key press to the next episode
drawn, on the 2D tasks (issue 23's target: p50 under 300 ms).

Run: ``python -m benchmarks.ui_label_flow`` (about a minute and a half; needs Debian's
``chromium`` and the ``playwright`` package, the ``dev`` extra); ``--quick`` labels fewer
episodes and writes nothing. Writes the ``ui_label_flow`` section of docs/benchmarks.md.

A real ``spectator serve`` serves each 2D task's shipped CSC model and five-member ensemble
(:class:`UIDemo`, in a temporary folder, with a temporary label store holding the first 200
episodes of ``data/<task>.npz``, or random walks where the dataset has not been generated:
``spectator data generate <task>``). A headless chromium opens ``/ui#/label`` for each task
and each kind of label, and labels the queue of ``GET /v1/queries`` with the keyboard: a
return (its digits and Enter: the oracle's return, as a labeller who knew it would), a rating
(``1``–``3``) or a preference (``a``/``b``/``t``), as fast as the page takes them. Each label
is timed by the page itself, from the key press's event time to the frame after the next
proposal is drawn (the ``spectator:label-to-drawn`` performance measure of the page's
``label.js``): the label's POST, the next episode's GET when it was not prefetched, and
drawing its map and features.
"""

from __future__ import annotations

import argparse
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import httpx
import numpy as np

from benchmarks.report import machine_line, markdown_table, write_section

__all__ = ["NAV_TASKS", "UIDemo", "main", "measure"]

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "models" / "checkpoints"
CHROMIUM = os.environ.get("SPECTATOR_CHROMIUM", "/usr/bin/chromium")
NAV_TASKS = ("timer", "moving", "key", "charger")
KINDS = ("return", "rating", "preference")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def task_episodes(task: str, n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """``n`` episodes of ``task`` (N, T, 2) and their oracle returns (N,): the first of
    ``data/<task>.npz``, or random walks from the spawn boxes when it is missing."""
    path = ROOT / "data" / f"{task}.npz"
    if path.is_file():
        data = np.load(path)
        return data["observations"][:n].astype(np.float32), data["returns"][:n]
    from spectator.tasks import make_oracle, nav_transition, sample_spawn

    rng = np.random.default_rng(seed)
    pos = sample_spawn(rng, n)
    steps = []
    for _ in range(100):
        steps.append(pos)
        pos = nav_transition(pos, rng.integers(0, 5, n), rng.normal(0, 0.02, (n, 2)))
    observations = np.stack(steps, 1).astype(np.float32)  # N,T,2
    returns = make_oracle(task).run_batch(observations).returns
    return observations, returns


@dataclass
class UIDemo:
    """A ``spectator serve`` of ``models`` (names under models/checkpoints/) over a fresh
    label store holding ``episodes`` per task (``returns``: their oracle returns by id);
    with ``token``, the server's one API token. ``url`` once started."""

    models: tuple[str, ...]
    episodes: int = 200
    token: str | None = None
    url: str = ""
    returns: dict[str, float] | None = None

    @contextmanager
    def running(self) -> Iterator[UIDemo]:
        with tempfile.TemporaryDirectory(prefix="spectator-ui-") as tmp:
            root = Path(tmp)
            for name in self.models:
                shutil.copytree(SHIPPED / name, root / "models" / name)
            port = _free_port()
            env = {k: v for k, v in os.environ.items() if not k.startswith("SPECTATOR_")}
            env.update(
                SPECTATOR_MODELS_DIR=str(root / "models"),
                SPECTATOR_LABEL_STORE=f"sqlite:///{root / 'labels.sqlite'}",
                SPECTATOR_POLL_INTERVAL_S="0",
            )
            if self.token:
                env["SPECTATOR_API_TOKENS"] = self.token
            cmd = [sys.executable, "-m", "spectator.cli", "serve", "--port", str(port)]
            with (root / "server.log").open("wb") as log:
                proc = subprocess.Popen(
                    cmd, cwd=ROOT, env=env, stdout=log, stderr=subprocess.STDOUT,
                    start_new_session=True,
                )  # fmt: skip
            try:
                self.url = f"http://127.0.0.1:{port}"
                self._wait(proc, root / "server.log")
                self._store_episodes()
                yield self
            finally:
                if proc.poll() is None:
                    os.killpg(proc.pid, signal.SIGTERM)  # the group our child leads
                    proc.wait(15)

    def _wait(self, proc: subprocess.Popen[bytes], log: Path) -> None:
        deadline = time.monotonic() + 90
        while time.monotonic() < deadline:
            if proc.poll() is not None:
                raise RuntimeError(f"spectator serve exited:\n{log.read_text()[-2000:]}")
            try:
                if httpx.get(f"{self.url}/readyz", timeout=1).status_code == 200:
                    return
            except httpx.TransportError:
                pass
            time.sleep(0.1)
        raise RuntimeError(f"spectator serve not ready after 90 s:\n{log.read_text()[-2000:]}")

    def _store_episodes(self) -> None:
        self.returns = {}
        for task in sorted({name.split("-", 1)[0] for name in self.models}):
            observations, returns = task_episodes(task, self.episodes)
            items = []
            for i, (obs, ret) in enumerate(zip(observations, returns, strict=True)):
                episode_id = f"{task}-{i:04d}"
                items.append({"task": task, "episode_id": episode_id, "observations": obs.tolist(),
                              "source": "dataset"})  # fmt: skip
                self.returns[episode_id] = float(ret)
            headers = {"Authorization": f"Bearer {self.token}"} if self.token else {}
            answer = httpx.post(
                f"{self.url}/v1/episodes", json={"episodes": items}, headers=headers, timeout=60
            )
            answer.raise_for_status()


def _label_queue(
    page: Any, url: str, task: str, kind: str, n: int, returns: dict[str, float]
) -> None:
    """Labels ``n`` proposals of ``task``'s ``kind`` queue with the keyboard."""
    page.goto(f"{url}/ui#/label?task={task}&kind={kind}")
    plot = "[data-testid=label-plot]"
    page.wait_for_selector(f"{plot}[data-drawn]:not([data-drawn=''])")
    rng = np.random.default_rng(len(task) + len(kind))
    for _ in range(n):
        shown = str(page.get_attribute(plot, "data-drawn"))
        if kind == "return":
            page.keyboard.type(f"{returns[shown]:.4g}")
            page.keyboard.press("Enter")
        elif kind == "rating":
            page.keyboard.press(str(int(rng.integers(1, 4))))
        else:
            page.keyboard.press(str(rng.choice(["a", "b", "t"])))
        page.wait_for_selector(f"{plot}[data-drawn]:not([data-drawn='{shown}'])")


def measure(quick: bool = False) -> dict[str, dict[str, list[float]]]:
    """task → kind → the key-press-to-next-episode-drawn times (ms)."""
    from playwright.sync_api import sync_playwright

    n = 5 if quick else 20
    models = tuple(
        m for t in NAV_TASKS for m in (f"{t}-csc", f"{t}-ens-csc") if (SHIPPED / m).is_dir()
    )
    out: dict[str, dict[str, list[float]]] = {}
    with UIDemo(models).running() as demo, sync_playwright() as p:
        assert demo.returns is not None
        browser = p.chromium.launch(executable_path=CHROMIUM, args=["--no-sandbox"])
        errors: list[str] = []
        for task in NAV_TASKS:
            out[task] = {}
            for kind in KINDS:
                page = browser.new_page(viewport={"width": 1280, "height": 900})
                page.on("pageerror", lambda exc: errors.append(str(exc)))
                page.set_default_timeout(30_000)
                _label_queue(page, demo.url, task, kind, n, demo.returns)
                times = page.evaluate(
                    "performance.getEntriesByName('spectator:label-to-drawn').map(e => e.duration)"
                )
                out[task][kind] = [float(t) for t in times]
                page.close()
                print(f"{task} {kind}: p50 {np.median(times):.1f} ms over {len(times)}", flush=True)
        browser.close()
        if errors:
            raise RuntimeError(f"the page threw: {errors}")
    return out


def _stats(times: list[float]) -> list[str]:
    a = np.asarray(times)
    return [
        f"{np.percentile(a, 50):.0f}",
        f"{np.percentile(a, 90):.0f}",
        f"{a.max():.0f}",
        str(len(a)),
    ]


def report(results: dict[str, dict[str, list[float]]], load: tuple[float, float, float]) -> str:
    rows = []
    for task, kinds in results.items():
        for kind, times in kinds.items():
            rows.append([task, kind, *_stats(times)])
    every = [t for kinds in results.values() for times in kinds.values() for t in times]
    per_task = {
        task: float(np.median([t for ts in k.values() for t in ts])) for task, k in results.items()
    }
    worst = max(per_task.values())
    rows.append(["all", "all", *_stats(every)])
    table = markdown_table(["task", "label", "p50 (ms)", "p90 (ms)", "max (ms)", "labels"], rows)
    verdict = "met" if worst < 300 else "missed"
    timed = min(len(times) for kinds in results.values() for times in kinds.values())
    return (
        "## The page's labelling flow (`python -m benchmarks.ui_label_flow`)\n\n"
        f"{machine_line(load)}\n\n"
        "From a label's key press to the next proposal drawn, in a headless chromium on the "
        "page at `/ui` against a real `spectator serve` (each 2D task's shipped CSC model and "
        "five-member ensemble; 200 stored episodes per task, the queue from `GET /v1/queries` "
        "by the ensemble's disagreement). Timed by the page (`performance.measure` "
        "`spectator:label-to-drawn`: the key's event time to the frame after the next episode's "
        "map and features are drawn), so the POST of the label, the next episode's GET when "
        "it was not prefetched yet, and the drawing, but not the queue's query, asked once "
        f"per queue. Labels as fast as the page takes them: {timed + 1} a queue, of which "
        f"{timed} are timed (the last one leaves nothing to draw).\n\n"
        f"{table}\n"
        f"Target: p50 under 300 ms on every 2D task: {verdict} (the slowest task's p50 "
        f"{worst:.0f} ms).\n"
    )


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="5 labels a queue; no write")
    args = parser.parse_args(argv)
    if not Path(CHROMIUM).is_file():
        raise SystemExit(f"no chromium at {CHROMIUM}: apt-get install chromium chromium-driver")
    load = os.getloadavg()
    body = report(measure(quick=args.quick), load)
    print(body)
    if not args.quick:
        write_section("ui_label_flow", body)
        print("wrote docs/benchmarks.md; reproduce with: python -m benchmarks.ui_label_flow")


if __name__ == "__main__":
    main()

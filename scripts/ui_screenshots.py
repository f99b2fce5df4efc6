#!/usr/bin/env python
"""Screenshots of each view of the page at /ui, for docs/guide/ui.md.

Usage (from the repository root, in the project's environment with the ``dev`` extra and
Debian's chromium)::

    python scripts/ui_screenshots.py                 # writes docs/guide/ui-*.png
    python scripts/ui_screenshots.py --out /tmp/ui   # somewhere else
    python scripts/ui_screenshots.py --views loop    # only docs/guide/ui-loop.png
    python scripts/ui_screenshots.py --views loop --loop data/online_loop/key/return/s00

Serves the shipped Key and Charger models (CSC and five-member ensembles, Charger's ensemble
in its two versions) with a fresh label store holding the first 200 episodes of
``data/key.npz`` and ``data/charger.npz`` (random walks where the datasets have not been
generated), labels a few of them through the page's own keyboard flow, then photographs the
models, episodes (two versions compared), labelling (a preference), probe and login views in
a headless chromium. The loop view is photographed on a second server, ``spectator serve
--loop DIR``: of a loop's folder given with ``--loop`` (a finished ``spectator loop``, read
only), else of a synthetic one written by :func:`synthetic_loop` (a Key loop of 40,000 steps
with return labels, drawn from a fixed seed, so the picture is the same from any clone). The
PNGs are reduced to 128 colours, which keeps each small.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # benchmarks/ (not installed): the demo server it shares

from benchmarks.ui_label_flow import CHROMIUM, UIDemo  # noqa: E402

#: Every picture the script takes (``--views``): the four data views, the help, the login
#: and the loop view.
PICTURES = ("models", "episodes", "label", "probe", "help", "login", "loop")

VIEWS = {
    "models": "#/models?model=charger-ens-csc",
    "episodes": "#/episodes?task=charger&episode=charger-0007&model=charger-ens-csc&a=2&b=1",
    "label": "#/label?task=key&kind=preference",
    "probe": "#/probe?model=key-ens-csc",
}
DRAWN = {
    "models": "[data-testid=model-detail]",
    "episodes": "[data-testid=episode-plot][data-drawn]",
    "label": "[data-testid=label-plot][data-drawn]:not([data-drawn=''])",
    "probe": "[data-testid=probe][data-drawn]",
}


def _small_png(path: Path) -> None:
    from PIL import Image

    with Image.open(path) as image:
        reduced = image.convert("RGB").quantize(colors=128, method=Image.Quantize.MEDIANCUT)
    reduced.save(path, optimize=True)


def shoot(out: Path, views: tuple[str, ...] = PICTURES, loop: Path | None = None) -> list[Path]:
    """Takes the pictures ``views`` into ``out``; the loop view of ``loop`` (else of a
    synthetic loop)."""
    written = []
    if set(views) & {"models", "episodes", "label", "probe", "help"}:
        written += _data_views(out, views)
    if "login" in views:
        written.append(_login(out))
    if "loop" in views:
        written.append(_loop_view(out, loop))
    for path in written:
        _small_png(path)
    return written


def _data_views(out: Path, views: tuple[str, ...]) -> list[Path]:
    from playwright.sync_api import sync_playwright

    models = ("key-csc", "key-ens-csc", "charger-csc", "charger-ens-csc")
    written = []
    with UIDemo(models).running() as demo, sync_playwright() as p:
        assert demo.returns is not None
        browser = p.chromium.launch(executable_path=CHROMIUM, args=["--no-sandbox"])
        page = browser.new_page(viewport={"width": 1240, "height": 860})
        page.set_default_timeout(30_000)
        errors: list[str] = []
        page.on("pageerror", lambda exc: errors.append(str(exc)))
        # A few labels first, so that the counts, the queue and the stored answers show some.
        page.goto(f"{demo.url}/ui#/label?task=key&kind=return")
        for _ in range(3):
            page.wait_for_selector(DRAWN["label"])
            shown = str(page.get_attribute("[data-testid=label-plot]", "data-drawn"))
            page.keyboard.type(f"{demo.returns[shown]:.3g}")
            page.keyboard.press("Enter")
            page.wait_for_selector(f"[data-stored='{shown}']")
        for view, fragment in VIEWS.items():
            if view not in views:
                continue
            page.goto(f"{demo.url}/ui{fragment}")
            page.wait_for_selector(DRAWN[view])
            if view == "label":
                page.keyboard.press("b")  # one preference stored, the next pair drawn
                page.wait_for_selector("[data-stored]")
                page.wait_for_selector(DRAWN[view])
            if view == "episodes":
                for _ in range(60):
                    page.keyboard.press("ArrowRight")
            path = out / f"ui-{view}.png"
            page.screenshot(path=str(path), full_page=True)
            written.append(path)
        if "help" in views:
            page.goto(f"{demo.url}/ui#/models")
            page.wait_for_selector("[data-testid=models]")
            page.keyboard.press("?")
            path = out / "ui-help.png"
            page.locator("dialog#help").screenshot(path=str(path))
            written.append(path)
        browser.close()
        if errors:
            raise RuntimeError(f"the page threw: {errors}")
    return written


def _login(out: Path) -> Path:
    """The login, as a server with tokens shows it."""
    from playwright.sync_api import sync_playwright

    demo = UIDemo(("key-csc",), episodes=1, token="screenshot-token-0123456789")
    with demo.running(), sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=["--no-sandbox"])
        page = browser.new_page(viewport={"width": 1240, "height": 520})
        page.goto(f"{demo.url}/ui")
        page.wait_for_selector("#login:not([hidden])")
        path = out / "ui-login.png"
        page.screenshot(path=str(path))
        browser.close()
    return path


def _gate(
    bags: int, current: float | None, candidate: float, version: int | None
) -> dict[str, Any]:
    """The gate's figures as the retrain reports them (docs/guide/loop.md, "The status file")."""
    return {
        "bags": bags,
        "candidate": round(candidate, 4),
        "current": None if current is None else round(current, 4),
        "current_version": version,
        "metric": "label_test_return_mse",
        "passed": current is None or candidate <= current,
        "split": "bags of the labels' test split (sha256(episode_id) 80/10/10)",
        "threshold": None if current is None else round(current, 4),
        "tolerance": 0.0,
    }


def synthetic_loop(folder: Path, seed: int = 0) -> Path:
    """Writes a finished loop's files into ``folder``, as ``spectator loop --task key`` with
    return labels would (the study's rate: an episode of 100 steps, a round of up to 25
    labels every 1,000 steps, a retrain every 100 labels, 40,000 steps): the agent finds
    the key, then the treasure, more often once v2 is served; v2's first candidate is
    refused by the gate. Every number is drawn from ``seed``."""
    import numpy as np

    rng = np.random.default_rng(seed)
    folder.mkdir(parents=True, exist_ok=True)
    t = 1797480000.0
    config = {
        "task": "key", "kind": "return", "labeller": "oracle", "arch": "csc", "algo": "dqn",
        "budget": 1000, "env_steps": 40000, "label_every": 1000, "labels_per_round": 25,
        "retrain_every": 100, "loop_id": "key-return-demo", "seed": seed, "n_envs": 1,
    }  # fmt: skip
    events: list[dict[str, Any]] = [{"event": "start", "env_steps": 0, "time": t, "config": config}]
    episodes: list[dict[str, Any]] = []
    labels, version, returns = 0, None, []
    # Each retrain's test bags and candidate's error: the second one is worse than v1, refused.
    retrains = {10001: (5, 0.70), 20001: (16, 0.78), 30001: (21, 0.31), 40000: (29, 0.27)}
    current: float | None = None
    for steps in range(1, 40001):
        t += 0.004
        if steps % 100 == 0:  # an episode ends
            skill = 0.04 + (0.25 if version else 0.0) + (0.45 if version and version >= 2 else 0.0)
            found = rng.random() < skill * min(1.0, 0.5 + steps / 40000)
            ret = float(rng.uniform(4, 15)) if found else float(rng.random() < 0.05)
            served = 0.0 if version is None else ret * (0.55 + 0.15 * version) + rng.normal(0, 0.6)
            returns.append(ret)
            episodes.append(
                {"episode_id": f"loop-key-return-demo-s1-{len(episodes):06d}", "version": version,
                 "steps": 100, "served_return": round(served, 6), "env_return": round(ret, 6),
                 "env_steps": steps, "stored": True}
            )  # fmt: skip
        if steps % 1000 == 1:
            asked = min(25, len(episodes) - labels)
            labels += asked
            events.append(
                {"event": "labels", "env_steps": steps, "time": round(t, 3), "labels": labels,
                 "budget": 1000, "asked": asked, "answered": asked, "declined": 0, "sent": asked,
                 "unavailable": None, "version": version, "episodes": len(episodes),
                 "mean_env_return": round(float(np.mean(returns[-20:])), 4) if returns else None}
            )  # fmt: skip
        if steps in retrains:
            bags, cand = retrains[steps]
            gate = _gate(bags, current, cand, version)
            seconds = round(float(rng.uniform(10, 24)), 1)
            events.append(
                {
                    "event": "retrain-started",
                    "env_steps": steps,
                    "time": round(t, 3),
                    "labels": labels,
                    "current_version": version,
                }
            )
            t += seconds
            passed = gate["passed"]
            new = (version or 0) + 1 if passed else None
            events.append(
                {"event": "retrain", "env_steps": steps, "time": round(t, 3), "labels": labels,
                 "status": "published" if passed else "refused", "version": new, "gate": gate,
                 "message": None, "seconds": seconds}
            )  # fmt: skip
            if passed:
                version, current = new, cand
                events.append(
                    {"event": "version", "env_steps": steps, "time": round(t + 0.01, 3),
                     "version": version, "labels": labels, "at_env_steps": steps, "gate": gate,
                     "seconds": seconds}
                )  # fmt: skip
                events.append(
                    {"event": "relabel", "env_steps": steps, "time": round(t + 0.1, 3),
                     "version": version, "episodes": len(episodes),
                     "transitions": 100 * len(episodes), "requests": 1, "seconds": 0.1,
                     "reward_change": round(float(rng.uniform(0.001, 0.01)), 6),
                     "hidden_change": round(float(rng.uniform(0.05, 0.15)), 6)}
                )  # fmt: skip
        if steps % 5000 == 0:
            events.append(
                {"event": "checkpoint", "env_steps": steps, "time": round(t, 3), "labels": labels}
            )
    events.append(
        {"event": "done", "env_steps": 40000, "time": round(t + 1, 3), "labels": labels,
         "versions": [1, 2, 3], "episodes": len(episodes),
         "mean_env_return": round(float(np.mean(returns[-20:])), 4)}
    )  # fmt: skip
    with (folder / "status.jsonl").open("w") as out:
        out.writelines(json.dumps(e, sort_keys=True) + "\n" for e in events)
    with (folder / "episodes.jsonl").open("w") as out:
        out.writelines(json.dumps(e) + "\n" for e in episodes)
    state = {"format": 1, "config": config, "loop_id": "key-return-demo", "env_steps": 40000}
    (folder / "state.json").write_text(json.dumps(state, indent=1, sort_keys=True))
    return folder


@contextmanager
def _loop_server(loop: Path) -> Iterator[str]:
    """``spectator serve --loop LOOP`` (no models, a fresh label store) on a free port; its
    address. Stopped by its PID, which leads its process group."""
    with tempfile.TemporaryDirectory(prefix="spectator-ui-loop-") as tmp:
        root = Path(tmp)
        (root / "models").mkdir()
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            port = int(s.getsockname()[1])
        env = {k: v for k, v in os.environ.items() if not k.startswith("SPECTATOR_")}
        env.update(
            SPECTATOR_MODELS_DIR=str(root / "models"),
            SPECTATOR_LABEL_STORE=f"sqlite:///{root / 'labels.sqlite'}",
            SPECTATOR_POLL_INTERVAL_S="0",
        )
        cmd = [sys.executable, "-m", "spectator.cli", "serve", "--port", str(port)]
        with (root / "server.log").open("wb") as log:
            proc = subprocess.Popen(
                [*cmd, "--loop", str(loop.absolute())], cwd=ROOT, env=env, stdout=log,
                stderr=subprocess.STDOUT, start_new_session=True,
            )  # fmt: skip
        url = f"http://127.0.0.1:{port}"
        try:
            import httpx

            deadline = time.monotonic() + 300
            while True:
                if proc.poll() is not None or time.monotonic() > deadline:
                    raise RuntimeError(f"spectator serve: {(root / 'server.log').read_text()}")
                try:
                    if httpx.get(f"{url}/readyz", timeout=1).status_code == 200:
                        break
                except httpx.TransportError:
                    pass
                time.sleep(0.2)
            yield url
        finally:
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGTERM)
                proc.wait(15)


def _loop_view(out: Path, loop: Path | None) -> Path:
    """The loop view of ``loop``, else of :func:`synthetic_loop`'s."""
    from playwright.sync_api import sync_playwright

    with tempfile.TemporaryDirectory(prefix="spectator-loop-") as tmp:
        folder = loop if loop is not None else synthetic_loop(Path(tmp) / "key-return-demo")
        with _loop_server(folder) as url, sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=["--no-sandbox"])
            page = browser.new_page(viewport={"width": 1240, "height": 860})
            page.set_default_timeout(30_000)
            errors: list[str] = []
            page.on("pageerror", lambda exc: errors.append(str(exc)))
            page.goto(f"{url}/ui#/loops")
            page.wait_for_selector("[data-testid=loop][data-drawn]")
            path = out / "ui-loop.png"
            page.screenshot(path=str(path), full_page=True)
            browser.close()
            if errors:
                raise RuntimeError(f"the page threw: {errors}")
    return path


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--out", type=Path, default=ROOT / "docs" / "guide", help="folder for the PNGs"
    )
    parser.add_argument(
        "--views",
        nargs="+",
        choices=PICTURES,
        default=list(PICTURES),
        help="the pictures to take (default: all)",
    )
    parser.add_argument(
        "--loop",
        type=Path,
        help="a loop's folder (spectator loop --dir, finished) for the loop view, read only "
        "(default: a synthetic Key loop from a fixed seed)",
    )
    args = parser.parse_args(argv)
    if not Path(CHROMIUM).is_file():
        raise SystemExit(f"no chromium at {CHROMIUM}: apt-get install chromium chromium-driver")
    if args.loop is not None and not (args.loop / "status.jsonl").is_file():
        raise SystemExit(f"{args.loop} has no status.jsonl: give a folder of spectator loop --dir")
    args.out.mkdir(parents=True, exist_ok=True)
    for path in shoot(args.out, tuple(args.views), args.loop):
        print(f"wrote {path} ({path.stat().st_size // 1024} KiB)")


if __name__ == "__main__":
    main()

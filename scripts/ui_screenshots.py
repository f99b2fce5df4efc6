#!/usr/bin/env python
"""Screenshots of each view of the page at /ui, for docs/guide/ui.md.

Usage (from the repository root, in the project's environment with the ``dev`` extra and
Debian's chromium)::

    python scripts/ui_screenshots.py                 # writes docs/guide/ui-*.png
    python scripts/ui_screenshots.py --out /tmp/ui   # somewhere else

Serves the shipped Key and Charger models (CSC and five-member ensembles, Charger's ensemble
in its two versions) with a fresh label store holding the first 200 episodes of
``data/key.npz`` and ``data/charger.npz`` (random walks where the datasets have not been
generated), labels a few of them through the page's own keyboard flow, then photographs the
models, episodes (two versions compared), labelling (a preference), probe and login views in
a headless chromium. The PNGs are reduced to 128 colours, which keeps each small.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # benchmarks/ (not installed): the demo server it shares

from benchmarks.ui_label_flow import CHROMIUM, UIDemo  # noqa: E402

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


def shoot(out: Path) -> list[Path]:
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
        page.goto(f"{demo.url}/ui#/models")
        page.wait_for_selector("[data-testid=models]")
        page.keyboard.press("?")
        path = out / "ui-help.png"
        page.locator("dialog#help").screenshot(path=str(path))
        written.append(path)
        browser.close()
        if errors:
            raise RuntimeError(f"the page threw: {errors}")
    written.append(_login(out))
    for path in written:
        _small_png(path)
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


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--out", type=Path, default=ROOT / "docs" / "guide", help="folder for the PNGs"
    )
    args = parser.parse_args(argv)
    if not Path(CHROMIUM).is_file():
        raise SystemExit(f"no chromium at {CHROMIUM}: apt-get install chromium chromium-driver")
    args.out.mkdir(parents=True, exist_ok=True)
    for path in shoot(args.out):
        print(f"wrote {path} ({path.stat().st_size // 1024} KiB)")


if __name__ == "__main__":
    main()

"""The page's fixtures: test models, a real ``spectator serve`` with a token over a
temporary label store holding Key episodes and showing a loop's folder, and a headless
chromium.

Browser tests skip where chromium or Playwright is missing, and fail instead under
``SPECTATOR_REQUIRE_SERVICES=1`` (CI). A page that throws, or logs an error to its console,
fails the test that opened it.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from ui_helpers import (
    AUTH,
    TOKEN,
    PageErrors,
    UIServer,
    chromium_or_skip,
    key_episodes,
    make_models,
    seed_episodes,
    write_loop,
)


@pytest.fixture(scope="session")
def ui_models(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_models(tmp_path_factory.mktemp("ui-models"))


@pytest.fixture(scope="session")
def episodes() -> list[tuple[np.ndarray, float]]:
    return key_episodes(24, seed=5)


@pytest.fixture(scope="session")
def loop_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A loop's folder part way (:func:`ui_helpers.write_loop`), which the server shows."""
    folder = tmp_path_factory.mktemp("ui-loop") / "key-test"
    write_loop(folder)
    return folder


@pytest.fixture(scope="session")
def server(
    tmp_path_factory: pytest.TempPathFactory, ui_models: Path, episodes: Any, loop_dir: Path
) -> Iterator[UIServer]:
    """A server with a token that every /v1 call needs (SPECTATOR_AUTH_SCOPE=all), its label
    store holding the Key episodes key-0000 …, showing the loop of ``loop_dir`` (``--loop``).
    One server for every browser test: a start costs seconds of CPU (torch's import); the
    page without tokens is the same page less its login (``GET /ui/session`` answers
    ``tokens: false``: test_ui_endpoints.py)."""
    root = tmp_path_factory.mktemp("ui-server")
    labels = f"sqlite:///{root / 'labels.sqlite'}"
    server = UIServer(
        ui_models, labels, root / "server.log", args=("--loop", str(loop_dir)),
        api_tokens=TOKEN, auth_scope="all",
    )  # fmt: skip
    try:
        server.wait_ready(timeout=180)  # seconds of CPU, minutes of a machine busy elsewhere
        seed_episodes(server.url, episodes, AUTH)
        yield server
    finally:
        server.stop()


@pytest.fixture(scope="module")
def browser() -> Iterator[Any]:
    """Chromium under Playwright's sync API, one a test module: while it is open, the
    worker's main thread has Playwright's event loop running, and a later test of another
    module that runs a loop of its own there (tests/service/test_fast_steps.py) fails with
    "Cannot run the event loop while another loop is running" (seen when `--dist worksteal`
    ran such a test after a browser test on one worker)."""
    executable = chromium_or_skip()
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=executable, args=["--no-sandbox"])
        yield browser
        browser.close()


@pytest.fixture
def page_errors() -> PageErrors:
    return PageErrors()


def _page(browser: Any, errors: PageErrors, token: str | None) -> Iterator[Any]:
    context = browser.new_context(viewport={"width": 1280, "height": 900})
    if token is not None:  # as the login leaves it: in this tab's sessionStorage
        context.add_init_script(f"sessionStorage.setItem('spectator-token', {token!r})")
    page = context.new_page()
    page.set_default_timeout(15_000)
    errors.watch(page)
    yield page
    context.close()
    if errors:
        pytest.fail("the page reported errors:\n" + "\n".join(errors))


@pytest.fixture
def page(browser: Any, page_errors: PageErrors) -> Iterator[Any]:
    """A fresh browser context and page, logged in (the token in its sessionStorage); fails
    the test when a script of the page threw or logged an error it did not expect."""
    yield from _page(browser, page_errors, TOKEN)


@pytest.fixture
def anonymous_page(browser: Any, page_errors: PageErrors) -> Iterator[Any]:
    """:func:`page` before anyone logged in."""
    yield from _page(browser, page_errors, None)

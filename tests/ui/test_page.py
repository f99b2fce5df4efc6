"""The page at /ui in a real headless chromium against a real ``spectator serve`` with a
token that every /v1 call needs: an episode viewed and scrubbed, three episodes labelled with
the keyboard (a return, a rating, a preference) and found in the label store, resubmission
stored once, the models and probe views drawn, and the login (refused without a token, works
after it, the token never in a URL). The other tests start logged in (``page``)."""

from __future__ import annotations

import re
from typing import Any

import pytest
from ui_helpers import AUTH, TOKEN, PageErrors, UIServer

from spectator.labelstore import (
    make_reader_engine,
    read_task_labels,
    read_task_preferences,
    read_task_ratings,
)

# The browser first: without chromium every test here skips before a server is started.
pytestmark = pytest.mark.usefixtures("browser")


def drawn(page: Any, testid: str, other_than: str = "") -> str:
    """Waits for the view's plot to show an episode (or pair), ``other_than`` one; which."""
    page.wait_for_selector(
        f"[data-testid={testid}][data-drawn]:not([data-drawn='']):not([data-drawn='{other_than}'])"
    )
    return str(page.get_attribute(f"[data-testid={testid}]", "data-drawn"))


def test_an_episode_is_drawn_on_its_map_and_scrubbed_with_the_keys(
    server: UIServer, page: Any
) -> None:
    page.goto(f"{server.url}/ui#/episodes?task=key&episode=key-0003&model=key-csc&a=2&b=3")
    assert drawn(page, "episode-plot") == "key-0003"
    plot = page.locator("[data-testid=episode-plot]")
    # The map with the key and treasure zones, and the agent on it.
    assert plot.locator("[data-testid=map] rect.zone-key").count() == 1
    assert plot.locator("[data-testid=map] rect.zone-treasure").count() == 1
    readout = page.locator("[data-testid=readout]")
    assert readout.inner_text().startswith("step 0 of 100")
    # Both versions' rewards and hidden states, compared.
    assert "key-csc@2: reward" in readout.inner_text()
    assert "key-csc@3: reward" in readout.inner_text()
    agent = plot.locator("circle.agent")
    before = agent.get_attribute("cx"), agent.get_attribute("cy")
    for _ in range(3):
        page.keyboard.press("ArrowRight")
    page.keyboard.press("Shift+ArrowRight")
    assert readout.inner_text().startswith("step 13 of 100")
    assert page.locator("[data-testid=scrub]").input_value() == "13"
    assert (agent.get_attribute("cx"), agent.get_attribute("cy")) != before
    page.keyboard.press("End")
    assert readout.inner_text().startswith("step 99 of 100")
    page.keyboard.press("]")  # the next (older) episode
    assert drawn(page, "episode-plot", other_than="key-0003") == "key-0002"


def test_an_ensemble_is_drawn_with_its_band(server: UIServer, page: Any) -> None:
    page.goto(f"{server.url}/ui#/episodes?task=key&episode=key-0001&model=key-ens-csc")
    drawn(page, "episode-plot")
    assert page.locator("[data-testid=episode-plot] path.band").count() == 1
    assert re.search(
        r"key-ens-csc@1: reward -?[\d.e-]+ ± ", page.inner_text("[data-testid=readout]")
    )


def _label(page: Any, url: str, kind: str, keys: str) -> tuple[str, str]:
    """Opens the queue of ``kind``, presses ``keys`` on the first proposal; (the proposal,
    the stored answer shown)."""
    page.goto(f"{url}/ui#/label?task=key&kind={kind}")
    shown = drawn(page, "label-plot")
    for key in keys:
        page.keyboard.press(key)
    stored = page.locator(f"[data-stored='{shown}']")
    stored.wait_for()
    return shown, stored.inner_text()


def test_three_episodes_labelled_with_the_keyboard_are_in_the_store(
    server: UIServer, page: Any
) -> None:
    returned, answer = _label(page, server.url, "return", [*"1.25", "Enter"])
    assert answer.startswith("stored /v1/labels") and '"return":1.25' in answer
    drawn(page, "label-plot", other_than=returned)  # the next proposal
    rated, answer = _label(page, server.url, "rating", ["3"])
    assert answer.startswith("stored /v1/ratings") and '"rating":"good"' in answer
    pair, answer = _label(page, server.url, "preference", ["a"])
    assert answer.startswith("stored /v1/preferences") and '"preferred":"a"' in answer

    engine = make_reader_engine(server.labels)
    try:
        returns = {x.episode_id: x for x in read_task_labels(engine, "key")}
        ratings = {x.episode_id: x for x in read_task_ratings(engine, "key")}
        preferences = read_task_preferences(engine, "key")
    finally:
        engine.dispose()
    assert returns[returned].return_value == 1.25 and returns[returned].source == "ui"
    assert ratings[rated].rating == 2 and ratings[rated].source == "ui"  # good: index 2
    [preference] = [p for p in preferences if f"{p.a}|{p.b}" == pair]
    assert preference.preferred == "a" and preference.source == "ui"


def test_a_resubmitted_label_is_stored_once(server: UIServer, page: Any) -> None:
    page.goto(f"{server.url}/ui#/label?task=key&kind=rating")
    first = drawn(page, "label-plot")
    page.keyboard.press("1")
    page.locator(f"[data-stored='{first}']").wait_for()
    page.locator(f"[data-testid=queue] li[data-key='{first}']").click()  # back to it
    assert drawn(page, "label-plot") == first
    page.keyboard.press("1")
    # The first answer is already on the page: wait for the second one to be drawn.
    page.locator(f"[data-stored='{first}']").nth(1).wait_for()
    assert page.locator(f"[data-stored='{first}']").count() == 2
    again = page.locator(f"[data-stored='{first}']").first  # the newest answer is on top
    assert (
        again.inner_text().startswith("already stored") and '"duplicate":true' in again.inner_text()
    )
    engine = make_reader_engine(server.labels)
    try:
        assert [r.episode_id for r in read_task_ratings(engine, "key")].count(first) == 1
    finally:
        engine.dispose()


def test_the_help_lists_the_shortcuts(server: UIServer, page: Any) -> None:
    page.goto(f"{server.url}/ui#/models")
    page.locator("[data-testid=models]").wait_for()
    page.keyboard.press("?")
    help_text = page.locator("dialog#help").inner_text()
    assert "prefer the left (A)" in help_text and "one step back" in help_text
    page.keyboard.press("Escape")
    assert not page.locator("dialog#help").is_visible()


def test_the_models_and_probe_views(server: UIServer, page: Any) -> None:
    page.goto(f"{server.url}/ui#/models")
    models = page.locator("[data-testid=models]")
    models.wait_for()
    assert "ensemble of 5" in models.locator("tr[data-model=key-ens-csc]").inner_text()
    assert "2, 3 (latest 3)" in models.locator("tr[data-model=key-csc]").inner_text()
    key = page.locator("[data-testid=tasks] tr[data-task=key]").inner_text()
    assert "24" in key and "key-csc" in key  # the stored episodes, the served models
    models.locator("tr[data-model=key-csc] button").click()
    assert "content hash" in page.locator("[data-testid=model-detail]").inner_text()

    page.keyboard.press("p")  # the probe view, of the default model
    assert drawn(page, "probe") == "key-csc@3"
    page.goto(f"{server.url}/ui#/probe?model=key-ens-csc")
    assert drawn(page, "probe", other_than="key-csc@3") == "key-ens-csc@1"
    probe = page.locator("[data-testid=probe]")
    text = probe.inner_text()
    assert "without key" in text and "with key" in text and "Members' spread" in text
    assert probe.locator("svg rect").count() > 4 * 41 * 41  # two contexts, mean and spread


def test_a_drawing_overtaken_by_a_newer_one_draws_nowhere(server: UIServer, page: Any) -> None:
    """A view still finishing when the page has moved on (its model list answered last) neither
    draws over the newer view nor rewrites its URL."""
    held: list[Any] = []

    def models(route: Any) -> None:
        if not held and "probe" in page.url and "model=" not in page.url:
            held.append(route)  # the first drawing's list waits ...
            return
        route.continue_()
        while held:  # ... until the newer drawing's has gone out
            held.pop().continue_()

    page.goto(f"{server.url}/ui#/models")
    page.locator("[data-testid=models]").wait_for()
    page.route("**/v1/models", models)
    page.keyboard.press("p")  # #/probe: the default model, key-csc
    page.wait_for_function("location.hash === '#/probe'")
    page.evaluate("location.hash = '#/probe?model=key-ens-csc'")
    assert drawn(page, "probe") == "key-ens-csc@1"
    page.wait_for_timeout(500)  # time for the overtaken drawing to finish, had it anywhere to
    assert drawn(page, "probe") == "key-ens-csc@1"
    assert page.locator("[data-testid=probe]").count() == 1
    assert "model=key-ens-csc" in page.url


def test_the_page_refuses_until_login_and_keeps_the_token_out_of_urls(
    server: UIServer, anonymous_page: Any, page_errors: PageErrors
) -> None:
    page = anonymous_page
    page_errors.expect("status of 401")  # the refusals the browser logs
    urls: list[str] = []
    auth: list[str] = []
    page.on("request", lambda r: urls.append(r.url))
    page.on(
        "request",
        lambda r: auth.append(r.headers.get("authorization", "")) if "/v1/" in r.url else None,
    )
    page.goto(f"{server.url}/ui#/models")
    page.locator("#login").wait_for()
    assert page.locator("#main").inner_text() == ""
    assert not [u for u in urls if "/v1/" in u]  # no data asked for
    page.fill("#token", "not-the-token-at-all")
    page.keyboard.press("Enter")
    page.locator("#login-error:has-text('not accepted')").wait_for()
    assert not [u for u in urls if "/v1/" in u]

    page.fill("#token", TOKEN)
    page.keyboard.press("Enter")
    page.locator("[data-testid=models]").wait_for()
    assert page.locator("#login").is_hidden()
    assert page.evaluate("sessionStorage.getItem('spectator-token')") == TOKEN
    # Labelling works with the token; and the token is in no URL the page asked for.
    _, answer = _label(page, server.url, "return", [*"2", "Enter"])
    assert '"return":2,' in answer
    assert TOKEN not in page.url and not [u for u in urls if TOKEN in u]
    assert auth and all(a == f"Bearer {TOKEN}" for a in auth)
    page.locator("#logout").click()
    page.locator("#login").wait_for()
    assert page.evaluate("sessionStorage.getItem('spectator-token')") is None


def test_a_task_without_a_map_or_an_ensemble_is_labelled_from_a_random_queue(
    server: UIServer, page: Any
) -> None:
    import httpx

    cart = {"name": "cart", "obs_dim": 14}
    httpx.post(f"{server.url}/v1/tasks", json=cart, headers=AUTH).raise_for_status()
    episodes = [
        {
            "task": "cart",
            "episode_id": f"cart-{i}",
            "observations": [[i + k / 10] * 14 for k in range(5)],
        }
        for i in range(3)
    ]
    httpx.post(
        f"{server.url}/v1/episodes", json={"episodes": episodes}, headers=AUTH
    ).raise_for_status()
    page.goto(f"{server.url}/ui#/label?task=cart&kind=rating")
    shown = drawn(page, "label-plot")
    assert "drawn at random (no ensemble of cart is served)" in page.inner_text(
        "[data-testid=queue] >> xpath=.."
    )
    plot = page.locator("[data-testid=label-plot]")
    assert plot.locator("[data-testid=map]").count() == 0  # features only
    assert "the first 12 of 14" in plot.inner_text()
    page.keyboard.press("1")
    assert '"rating":"bad"' in page.locator(f"[data-stored='{shown}']").inner_text()

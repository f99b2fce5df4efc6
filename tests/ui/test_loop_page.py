"""The page's loop view in a real headless chromium against the ``spectator serve --loop``
of conftest.py, whose loop folder is part way (:func:`ui_helpers.write_loop`): the header,
both charts (their series and a marker per version), the versions and retrains with the
gate's figures, what the loop appends drawn at the next refresh, the polling stopped once
the loop is done and once the view is left, and the view of a server without loops. The
page's timers run on Playwright's clock (``page.clock``), moved on by hand: no test waits
for a refresh in real time."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest
from ui_helpers import UIServer, write_loop

# The browser first: without chromium every test here skips before a server is started.
pytestmark = pytest.mark.usefixtures("browser")

REFRESH_MS = 5000  # loops.js


def _refresh(page: Any, times: int = 1) -> None:
    """Moves the page's clock on by ``times`` refresh periods (each timer due fires)."""
    for _ in range(times):
        page.clock.fast_forward(REFRESH_MS + 100)


def _written(folder: Path) -> dict[str, Any]:
    """What the loop's files hold, as a reader that skips a torn line counts it."""
    events = []
    for line in (folder / "status.jsonl").read_text().splitlines():
        try:
            events.append(json.loads(line))
        except ValueError:
            continue
    kinds = [e["event"] for e in events]
    return {
        "rounds": kinds.count("labels"),
        "versions": [e["version"] for e in events if e["event"] == "version"],
        "retrains": [e["status"] for e in events if e["event"] == "retrain"],
        "episodes": len((folder / "episodes.jsonl").read_text().splitlines()),
    }


def _points(d: str | None) -> int:
    assert d is not None
    return d.count("M") + d.count("L") + d.count("H")


def _append(path: Path, *records: dict[str, Any], prefix: str = "") -> None:
    with path.open("a") as out:
        out.write(prefix + "".join(json.dumps(r) + "\n" for r in records))


def _loop_requests(page: Any) -> list[str]:
    seen: list[str] = []
    page.on("request", lambda r: seen.append(r.url) if "/v1/loops/" in r.url else None)
    return seen


def test_the_loop_view_draws_the_loop_and_follows_it(
    server: UIServer, page: Any, loop_dir: Path
) -> None:
    written = _written(loop_dir)
    assert written == {
        "rounds": 5,
        "versions": [1, 2],
        "retrains": ["published", "published", "refused"],
        "episodes": 25,
    }
    requests = _loop_requests(page)
    page.clock.install()
    try:
        page.goto(f"{server.url}/ui#/loops")
        page.locator("[data-testid=loop][data-drawn=key-test]").wait_for()
        assert page.url.endswith("#/loops?loop=key-test")
        header = page.locator("[data-testid=loop-header]")
        text = header.inner_text()
        assert header.get_attribute("data-status") == "running" and "running" in text
        for part in ("task key", "kind return", "labeller oracle", "2,501 / 3,000", "25 / 60"):
            assert part in text, part
        assert "versions v1, v2" in text

        labels = page.locator("[data-testid=loop-labels]")
        assert labels.locator("path.series").count() == 1
        assert _points(labels.locator("path.series").get_attribute("d")) == written["rounds"]
        assert labels.locator("g.version-marker").count() == len(written["versions"])
        assert "budget 60" in labels.inner_text()
        returns = page.locator("[data-testid=loop-returns]")
        keys = ["env_return", "served_return", "env_return_mean", "served_return_mean"]
        for key in keys:
            d = returns.locator(f"path[data-series={key}]").get_attribute("d")
            assert _points(d) == written["episodes"], key
        markers = returns.locator("g.version-marker")
        assert [markers.nth(i).get_attribute("data-label") for i in range(markers.count())] == [
            "v1",
            "v2",
        ]

        versions = page.locator("[data-testid=loop-versions]")
        assert versions.locator("tbody tr").count() == len(written["versions"])
        heads = versions.locator("thead").inner_text()
        for figure in ("metric", "bags", "current", "candidate", "threshold", "passed"):
            assert figure in heads, figure
        v2 = versions.locator("tr[data-version='2']").inner_text()
        assert "label_test_return_mse" in v2 and "0.4" in v2 and "relabelled 2000" in v2
        assert "sha256(episode_id) 80/10/10" in page.locator("[data-testid=loop]").inner_text()
        retrains = page.locator("[data-testid=loop-retrains] tbody tr")
        assert retrains.count() == len(written["retrains"])
        assert page.locator("[data-testid=loop-retrains] tr[data-status=refused]").count() == 1

        # The loop goes on: the torn line finished, v3 published, one more episode.
        _append(
            loop_dir / "status.jsonl",
            {"event": "version", "env_steps": 3001, "version": 3, "labels": 30,
             "at_env_steps": 3001, "gate": {"metric": "label_test_return_mse", "passed": True,
                                             "candidate": 0.3, "current": 0.4}},
            prefix='01, "labels": 30, "time": 1797482030.0}\n',
        )  # fmt: skip
        episode = {"env_steps": 2600, "env_return": 1.0, "served_return": 0.9, "version": 3}
        _append(loop_dir / "episodes.jsonl", episode)
        _refresh(page)
        page.locator("[data-testid=loop][data-episodes='26']").wait_for()
        assert page.locator("[data-testid=loop]").get_attribute("data-rounds") == "6"
        assert versions.locator("tbody tr").count() == 3
        assert returns.locator("g.version-marker").count() == 3
        assert "versions v1, v2, v3" in header.inner_text()

        # Done: the view says so and asks no more.
        _append(
            loop_dir / "status.jsonl",
            {"event": "done", "env_steps": 3001, "time": 1797482040.0, "labels": 30,
             "versions": [1, 2, 3], "episodes": 26, "mean_env_return": 0.5},
        )  # fmt: skip
        _refresh(page)
        page.locator("[data-testid=loop][data-status=finished]").wait_for()
        assert "done at 3k steps: 30 labels, 26 episodes" in page.inner_text(
            "[data-testid=loop-done]"
        )
        asked = len(requests)
        _refresh(page, 3)
        page.wait_for_timeout(500)  # real time, for a request that would be on its way
        assert len(requests) == asked
    finally:
        write_loop(loop_dir)  # as it was, for another test (or a rerun)


def test_leaving_the_view_stops_its_refresh(server: UIServer, page: Any) -> None:
    requests = _loop_requests(page)
    page.clock.install()
    page.goto(f"{server.url}/ui#/loops/key-test")  # the same as #/loops?loop=key-test
    page.locator("[data-testid=loop][data-drawn=key-test]").wait_for()
    assert page.url.endswith("#/loops?loop=key-test")
    with page.expect_request(lambda r: "/v1/loops/key-test" in r.url):
        _refresh(page)  # open, it refreshes
    page.keyboard.press("m")
    page.locator("[data-testid=models]").wait_for()
    asked = len(requests)
    _refresh(page, 3)
    page.wait_for_timeout(500)
    assert len(requests) == asked
    page.keyboard.press("o")  # and back
    page.locator("[data-testid=loop][data-drawn=key-test]").wait_for()


def test_without_loops_the_view_says_how_to_get_one(server: UIServer, page: Any) -> None:
    page.route("**/v1/loops", lambda route: route.fulfill(json={"loops": []}))
    page.goto(f"{server.url}/ui#/loops")
    empty = page.locator("[data-testid=no-loops]")
    empty.wait_for()
    assert "spectator serve --loop DIR" in empty.inner_text()
    assert "spectator loop" in empty.inner_text()

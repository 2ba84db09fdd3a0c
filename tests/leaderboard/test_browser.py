"""The HTML leaderboard in headless Chromium: it loads, sorts, shows both sections, and a name
holding HTML or script is shown as text and never runs.

Needs Debian's ``chromium`` and ``chromium-driver`` (CI installs them) and the ``selenium``
package; skipped with the reason when any is missing. Override the binaries with ``CHROMIUM``
and ``CHROMEDRIVER``.
"""

from __future__ import annotations

import copy
import os
import shutil
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from lb_helpers import write_json

from agl_bench.data.manifest import Manifest
from agl_bench.leaderboard.board import read_board
from agl_bench.leaderboard.html import render_html
from agl_bench.leaderboard.submit import submit
from agl_bench.leaderboard.views import build_view
from agl_bench.score.results import rescore

INJECTION = '<img src=x onerror="window.__pwned=1"><script>window.__pwned=1</script>'
CHROMIUM_FLAGS = (
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
)


def _binary(env: str, *names: str) -> str | None:
    if os.environ.get(env):
        return os.environ[env] if Path(os.environ[env]).exists() else None
    for name in names:
        found = shutil.which(name) or (
            f"/usr/bin/{name}" if Path(f"/usr/bin/{name}").exists() else None
        )
        if found:
            return found
    return None


@pytest.fixture(scope="module")
def driver(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Any]:
    webdriver = pytest.importorskip("selenium.webdriver", reason="selenium is not installed")
    from selenium.webdriver.chrome.service import Service

    chromium = _binary("CHROMIUM", "chromium", "chromium-browser")
    chromedriver = _binary("CHROMEDRIVER", "chromedriver")
    if chromium is None or chromedriver is None:
        pytest.skip(
            "headless Chromium is not installed (apt-get install -y chromium chromium-driver); "
            f"found chromium={chromium}, chromedriver={chromedriver}"
        )
    options = webdriver.ChromeOptions()
    options.binary_location = chromium
    for flag in CHROMIUM_FLAGS:
        options.add_argument(flag)
    options.add_argument(f"--user-data-dir={tmp_path_factory.mktemp('chromium-profile')}")
    options.add_argument("--window-size=1280,1000")
    options.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    browser = webdriver.Chrome(service=Service(chromedriver), options=options)
    browser.set_page_load_timeout(30)
    try:
        yield browser
    finally:
        browser.quit()


@pytest.fixture()
def page(
    tmp_path: Path, board: Path, lb_manifest: Manifest, docs: dict[str, dict[str, Any]]
) -> Path:
    """A page with three verified runs (one agent named with markup), the oracle, the reported
    rows, and an entry of a hand-edited board whose display name is the injection string."""
    names = {"random0": "alpha", "random10": "beta", "random20": "gamma"}
    for key, name in names.items():
        submit(
            write_json(tmp_path / f"{key}.json", docs[key]), board, name=name, manifest=lb_manifest
        )
    # Another result than alpha's (its first trial alone: the same records would be a duplicate).
    hostile = docs["random0"]
    hostile["protocol"].update(trials=1, seeds=[0])
    hostile["episodes"] = [rec for rec in hostile["episodes"] if rec["trial"] == 0]
    hostile["metrics"] = rescore(hostile)
    hostile["agent"]["name"] = (
        INJECTION  # accepted: display names are checked, agent names shown escaped
    )
    hostile_results = write_json(tmp_path / "hostile.json", hostile)
    submit(hostile_results, board, name="hostile-agent", manifest=lb_manifest)
    submit(write_json(tmp_path / "o.json", docs["oracle"]), board, manifest=lb_manifest)
    doc = read_board(board)
    forged = copy.deepcopy(next(e for e in doc["entries"] if e["name"] == "beta"))
    forged.update(id="v-" + "e" * 16, name=INJECTION, results_sha256="e" * 64, sr=0.5)
    doc["entries"].append(forged)
    out = tmp_path / "leaderboard.html"
    out.write_text(render_html(build_view(doc)), encoding="utf-8")
    return out


def _click(driver: Any, element: Any) -> None:
    """Scroll the element into view first, as a person would (wide boards scroll sideways)."""
    driver.execute_script(
        "arguments[0].scrollIntoView({block: 'center', inline: 'center'})", element
    )
    element.click()


def _open(driver: Any, path: Path) -> None:
    from selenium.webdriver.support.ui import WebDriverWait

    driver.get(path.resolve().as_uri())
    WebDriverWait(driver, 10).until(
        lambda d: d.execute_script("return document.documentElement.dataset.ready") == "1"
    )


def _names(table: Any) -> list[str]:
    from selenium.webdriver.common.by import By

    return [td.text for td in table.find_elements(By.CSS_SELECTOR, "tbody td.name")]


def _srs(table: Any) -> list[float]:
    from selenium.webdriver.common.by import By

    headers = [th.get_attribute("data-key") for th in table.find_elements(By.CSS_SELECTOR, "th")]
    col = headers.index("sr")
    rows = table.find_elements(By.CSS_SELECTOR, "tbody tr")
    return [float(r.find_elements(By.TAG_NAME, "td")[col].text.split()[0]) for r in rows]


def test_page_loads_sorts_shows_sections_and_injection_is_inert(driver: Any, page: Path) -> None:
    from selenium.webdriver.common.by import By

    _open(driver, page)
    assert driver.title == "agl-bench leaderboard"

    verified = driver.find_element(By.ID, "section-verified")
    reported = driver.find_element(By.ID, "section-reported")
    privileged = driver.find_element(By.ID, "section-privileged")
    for section in (verified, reported, privileged):
        assert section.is_displayed()
    assert "GOMAA-Geo" in reported.text and "GOMAA-Geo" not in verified.text
    assert "oracle" in privileged.text
    badges = verified.find_elements(By.CSS_SELECTOR, "tbody td span.tier")
    assert badges and {b.text for b in badges} == {"self-reported"}  # plain submits: one tier
    assert len(reported.find_elements(By.CSS_SELECTOR, "table.board")) == 8
    assert len(driver.find_elements(By.CSS_SELECTOR, ".plot svg polyline")) >= 28

    table = verified.find_element(By.CSS_SELECTOR, "table.board")
    start = _srs(table)
    assert start == sorted(start, reverse=True)  # ranked: best first
    sr_header = table.find_element(By.CSS_SELECTOR, 'th[data-key="sr"]')
    _click(driver, sr_header.find_element(By.TAG_NAME, "button"))
    assert sr_header.get_attribute("aria-sort") == "ascending"
    assert _srs(table) == sorted(start)
    _click(driver, sr_header.find_element(By.TAG_NAME, "button"))
    assert sr_header.get_attribute("aria-sort") == "descending"
    assert _srs(table) == sorted(start, reverse=True)
    name_header = table.find_element(By.CSS_SELECTOR, 'th[data-key="name"] button')
    _click(driver, name_header)
    names = _names(table)
    assert names == sorted(names, key=str.lower)

    # The injection: shown as text (as display name and as agent name), never run.
    assert INJECTION in names
    agents = [td.text for td in table.find_elements(By.CSS_SELECTOR, "tbody td")]
    assert agents.count(INJECTION) >= 2
    assert driver.execute_script("return typeof window.__pwned") == "undefined"
    assert driver.find_elements(By.TAG_NAME, "img") == []
    assert len(driver.find_elements(By.TAG_NAME, "script")) == 2
    errors = [m for m in driver.get_log("browser") if m["level"] == "SEVERE"]
    assert errors == []


def test_a_search_track_page_shows_bins_and_pooled_references(
    driver: Any, tmp_path: Path, board: Path, lb_manifest: Manifest, docs: dict[str, dict[str, Any]]
) -> None:
    from selenium.webdriver.common.by import By

    from agl_bench.data.manifest import load_manifest
    from agl_bench.dataset_builders.synthetic import SyntheticBuilder
    from agl_bench.leaderboard.submit import register_manifest
    from agl_bench.run.runner import run_agent

    builder = SyntheticBuilder(
        track="search", grid=8, n_train=1, n_val=1, n_test=3, cell_px=16, workers=1, version=9
    )
    search = load_manifest(builder.build(tmp_path / "m", progress=False)[0])
    register_manifest(search, board)
    doc = dict(run_agent("random", search, trials=1))
    submit(write_json(tmp_path / "s.json", doc), board, name="searcher", manifest=search)
    submit(write_json(tmp_path / "p.json", docs["random0"]), board, manifest=lb_manifest)
    out = tmp_path / "tracks.html"
    out.write_text(render_html(build_view(read_board(board))), encoding="utf-8")
    _open(driver, out)
    titles = [h.text for h in driver.find_elements(By.CSS_SELECTOR, "#section-verified h3")]
    assert any(t.endswith("search track v1") for t in titles)
    assert any(t.endswith("paper track v1") for t in titles)
    tracks = driver.find_elements(By.CSS_SELECTOR, "#section-verified div.track")
    searching = next(t for t in tracks if "search track" in t.text)
    keys = [th.get_attribute("data-key") for th in searching.find_elements(By.CSS_SELECTOR, "th")]
    assert {"c1-3", "c4-6", "c7-9", "c10-14"} <= set(keys)
    refs = searching.find_element(By.CSS_SELECTOR, "p.refs").text
    assert "0.2222 pooled" in refs and "0.1304 pooled" in refs
    assert searching.find_elements(By.CSS_SELECTOR, ".plot svg polyline")
    errors = [m for m in driver.get_log("browser") if m["level"] == "SEVERE"]
    assert errors == []

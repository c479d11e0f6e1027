"""The study's web site in a real browser: headless Chromium (Debian's chromium and
chromium-driver, driven through Selenium) opens every page from the file system; no page
logs a console error, every image and link resolves, and sorting reorders the table."""

from __future__ import annotations

import os
import shutil
from pathlib import Path
from urllib.parse import unquote, urlparse

import pytest

from benchmarks.report import main as report_main
from benchmarks.scripts.site_speed import CHROMIUM, DRIVER
from benchmarks.scripts.site_speed import browser as browser_at


@pytest.fixture(scope="module")
def browser(tmp_path_factory):
    if not (Path(CHROMIUM).is_file() and Path(DRIVER).is_file()):
        if os.environ.get("DZRULES_SKIP_BROWSER") == "1":
            pytest.skip("DZRULES_SKIP_BROWSER=1 and no Chromium")
        pytest.fail("the browser tests need Debian's Chromium: apt-get install -y chromium "
                    "chromium-driver (README, set-up); DZRULES_SKIP_BROWSER=1 skips them")
    driver = browser_at(str(tmp_path_factory.mktemp("chromium")))
    yield driver
    driver.quit()


@pytest.fixture(scope="module")
def site(tiny_study, tmp_path_factory):
    out = tmp_path_factory.mktemp("site-study") / "study"
    shutil.copytree(tiny_study, out, symlinks=True)
    assert report_main(["--html", str(out)]) == 0
    return out / "site"


def _pages(site: Path) -> list[Path]:
    return sorted(site.rglob("*.html"))


def test_the_study_run_writes_the_site(tiny_study):
    site = tiny_study / "site"
    assert (site / "index.html").is_file() and (site / "table.html").is_file()
    assert (site / "pairs" / "qtable--tree.html").is_file()
    text = (site / "index.html").read_text()
    for word in ("Verdict", "random", "nearest", "oracle", "best within 16 rules"):
        assert word in text


def test_every_page_loads_without_console_errors_and_resolves(browser, site):
    pages = _pages(site)
    assert len(pages) >= 2 + 8  # index, table and a page per (agent, extractor)
    for page in pages:
        browser.get(page.as_uri())
        errors = [e for e in browser.get_log("browser") if e["level"] == "SEVERE"]
        assert not errors, (page.name, errors)
        # Images load after the page on a busy machine: wait until each has finished, then
        # a broken one is one that finished without pixels.
        import time

        deadline = time.monotonic() + 20
        while browser.execute_script("return Array.from(document.images).some(i => !i.complete)"):
            assert time.monotonic() < deadline, (page.name, "images still loading after 20 s")
            time.sleep(0.1)
        broken = browser.execute_script(
            "return Array.from(document.images).filter(i => i.naturalWidth === 0)"
            ".map(i => i.src)")
        assert not broken, (page.name, broken)
        links = browser.execute_script("return Array.from(document.links).map(a => a.href)")
        for href in links:
            url = urlparse(href)
            assert url.scheme == "file", (page.name, href)  # nothing from the internet
            assert Path(unquote(url.path)).exists(), (page.name, href)


def test_sorting_reorders_the_table_and_filtering_hides_rows(browser, site):
    from selenium.webdriver.common.by import By

    browser.get((site / "table.html").as_uri())

    def column(index):
        return [row.find_elements(By.TAG_NAME, "td")[index].get_attribute("data-value")
                for row in browser.find_elements(By.CSS_SELECTOR, "#comparison tbody tr")
                if row.is_displayed()]

    heads = browser.find_elements(By.CSS_SELECTOR, "#comparison thead tr:last-child th")
    labels = [h.text for h in heads]
    rescue = labels.index("rescue")  # the agent's rescue, the first group's first column
    before = column(rescue)
    heads[rescue].click()
    desc = [float(x) for x in column(rescue)]
    assert desc == sorted(desc, reverse=True)
    heads[rescue].click()
    asc = [float(x) for x in column(rescue)]
    assert asc == sorted(asc) and len(asc) == len(before)
    box = browser.find_element(By.ID, "filter")
    box.send_keys("qtable")
    shown = browser.find_elements(By.CSS_SELECTOR, "#comparison tbody tr")
    visible = [r.text.split()[0] for r in shown if r.is_displayed()]
    assert visible and set(visible) == {"qtable"}


def test_the_best_rule_set_is_two_clicks_from_the_landing_page(browser, site):
    from selenium.webdriver.common.by import By

    browser.get((site / "index.html").as_uri())
    row = next(r for r in browser.find_elements(By.CSS_SELECTOR, "table.verdict tbody tr")
               if r.text.startswith("qtable"))
    best = [a for td in row.find_elements(By.TAG_NAME, "td")[7:]
            for a in td.find_elements(By.TAG_NAME, "a")]
    assert best, row.text
    best[-1].click()  # one click: the pair's page, at the seed holding that rule set
    assert "qtable +" in browser.find_element(By.TAG_NAME, "h1").text
    assert browser.find_elements(By.CSS_SELECTOR, "pre.rules")


def test_report_html_refuses_what_is_not_a_study(tmp_path, capsys):
    assert report_main(["--html", str(tmp_path)]) == 2
    assert "is not a study folder" in capsys.readouterr().err


def test_the_replay_steps_through_an_episode_with_the_rule_that_fires(browser, site):
    from selenium.webdriver.common.by import By

    browser.get((site / "pairs" / "qtable--tree.html").as_uri())
    where = browser.find_element(By.ID, "replay-where")
    assert where.text.startswith("step 0 of ")
    first = browser.find_element(By.ID, "replay-grid").text
    assert "A" in first and "agent: " in browser.find_element(By.ID, "replay-caption").text
    browser.find_element(By.ID, "replay-next").click()
    assert where.text.startswith("step 1 of ")
    assert "rule" in browser.find_element(By.ID, "replay-caption").text


def test_an_older_study_without_weighted_fidelity_still_gets_its_site(tiny_study, tmp_path):
    import json

    out = tmp_path / "old"
    shutil.copytree(tiny_study, out, symlinks=True)
    for metrics in out.glob("cells/*/*/*/seed*/metrics.json"):
        record = json.loads(metrics.read_text())
        record.pop("fidelity_weighted")
        metrics.write_text(json.dumps(record))
    assert report_main(["--html", str(out)]) == 0
    assert "Verdict" in (out / "site" / "index.html").read_text()

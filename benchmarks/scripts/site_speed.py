"""How fast a study's site renders: every page opened from the file system in headless Chromium
(Debian's chromium and chromium-driver), its load time read from the browser's navigation
timing (``loadEventEnd`` after navigation start: parsing, images and scripts included), plus
console errors; optionally a screenshot of the landing page.

    python -m benchmarks.scripts.site_speed results/thesis-v2 [--screenshot docs/site.png]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
from pathlib import Path

CHROMIUM, DRIVER = "/usr/bin/chromium", "/usr/bin/chromedriver"
FLAGS = ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         "--window-size=1400,1000")


def browser(user_dir: str):
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    options = webdriver.ChromeOptions()
    options.binary_location = CHROMIUM
    for flag in (*FLAGS, f"--user-data-dir={user_dir}"):
        options.add_argument(flag)
    options.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    return webdriver.Chrome(service=Service(DRIVER), options=options)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.scripts.site_speed",
                                 description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("study", help="study folder with a site/ (python -m benchmarks.report --html)")
    ap.add_argument("--screenshot", metavar="PNG", help="save the landing page here")
    args = ap.parse_args(argv)
    site = Path(args.study).resolve() / "site"
    pages = sorted(site.rglob("*.html"))
    if not pages:
        print(f"error: no pages under {site}; build them with python -m benchmarks.report "
              f"--html {args.study}", file=sys.stderr)
        return 2
    with tempfile.TemporaryDirectory() as user_dir:
        driver = browser(user_dir)
        try:
            times, errors = {}, 0
            for page in pages:
                driver.get(page.as_uri())
                times[page] = driver.execute_script(
                    "const t = performance.getEntriesByType('navigation')[0];"
                    "return t.loadEventEnd - t.startTime;") / 1000
                errors += sum(e["level"] == "SEVERE" for e in driver.get_log("browser"))
            if args.screenshot:
                driver.get((site / "index.html").as_uri())
                driver.save_screenshot(args.screenshot)
        finally:
            driver.quit()
    values = list(times.values())
    slowest = max(times, key=times.get)
    print(f"{len(pages)} pages of {site}: load median {statistics.median(values):.3f} s, "
          f"max {max(values):.3f} s ({slowest.relative_to(site)}), "
          f"{sum(v < 1 for v in values)} under 1 s; console errors: {errors}")
    if args.screenshot:
        print(f"screenshot: {args.screenshot}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

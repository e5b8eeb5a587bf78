"""``report.html`` (bench/html_report.py): self-contained, and it renders in a real headless browser."""

import base64
import re
import shutil

import pytest

from quad_gym.bench.html_report import markdown_to_html, write_html_report

# A 1x1 PNG (a real image: the browser test checks that every image decodes).
PNG = base64.b64decode("iVBORw0KGgoAAAANSUhEUgAAAAEAAAABCAYAAAAfFcSJAAAADUlEQVR42mP8z8DwHwAFBQIAX8jx0gAAAABJRU5E"
                       "rkJggg==")

MD = """# quad_gym benchmark

Command: `quad-gym bench`  
Some **bold** text and a | pipe.

## Results

| entrant | pos RMSE (m) |
|---|---|
| `agdi` | 0.021 [0.017, 0.028] |
| `pid` | 0.030 \\| x |

- **success**: no termination
- **effort**: mean

![pos RMSE](bars_position_rmse.png)

```
Aggregates over runs x episodes
agdi  1  4  0.02 [0.01, 0.03]
```
"""


def _folder(tmp_path, md=MD):
    (tmp_path / "report.md").write_text(md, encoding="utf-8")
    (tmp_path / "bars_position_rmse.png").write_bytes(PNG)
    return tmp_path


def test_page_has_the_tables_and_inlines_every_image(tmp_path):
    page = write_html_report(_folder(tmp_path)).read_text(encoding="utf-8")
    assert page.startswith("<!DOCTYPE html>")
    assert "<table><thead><tr><th>entrant</th><th>pos RMSE (m)</th></tr></thead>" in page
    assert "<td><code>agdi</code></td><td>0.021 [0.017, 0.028]</td>" in page
    assert "<td>0.030 | x</td>" in page  # an escaped pipe stays in its cell
    assert "<li><strong>success</strong>: no termination</li>" in page
    assert "<pre>Aggregates over runs x episodes\nagdi  1  4  0.02 [0.01, 0.03]</pre>" in page
    srcs = re.findall(r'src="([^"]*)"', page)
    assert srcs == ["data:image/png;base64," + base64.b64encode(PNG).decode()]
    assert "href=" not in page and "http" not in page  # loads nothing


def test_text_is_escaped():
    page = markdown_to_html("a <script>alert(1)</script> & b\n", ".")
    assert "<script>" not in page and "&lt;script&gt;" in page and "&amp; b" in page


def test_a_missing_image_is_an_error_naming_it(tmp_path):
    (tmp_path / "report.md").write_text("![x](nope.png)\n", encoding="utf-8")
    with pytest.raises(FileNotFoundError, match="nope.png"):
        write_html_report(tmp_path)
    assert not (tmp_path / "report.html").exists()


def _chromium():
    for name in ("chromium", "chromium-browser", "google-chrome"):
        if shutil.which(name):
            return shutil.which(name)
    return None


@pytest.mark.slow
def test_report_renders_in_headless_chromium_with_every_image_loaded(tmp_path):
    """The page a person opens: Chromium (Debian's chromium + chromium-driver, .ci/run installs them)
    renders it, every image decodes, and the console has no error."""
    webdriver = pytest.importorskip("selenium.webdriver")
    browser, driver_bin = _chromium(), shutil.which("chromedriver")
    assert browser and driver_bin, "install Chromium: apt-get install -y chromium chromium-driver"
    from quad_gym.bench.run import run_bench

    out = tmp_path / "bench"
    res = run_bench(out, scenarios=["hover_gusts", "waypoints"], controllers=["agdi", "pid"], shipped=False,
                    episodes=2, length_cap=1.0, workers=2, progress=False, log=lambda m: None)
    assert not res["errors"]
    from quad_gym.bench.plots import make_plots  # the helper process draws the same files, in the same order

    (tmp_path / "alone").mkdir()
    alone = make_plots(tmp_path / "alone", res["summary"], res["plan"], [], rows=res["rows"], workers=1,
                       aggregate=res["aggregate"])
    assert [f.name for f in res["plots"] if not f.name.startswith(("paths_", "error_"))] == [f.name for f in alone]
    assert {f.name for f in res["aggregate_plots"]} == {"profile_hover_gusts.png", "profile_waypoints.png"}
    page = out / "report.html"
    shown = len(re.findall(r"!\[[^\]]*\]\(", (out / "report.md").read_text(encoding="utf-8")))
    assert shown >= 10  # paths, errors, per-entrant bars, profiles
    opts = webdriver.ChromeOptions()
    opts.binary_location = browser
    for flag in ("--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--no-first-run",
                 f"--user-data-dir={tmp_path / 'profile'}"):
        opts.add_argument(flag)
    opts.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    from selenium.webdriver.chrome.service import Service

    driver = webdriver.Chrome(service=Service(driver_bin), options=opts)
    try:
        driver.get(page.resolve().as_uri())
        assert driver.title == "quad_gym benchmark"
        assert driver.find_element("tag name", "h1").text == "quad_gym benchmark"
        assert len(driver.find_elements("css selector", "table")) >= 4  # scenarios, entrants, one per scenario
        images = driver.execute_script(
            "return Array.from(document.images).map(i => [i.complete, i.naturalWidth > 100, i.src.slice(0, 22)]);")
        assert images == [[True, True, "data:image/png;base64,"]] * shown
        errors = [e for e in driver.get_log("browser") if e["level"] in ("SEVERE", "ERROR")]
        assert errors == []
    finally:
        driver.quit()

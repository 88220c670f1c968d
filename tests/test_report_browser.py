"""The HTML report opened in headless Chromium, offline: no script error, everything drawn.

The browser is Debian's ``chromium`` driven through its command line (``tests/browser.py``);
where none is installed every test here skips and says how to get one. Each page is read twice:
its DOM after its scripts ran (the report's own ``<pre id="errors">`` is filled by its
``window.onerror`` and ``unhandledrejection`` handlers, and the browser's console log is read as
well), and a screenshot, which must not be blank and must hold colour (the sphere, the plots).

The first tests open small pages written here, one that works and some that break in the ways
the checks must catch (a script that throws, a page that fetches, a blank page), so that a pass
of the report's tests means something. The report's tests then open real reports: a good
simulated array, a planar turn (most directions unseen), and the example flight's two compasses.
"""

from __future__ import annotations

import functools
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import browser

BROWSER = browser.find_chromium()
pytestmark = pytest.mark.skipif(BROWSER is None, reason=browser.HOW_TO_GET_ONE)

MIN_SPREAD = 0.02
"""Least standard deviation of a screenshot's grey levels (0 to 1) for it to count as not blank.

Measured at 1280 x 2000: a blank white page gives 0, three lines of black text 0.034, the small
drawn page below 0.08."""

MIN_COLOUR = 0.002
"""Least share of a screenshot's pixels in colour (``browser.colour_share``) for its sphere and
plots to count as drawn: 5,000 pixels, a tenth of a 250-pixel disc. Text alone gives 0; the
small page's disc of radius 150 px gives 0.028."""

FIELD_NT = 50_000.0
"""Field magnitude of the simulated recordings, nT (the paper's, §3)."""

NOISE_NT = 1.0
"""Noise per component of the planar turn, nT (as ``magalign simulate``'s default)."""

PLOT_IDS = ("figure3", "magnitude", "histograms")
"""Elements of the report that hold SVG plots."""

SECTION_IDS = ("verdict", "sphere", *PLOT_IDS, "numbers", "errors")
"""Every element the report promises."""


def _browser() -> str:
    assert BROWSER is not None  # the module is skipped otherwise
    return BROWSER


def _page(tmp_path: Path, name: str, script: str, body: str = "") -> Path:
    """A page shaped as the report is: error handlers first, a sphere canvas, ready when drawn.

    Ready is set by a timer, which the browser's virtual time runs before the DOM is read (an
    animation frame is not waited for: with ``--dump-dom`` it runs in about half the runs).
    """
    html = f"""<!DOCTYPE html>
<html><head><meta charset="utf-8"><title>{name}</title>
<script>
window.onerror = function (message) {{
  document.getElementById("errors").textContent += message + "\\n";
}};
window.addEventListener("unhandledrejection", function (event) {{
  document.getElementById("errors").textContent += "rejected: " + event.reason + "\\n";
}});
</script></head>
<body><h1 id="verdict">pass: every check met</h1>{body}
<canvas id="sphere" width="400" height="400"></canvas>
<pre id="errors"></pre>
<script>{script}</script></body></html>
"""
    path = tmp_path / f"{name}.html"
    path.write_text(html, encoding="utf-8")
    return path


_DRAW = """
var context = document.getElementById("sphere").getContext("2d");
context.fillStyle = "#3070b0";
context.beginPath(); context.arc(200, 200, 150, 0, 2 * Math.PI); context.fill();
setTimeout(function () { document.body.dataset.ready = "1"; }, 50);
"""


def _errors(page: browser.Page) -> str:
    element = page.element("errors")
    assert element is not None, "the page has no <pre id='errors'>"
    return element.text.strip()


# --- the checks themselves, on pages written here ---------------------------------------------


def test_a_working_page_passes_every_check(tmp_path):
    path = _page(tmp_path, "good", _DRAW)
    page = browser.load(path, _browser())
    assert _errors(page) == ""
    assert page.console_errors == []
    assert page.requests == []
    assert browser.body_attributes(page.dom).get("data-ready") == "1"
    sphere = page.element("sphere")
    assert sphere is not None
    assert sphere.tag == "canvas"
    png = tmp_path / "good.png"
    assert browser.screenshot(path, _browser(), png) == []
    assert browser.pixel_spread(png) > MIN_SPREAD
    assert browser.colour_share(png) > MIN_COLOUR


def test_a_script_that_throws_shows_in_errors_and_on_the_console(tmp_path):
    page = browser.load(_page(tmp_path, "throws", _DRAW + "undefinedFunction();"), _browser())
    assert "undefinedFunction" in _errors(page)
    assert any("undefinedFunction" in line for line in page.console_errors)


def test_a_rejected_promise_shows_in_errors(tmp_path):
    script = _DRAW + 'Promise.reject(new Error("no data"));'
    page = browser.load(_page(tmp_path, "rejects", script), _browser())
    assert "no data" in _errors(page)


def test_a_page_that_is_never_ready_is_seen(tmp_path):
    page = browser.load(_page(tmp_path, "late", "setTimeout(function () {}, 10);"), _browser())
    assert browser.body_attributes(page.dom).get("data-ready") != "1"


def test_a_page_that_fetches_is_caught_and_gets_nothing(tmp_path):
    script = (
        _DRAW + 'fetch("http://example.com/plotly.js").then(function () {'
        ' document.body.dataset.fetched = "1"; }).catch(function () {});'
    )
    body = '<img src="https://cdn.example.org/logo.png" alt="">'
    path = _page(tmp_path, "fetches", script, body)
    page = browser.load(path, _browser())
    assert any("example.com" in line for line in page.requests), page.requests
    assert any("cdn.example.org" in line for line in page.requests), page.requests
    assert "data-fetched" not in browser.body_attributes(page.dom)
    assert browser.external_references(page.dom) == ["https://cdn.example.org/logo.png"]


def test_a_blank_page_is_blank(tmp_path):
    path = tmp_path / "blank.html"
    path.write_text("<!DOCTYPE html><html><body></body></html>", encoding="utf-8")
    png = tmp_path / "blank.png"
    browser.screenshot(path, _browser(), png)
    assert browser.pixel_spread(png) < MIN_SPREAD
    assert browser.colour_share(png) < MIN_COLOUR


def test_a_page_of_text_alone_has_no_drawing(tmp_path):
    path = _page(tmp_path, "text", "", "<p>" + "words without a figure " * 40 + "</p>")
    png = tmp_path / "text.png"
    browser.screenshot(path, _browser(), png)
    assert browser.colour_share(png) < MIN_COLOUR


def test_an_element_is_read_with_its_text_and_inner_tags():
    dom = (
        '<div id="outer"><p id="figure3">residuals <svg><path d="M0 0"/><g><line/></g></svg>'
        "after</p><br></div>"
    )
    element = browser.find(dom, "figure3")
    assert element is not None
    assert element.tag == "p"
    assert element.text == "residuals after"
    assert element.inner_tags == ["svg", "path", "g", "line"]
    assert browser.find(dom, "missing") is None


# --- the report ---------------------------------------------------------------------------------


@functools.cache
def _report_missing() -> str | None:
    """Why the report cannot be made here, or None."""
    done = subprocess.run(
        [sys.executable, "-m", "magalign", "report", "--help"],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    return None if done.returncode == 0 else "this magalign has no `report` command yet"


def _magalign(*arguments: str | Path) -> None:
    done = subprocess.run(
        [sys.executable, "-m", "magalign", *map(str, arguments)],
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    assert done.returncode == 0, f"magalign {' '.join(map(str, arguments))}:\n{done.stderr}"


def _planar_turn(path: Path, seed: int) -> None:
    """Three sensors turned about their z axis only, the field 60° from it: a cone of directions.

    s2 and s3 are turned 0.5° and -0.8° about x from the reference s1, with seeded noise.
    """
    rng = np.random.default_rng(seed)
    turn = np.linspace(0.0, 4.0 * np.pi, 2000)
    tilt = np.deg2rad(60.0)
    field = FIELD_NT * np.stack(
        [
            np.sin(tilt) * np.cos(turn),
            np.sin(tilt) * np.sin(turn),
            np.full_like(turn, np.cos(tilt)),
        ],
        axis=1,
    )
    columns = [np.arange(turn.size) / 100.0]
    for angle in (0.0, 0.5, -0.8):
        c, s = np.cos(np.deg2rad(angle)), np.sin(np.deg2rad(angle))
        about_x = np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])
        readings = field @ about_x + rng.normal(0.0, NOISE_NT, field.shape)
        columns.extend(readings.T)
    header = "t," + ",".join(f"s{k}_{axis}" for k in (1, 2, 3) for axis in "xyz")
    np.savetxt(path, np.stack(columns, axis=1), delimiter=",", header=header, comments="")


BAD_SCALE = 1.3
"""Scale error of the bad sensor's x axis after its calibration (a gain that changed)."""

BAD_OFFSET_NT = 5000.0
"""Offset of the bad sensor's y axis after its calibration, nT (a magnetised part nearby)."""


def _one_bad_sensor(good: Path, path: Path) -> None:
    """The good array's recording with s3 changed since its calibration: x gain, y offset."""
    with open(good, encoding="utf-8") as file:
        header = file.readline().strip()
    table = np.loadtxt(good, delimiter=",", skiprows=1)
    names = header.split(",")
    table[:, names.index("s3_x")] *= BAD_SCALE
    table[:, names.index("s3_y")] += BAD_OFFSET_NT
    np.savetxt(path, table, delimiter=",", header=header, comments="")


@pytest.fixture(scope="module")
def reports(tmp_path_factory):
    """name -> report.html of a good simulated array, a planar turn, the same array with one bad
    sensor (all three against the good array's calibration) and the example flight."""
    missing = _report_missing()
    if missing:
        pytest.skip(missing)
    pytest.importorskip("pymavlink")
    folder = tmp_path_factory.mktemp("reports")
    array, calibration = folder / "array.csv", folder / "array.json"
    _magalign("simulate", "-o", array, "--sensors", "3", "--seed", "1", "--quiet")
    _magalign("fit", array, "--array", "-o", calibration, "--quiet")
    planar = folder / "planar.csv"
    _planar_turn(planar, seed=2)
    bad = folder / "bad.csv"
    _one_bad_sensor(array, bad)
    example = folder / "example"
    _magalign("example", example)
    flight, compasses = example / "flight.bin", folder / "compasses.json"
    _magalign("fit", flight, "--array", "-o", compasses, "--quiet")
    made = {}
    for name, data, cal in (
        ("array", array, calibration),
        ("planar", planar, calibration),
        ("bad", bad, calibration),
        ("flight", flight, compasses),
    ):
        made[name] = folder / f"{name}.html"
        _magalign("report", data, "-c", cal, "-o", made[name])
    return made


@pytest.fixture(scope="module")
def loaded(reports):
    """name -> the report as the browser left it."""
    return {name: browser.load(path, _browser()) for name, path in reports.items()}


NAMES = ("array", "planar", "bad", "flight")


@pytest.mark.parametrize("name", NAMES)
def test_the_report_runs_without_a_script_error(loaded, name):
    page = loaded[name]
    assert _errors(page) == ""
    assert page.console_errors == []
    assert browser.body_attributes(page.dom).get("data-ready") == "1"


@pytest.mark.parametrize("name", NAMES)
def test_the_report_fetches_nothing(loaded, name):
    page = loaded[name]
    assert page.requests == []
    assert browser.external_references(page.dom) == []


@pytest.mark.parametrize("name", NAMES)
def test_the_report_has_every_section_and_its_plots(loaded, name):
    page = loaded[name]
    for ident in SECTION_IDS:
        assert page.element(ident) is not None, f"{name}: no #{ident}"
    sphere = page.element("sphere")
    assert sphere is not None
    assert sphere.tag == "canvas" or "canvas" in sphere.inner_tags
    for ident in PLOT_IDS:
        element = page.element(ident)
        assert element is not None
        assert "svg" in (element.tag, *element.inner_tags), f"{name}: no SVG in #{ident}"


@pytest.mark.parametrize("name", NAMES)
def test_the_verdict_is_in_words(loaded, name):
    verdict = loaded[name].element("verdict")
    assert verdict is not None
    words = verdict.text.lower()
    assert any(word in words for word in ("pass", "usable", "fail")), words


def test_the_planar_turn_is_not_a_pass_and_names_the_missing_motion(loaded):
    words = " ".join(loaded["planar"].element("verdict").text.lower().split())
    assert "coverage" in words or "gap" in words or "unseen" in words, words
    assert "turn" in words or "tilt" in words or "nose" in words, words


def test_the_bad_sensor_is_named_and_the_others_are_not(loaded):
    words = " ".join(loaded["bad"].element("verdict").text.lower().split())
    assert "s3:" in words, words
    before, after = words.split("s3:", 1)
    assert "disagree" in after, words
    assert "disagree" not in before, words
    assert after.split()[0].startswith("fail"), words


def test_the_good_array_passes(loaded):
    words = " ".join(loaded["array"].element("verdict").text.lower().split())
    assert "fail" not in words, words
    assert "disagree" not in words, words


@pytest.mark.parametrize("name", NAMES)
def test_the_screenshot_is_drawn(reports, tmp_path, name):
    png = tmp_path / f"{name}.png"
    assert browser.screenshot(reports[name], _browser(), png) == []
    assert browser.pixel_spread(png) > MIN_SPREAD
    assert browser.colour_share(png) > MIN_COLOUR

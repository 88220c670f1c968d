"""The README's screenshot of a report: the example flight's two compasses, calibrated as an array.

It runs the README's commands in a temporary folder,

    magalign example data
    magalign fit data/flight.bin --array -o compasses.json
    magalign report data/flight.bin -c compasses.json -o report.html

opens ``report.html`` in headless Chromium offline (``tests/browser.py``), checks that it ran
without a script error and drew its sphere, and writes the top of the page (verdict, sphere of
directions, the first residual plots) as ``docs/report.png``, in 256 colours: the page is flat
colour and text, so this loses nothing visible and keeps the file near 150 KB instead of 400 KB.

Run: ``.venv/bin/python benchmarks/report_screenshot.py [--out docs/report.png]``; it needs
Debian's ``chromium`` (``apt-get install chromium``) and ``magalign[report]``'s matplotlib.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests"))

import browser  # noqa: E402  (the test suite's harness, beside this repository's tests)

WINDOW = (1280, 2400)
"""The window shot, CSS pixels (the page lays its sphere out by the window's height: keep it)."""

KEEP = 1640
"""Rows of the shot kept, px: the verdict, the sphere, the first sensor's residuals before and
after (the paper's Figure 3), cut in the white space below them."""

COLOURS = 256
"""Colours of the written PNG (a palette image)."""


def _magalign(*arguments: str | Path, cwd: Path) -> None:
    command = [sys.executable, "-m", "magalign", *map(str, arguments)]
    done = subprocess.run(command, cwd=cwd, capture_output=True, text=True, check=False)
    if done.returncode != 0:
        raise SystemExit(f"magalign {' '.join(map(str, arguments))} failed:\n{done.stderr}")


def make(out: Path) -> Path:
    """Make the report of the example flight and write its screenshot to ``out``; ``out``."""
    from PIL import Image

    chromium = browser.find_chromium()
    if chromium is None:
        raise SystemExit(browser.HOW_TO_GET_ONE)
    with tempfile.TemporaryDirectory(prefix="magalign-report-") as name:
        folder = Path(name)
        _magalign("example", "data", cwd=folder)
        _magalign("fit", "data/flight.bin", "--array", "-o", "compasses.json", cwd=folder)
        _magalign("report", "data/flight.bin", "-c", "compasses.json", "-o", "report.html",
                  cwd=folder)  # fmt: skip
        page = browser.load(folder / "report.html", chromium)
        errors = page.element("errors")
        if errors is None or errors.text.strip() or page.console_errors or page.requests:
            raise SystemExit(
                f"the report did not run cleanly: errors {errors and errors.text!r}, "
                f"console {page.console_errors}, requests {page.requests}"
            )
        if browser.body_attributes(page.dom).get("data-ready") != "1":
            raise SystemExit("the report never drew its sphere (no data-ready)")
        shot = folder / "report.png"
        browser.screenshot(folder / "report.html", chromium, shot, WINDOW)
        with Image.open(shot) as image:
            top = image.convert("RGB").crop((0, 0, image.width, min(KEEP, image.height)))
            small = top.quantize(colors=COLOURS, dither=Image.Dither.NONE)
            out.parent.mkdir(parents=True, exist_ok=True)
            small.save(out, optimize=True)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    parser.add_argument("--out", type=Path, default=ROOT / "docs" / "report.png")
    out = make(parser.parse_args().out)
    print(f"wrote {out}: {out.stat().st_size / 1000:.0f} kB, {WINDOW[0]} x {KEEP} px")


if __name__ == "__main__":
    main()

"""Looking at the report as a user does: headless Chromium (Debian's `chromium`) renders the page
at a given width, measures how wide it lays out, and writes a screenshot.

    python -m experiments.report.browser results/demo     # writes results/demo/report/screenshot.png
"""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

# The flags a sandboxed, offline machine needs (no GPU, no network, no first-run dialogs).
_FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
          "--disable-background-networking", "--disable-component-update", "--disable-sync", "--hide-scrollbars")
_MEASURE = ("<script>window.addEventListener('load', () => {{ document.body.setAttribute('data-layout-width', "
            "String(document.documentElement.scrollWidth)); const e = document.querySelector({selector!r}); "
            "document.body.setAttribute('data-bottom', e ? String(Math.round(e.getBoundingClientRect().bottom)) : "
            "'-1'); }});</script>")
# The report's one figure, which its first screen must show whole.
HEADLINE_FIGURE = "img[alt=headline]"


class BrowserError(RuntimeError):
    """Chromium is missing or failed."""


def chromium() -> str:
    for name in ("chromium", "chromium-browser", "google-chrome"):
        path = shutil.which(name)
        if path:
            return path
    raise BrowserError("no Chromium found: install Debian's `chromium` package (make report-screenshot does)")


def _run(args: list[str], timeout: float) -> str:
    with tempfile.TemporaryDirectory(prefix="dexsim-chromium-") as profile:
        res = subprocess.run([chromium(), *_FLAGS, f"--user-data-dir={profile}", *args], capture_output=True,
                             text=True, timeout=timeout)
    if res.returncode != 0:
        raise BrowserError(f"chromium failed ({res.returncode}): {res.stderr.strip().splitlines()[-1:]}")
    return res.stdout


def measure(page: Path, width: int = 1280, selector: str = HEADLINE_FIGURE, timeout: float = 120) -> tuple[int, int]:
    """In a window ``width`` px wide: the width (CSS px) the page lays out to (more than ``width`` means
    it scrolls sideways) and how far down the element ``selector`` ends (-1: none)."""
    page = Path(page).resolve()
    probe = page.with_name(f".{page.stem}.measure.html")
    probe.write_text(page.read_text().replace("</body>", _MEASURE.format(selector=selector) + "</body>"))
    try:
        dom = _run([f"--window-size={width},900", "--virtual-time-budget=5000", "--dump-dom", probe.as_uri()], timeout)
    finally:
        probe.unlink(missing_ok=True)
    found = re.search(r'data-layout-width="(\d+)"', dom)
    bottom = re.search(r'data-bottom="(-?\d+)"', dom)
    if not found or not bottom:
        raise BrowserError(f"{page}: the page did not finish loading in Chromium")
    return int(found.group(1)), int(bottom.group(1))


def layout_width(page: Path, width: int = 1280, timeout: float = 120) -> int:
    """The width (CSS px) the page lays out to in a window ``width`` px wide (see :func:`measure`)."""
    return measure(page, width, timeout=timeout)[0]


def screenshot(page: Path, png: Path, width: int = 1280, height: int = 6000, timeout: float = 120) -> Path:
    """A PNG of the page rendered ``width`` px wide (the first ``height`` px)."""
    _run([f"--window-size={width},{height}", "--virtual-time-budget=5000", f"--screenshot={Path(png).resolve()}",
          Path(page).resolve().as_uri()], timeout)
    return Path(png)


def main(argv: list[str]) -> int:
    if len(argv) != 1:
        print("usage: python -m experiments.report.browser RUN_FOLDER", file=sys.stderr)
        return 2
    page = Path(argv[0]) / "report" / "index.html"
    if not page.is_file():
        print(f"dexsim: error: {page}: no report (run `dexsim report {argv[0]}` first)", file=sys.stderr)
        return 2
    png = screenshot(page, page.with_name("screenshot.png"))
    first = screenshot(page, page.with_name("first_screen.png"), height=800)
    width, bottom = measure(page)
    print(f"{png}: the page lays out {width} px wide in a 1280 px window; its headline figure ends {bottom} px "
          f"down (the first screen, {first}, is 800 px)")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))

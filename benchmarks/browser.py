"""Opening a report in a real browser: headless Chromium (Debian's ``chromium``) driven by
Playwright, recording console errors and every request the page makes; used by the browser
test and to make the README's screenshot (``python -m fdigym.benchmarks.browser PAGE PNG``)."""

from __future__ import annotations

import shutil
import sys
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

#: Flags that keep Chromium off the network and quiet on a machine without a display.
CHROMIUM_ARGS = (
    "--headless=new",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
)


def chromium_path() -> str | None:
    """The Chromium executable (Debian's ``chromium`` package), or None."""
    return shutil.which("chromium") or shutil.which("chromium-browser")


@dataclass
class Visit:
    """What a page did while it was open."""

    page: Any
    console_errors: list[str] = field(default_factory=list)
    requests: list[str] = field(default_factory=list)


@contextmanager
def open_page(path: str | Path, width: int = 1280, height: int = 900):
    """Open ``path`` (a local HTML file) in headless Chromium; yields a :class:`Visit`."""
    from playwright.sync_api import sync_playwright

    executable = chromium_path()
    if executable is None:
        raise RuntimeError("no chromium on PATH: install Debian's chromium package")
    with sync_playwright() as playwright:
        browser = playwright.chromium.launch(executable_path=executable, args=CHROMIUM_ARGS)
        try:
            page = browser.new_page(viewport={"width": width, "height": height})
            visit = Visit(page)
            page.on(
                "console",
                lambda m: visit.console_errors.append(m.text) if m.type == "error" else None,
            )
            page.on("pageerror", lambda e: visit.console_errors.append(str(e)))
            page.on("request", lambda r: visit.requests.append(r.url))
            page.goto(Path(path).resolve().as_uri())
            page.wait_for_load_state("load")
            yield visit
        finally:
            browser.close()


def screenshot(path: str | Path, png: str | Path, full_page: bool = False) -> None:
    """A PNG of the page at ``path`` as the browser shows it."""
    with open_page(path) as visit:
        visit.page.screenshot(path=str(png), full_page=full_page)


if __name__ == "__main__":
    screenshot(sys.argv[1], sys.argv[2])

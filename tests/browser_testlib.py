"""Helpers of the browser tests: Debian's chromium driven by Playwright (no browser download).

``scripts/bootstrap.sh`` installs chromium when run as root; without it (or without the
``playwright`` package) the browser tests skip, saying which is missing.
"""

from __future__ import annotations

import contextlib
import io
import os
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest

CHROMIUM = Path(os.environ.get("TPVP_CHROMIUM", "/usr/bin/chromium"))
#: WebGL through SwiftShader (CPU): the 3D plot draws on machines without a GPU.
CHROMIUM_ARGS = ["--enable-unsafe-swiftshader", "--use-angle=swiftshader", "--disable-gpu-sandbox"]
PLOT_READY = ("() => { const g = document.getElementById('tpvp-plot');"
              " return !!(g && g._fullLayout && g.querySelector('canvas')); }")


def chromium_or_skip():
    """A started Playwright chromium (close it with ``.close()``), or skip with the reason."""
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        pytest.skip("the playwright package is not installed (pip install -e '.[dev]')")
    if not CHROMIUM.exists():
        pytest.skip(f"Debian's chromium is not installed at {CHROMIUM} (scripts/bootstrap.sh installs it as root)")
    pw = sync_playwright().start()
    try:
        browser = pw.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
    except Exception:
        pw.stop()
        raise
    return _Browser(pw, browser)


@dataclass
class _Browser:
    playwright: object
    browser: object

    def close(self) -> None:
        self.browser.close()
        self.playwright.stop()


@dataclass
class OpenedPage:
    page: object
    requests: list[str] = field(default_factory=list)

    def screenshot(self) -> np.ndarray:
        """The viewport as an ``(H, W, 3)`` uint8 array."""
        from PIL import Image

        png = self.page.screenshot()
        return np.asarray(Image.open(io.BytesIO(png)).convert("RGB"))

    def toggle_legend(self, name: str) -> None:
        """Click the legend entry ``name`` (hides or shows its layer) and let the plot redraw."""
        self.page.locator(".legend .traces", has_text=name).locator(".legendtoggle").click()
        self.page.mouse.move(1, 1)
        self.page.wait_for_timeout(500)

    def traces(self) -> dict[str, dict]:
        """The plot's traces by name: ``{name: {"visible", "n_text", "text"}}``."""
        rows = self.page.evaluate(
            "() => document.getElementById('tpvp-plot')._fullData.map(d => ({name: d.name, visible: d.visible,"
            " text: Array.isArray(d.text) ? d.text : null}))")
        return {r["name"]: r for r in rows}


@contextlib.contextmanager
def open_page(browser: _Browser, url: str, *, headers: dict[str, str] | None = None, width: int = 1400,
              height: int = 860) -> Iterator[OpenedPage]:
    """Open ``url`` (sending ``headers``) and wait until the plot is drawn; every request the
    page makes is recorded."""
    page = browser.browser.new_page(viewport={"width": width, "height": height}, extra_http_headers=headers)
    opened = OpenedPage(page)
    page.on("request", lambda r: opened.requests.append(r.url))
    try:
        # a page inlines plotly.js (about 4 MB) and draws in software WebGL: on a slow 2-core
        # machine loading it alone took 27-29 s, close to Playwright's default 30 s
        page.goto(url, timeout=120_000)
        page.wait_for_function(PLOT_READY, timeout=120_000)
        page.wait_for_timeout(500)  # the WebGL canvas draws after the DOM is ready
        yield opened
    finally:
        page.close()


def distinct_colours(image: np.ndarray) -> int:
    return len(np.unique(image.reshape(-1, 3), axis=0))

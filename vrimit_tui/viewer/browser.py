"""A headless browser on the viewer's page (Debian's chromium driven by playwright), for tests and benches.

``HeadlessPage`` opens the page with software WebGL (SwiftShader), answers only requests to the viewer
itself (the machine is offline: a request elsewhere would hang the page), and reads what the page
shows: the pose stamp the panel displays, and how old each new one was when the page saw it.
"""

from __future__ import annotations

import contextlib
import shutil
import tempfile
from pathlib import Path
from types import TracebackType
from typing import Any

from vrimit_tui.errors import ConfigError

CHROMIUM = "/usr/bin/chromium"
ARGS = ("--use-gl=swiftshader", "--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--no-sandbox")

# Polls the panel's "pose stamp [ms]" field every animation frame; each new value is kept with how old it
# was (Date.now() − stamp, the same wall clock as the engine's time.time_ns() on this machine).
_AGES_JS = """() => {
  window.__vrimitAges = [];
  let last = null;
  const tick = () => {
    const field = [...document.querySelectorAll('input')].find(e => /^\\d{10,}\\.\\d$/.test(e.value));
    if (field && field.value !== last) {
      last = field.value;
      window.__vrimitAges.push(Date.now() - parseFloat(field.value));
    }
    requestAnimationFrame(tick);
  };
  requestAnimationFrame(tick);
}"""


def browser_available() -> str | None:
    """None when playwright and chromium are installed, else what is missing (one line)."""
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        return "playwright is not installed (pip install playwright; never `playwright install`)"
    if not Path(CHROMIUM).exists() and shutil.which("chromium") is None:
        return "chromium is not installed (apt-get install chromium)"
    return None


class HeadlessPage:
    """``with HeadlessPage(url) as page:`` — the page connected (its websocket open)."""

    def __init__(self, url: str, width: int = 480, height: int = 320, nice: int = 0) -> None:
        missing = browser_available()
        if missing:
            raise ConfigError(missing)
        self.url, self.size, self.nice = url, {"width": width, "height": height}, nice
        """``nice`` > 0 runs the browser at that nice value: a stand-in for the laptop or headset it would
        be on, so that on a 2-core machine it does not take the engine's CPU."""
        self._wrapper: tempfile.TemporaryDirectory | None = None
        self._pw: Any = None
        self._browser: Any = None
        self.page: Any = None

    def __enter__(self) -> HeadlessPage:
        from playwright.sync_api import sync_playwright

        self._pw = sync_playwright().start()
        try:
            path = CHROMIUM if Path(CHROMIUM).exists() else shutil.which("chromium")
            if self.nice > 0:
                self._wrapper = tempfile.TemporaryDirectory(prefix="vrimit-chromium-")
                script = Path(self._wrapper.name) / "chromium"
                script.write_text(f'#!/bin/sh\nexec nice -n {int(self.nice)} {path} "$@"\n')
                script.chmod(0o755)
                path = str(script)
            self._browser = self._pw.chromium.launch(executable_path=path, args=list(ARGS))
            self.page = self._browser.new_page(viewport=self.size)
            base, ws = self.url.rstrip("/"), self.url.replace("http", "ws", 1).rstrip("/")
            self.page.route("**/*", lambda r: r.continue_() if r.request.url.startswith((base, ws)) else r.abort())
            self.page.goto(self.url, timeout=120_000)
        except BaseException:
            self.close()
            raise
        return self

    def wait_connected(self, timeout_s: float = 120.0) -> None:
        """Until the page's panel shows a pose stamp (it then has the scene and receives frames)."""
        self.page.wait_for_function(
            "() => [...document.querySelectorAll('input')].some(e => /^\\d{10,}\\.\\d$/.test(e.value))",
            timeout=timeout_s * 1000)

    def stamp_ms(self) -> float | None:
        """The pose stamp the page shows now [ms since the epoch]."""
        value = self.page.evaluate(
            "() => ([...document.querySelectorAll('input')].find(e => /^\\d{10,}\\.\\d$/.test(e.value)) || {}).value")
        return float(value) if value else None

    def start_ages(self) -> None:
        self.page.evaluate(_AGES_JS)

    def ages_ms(self) -> list[float]:
        return list(self.page.evaluate("() => window.__vrimitAges || []"))

    def screenshot(self, path: Path | None = None, timeout_s: float = 300.0) -> bytes:
        """A PNG of the page (software WebGL on a busy machine takes tens of seconds)."""
        return self.page.screenshot(path=None if path is None else str(path), timeout=timeout_s * 1000)

    def close(self) -> None:
        for thing in (self._browser, self._pw):
            if thing is not None:
                with contextlib.suppress(Exception):  # already gone: closing is best effort
                    thing.close() if thing is self._browser else thing.stop()
        self._browser = self._pw = self.page = None
        if self._wrapper is not None:
            self._wrapper.cleanup()
            self._wrapper = None

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()



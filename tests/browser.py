"""Load an HTML page in headless Chromium and report what a reader would see (used by test_report_html.py).

Only the system browser and its command line: a copy of the page gets a
probe script (first in <head>, so it sees every error) that records
``console.error`` calls, uncaught exceptions and resources that fail to load,
and after the load event writes them, with each image's ``complete`` and
``naturalWidth``, as JSON into a <pre id="bushframe-probe"> element. Chromium's
``--dump-dom`` returns the DOM after the load event; ``--screenshot`` writes
a PNG of the page.
"""
from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import tempfile
from pathlib import Path

__all__ = ["chromium", "CHROMIUM_FLAGS", "probe_page", "screenshot"]

CHROMIUM_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                  "--disable-component-update", "--disable-sync", "--no-first-run", "--virtual-time-budget=10000"]

_PROBE = """<script>
(function () {
  var found = {errors: [], console_errors: [], failed_resources: []};
  window.__bushframeProbe = found;
  var original = console.error;
  console.error = function () { found.console_errors.push(Array.prototype.join.call(arguments, " "));
                                return original.apply(console, arguments); };
  window.addEventListener("error", function (ev) {
    if (ev.target && ev.target !== window && (ev.target.src || ev.target.href)) {
      found.failed_resources.push(ev.target.src || ev.target.href);
    } else { found.errors.push(String(ev.message)); }
  }, true);
  window.addEventListener("unhandledrejection", function (ev) { found.errors.push(String(ev.reason)); });
  window.addEventListener("load", function () {
    found.images = Array.prototype.map.call(document.images, function (im) {
      return {alt: im.alt, complete: im.complete, naturalWidth: im.naturalWidth, naturalHeight: im.naturalHeight};
    });
    found.title = document.title;
    var pre = document.createElement("pre"); pre.id = "bushframe-probe";
    pre.textContent = JSON.stringify(found); document.body.appendChild(pre);
  });
})();
</script>"""


def chromium() -> str | None:
    """The Chromium (or Chrome) executable, None if there is none (``BUSHFRAME_CHROMIUM`` overrides)."""
    given = os.environ.get("BUSHFRAME_CHROMIUM")
    if given:
        return given if Path(given).is_file() else None
    for name in ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable"):
        found = shutil.which(name)
        if found:
            return found
    return "/usr/bin/chromium" if Path("/usr/bin/chromium").is_file() else None


def _run(browser: str, args: list[str], timeout: float) -> subprocess.CompletedProcess:
    with tempfile.TemporaryDirectory(prefix="bushframe-chromium-") as profile:
        return subprocess.run([browser, *CHROMIUM_FLAGS, f"--user-data-dir={profile}", "--enable-logging=stderr",
                               "--v=0", *args], capture_output=True, text=True, timeout=timeout)


def probe_page(browser: str, page: Path, timeout: float = 120) -> tuple[dict, str]:
    """The probe's findings for ``page`` and Chromium's console log lines (``CONSOLE`` lines of stderr)."""
    text = page.read_text(encoding="utf-8")
    probed = page.with_name(page.stem + ".probe.html")
    head = re.search(r"<head[^>]*>", text)
    probed.write_text(text[:head.end()] + _PROBE + text[head.end():], encoding="utf-8")
    try:
        res = _run(browser, ["--dump-dom", probed.as_uri()], timeout)
    finally:
        probed.unlink()
    found = re.search(r'<pre id="bushframe-probe">(.*?)</pre>', res.stdout, re.S)
    if found is None:
        raise AssertionError(f"the probe did not run (exit {res.returncode}); stderr: {res.stderr[-2000:]}")
    import html  # noqa: PLC0415

    console = [ln for ln in res.stderr.splitlines() if ":CONSOLE" in ln]
    return json.loads(html.unescape(found.group(1))), "\n".join(console)


def screenshot(browser: str, page: Path, png: Path, size=(1280, 2400), timeout: float = 120) -> None:
    """A PNG of the top ``size`` [px] of ``page``."""
    res = _run(browser, [f"--screenshot={png}", f"--window-size={size[0]},{size[1]}", "--hide-scrollbars",
                         page.as_uri()], timeout)
    if not png.is_file():
        raise AssertionError(f"no screenshot (exit {res.returncode}); stderr: {res.stderr[-2000:]}")

"""The documentation typesets its equations without network: MathJax is served by the built site.

The site is built with ``mkdocs build`` (or taken from ``BUSHFRAME_DOCS_SITE``,
a site ``.ci/run`` has just built), served on 127.0.0.1 by this process, and
each page with equations is opened in headless Chromium whose host resolver
fails every name but 127.0.0.1, so nothing can come from another host. The
scripts run (``--virtual-time-budget``) before the DOM is dumped. Skips, with
the reason, where mkdocs, MathJax (``npm ci``) or a Chromium cannot be had.
"""
from __future__ import annotations

import functools
import http.server
import json
import os
import re
import shutil
import subprocess
import sys
import threading
from html.parser import HTMLParser
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
BROWSERS = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable", "chrome")
#: Pages whose equations are checked (the theory page and the element catalogue's impedances).
PAGES = ("theory/index.html", "reference/elements/index.html")
MATHJAX_SCRIPT = "/javascripts/mathjax/tex-mml-chtml.js"

pytestmark = pytest.mark.slow


def _browser() -> str | None:
    """A Chromium or Chrome executable: ``BUSHFRAME_CHROMIUM``, else the first on PATH."""
    given = os.environ.get("BUSHFRAME_CHROMIUM")
    if given:
        return given if Path(given).is_file() else shutil.which(given)
    return next((shutil.which(b) for b in BROWSERS if shutil.which(b)), None)


def _mathjax_obtainable() -> bool:
    return (ROOT / "node_modules" / "mathjax" / "package.json").is_file() or shutil.which("npm") is not None


@pytest.fixture(scope="module")
def site(tmp_path_factory) -> Path:
    """The built site: ``BUSHFRAME_DOCS_SITE``, else ``mkdocs build --strict`` into a temporary folder."""
    given = os.environ.get("BUSHFRAME_DOCS_SITE")
    if given:
        assert (Path(given) / "index.html").is_file(), f"BUSHFRAME_DOCS_SITE={given} holds no built site"
        return Path(given)
    if shutil.which("mkdocs") is None:
        pytest.skip("mkdocs is not installed (pip install '.[docs]')")
    if not _mathjax_obtainable():
        pytest.skip("MathJax is not in node_modules and npm is not on PATH to install it (npm ci)")
    out = tmp_path_factory.mktemp("docs") / "site"
    res = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "-d", str(out)], cwd=ROOT,
                         capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stdout + res.stderr
    return out


class _Recorder(http.server.SimpleHTTPRequestHandler):
    """Serves the site and records every path asked for."""

    requested: list

    def log_message(self, format, *args):  # noqa: A002 - the base class's name
        self.requested.append(self.path)


@pytest.fixture(scope="module")
def server(site):
    """``(base URL, list of requested paths)`` of the site served on 127.0.0.1."""
    requested: list[str] = []
    handler = type("Handler", (_Recorder,), {"requested": requested})
    httpd = http.server.ThreadingHTTPServer(("127.0.0.1", 0), functools.partial(handler, directory=str(site)))
    thread = threading.Thread(target=httpd.serve_forever, daemon=True)
    thread.start()
    yield f"http://127.0.0.1:{httpd.server_address[1]}", requested
    httpd.shutdown()
    httpd.server_close()


def render(url: str, profile: Path, browser: str) -> str:
    """The DOM of ``url`` after its scripts ran, from headless Chromium with no name resolution but 127.0.0.1."""
    cmd = [browser, "--headless", "--no-sandbox", "--disable-gpu", "--no-first-run",
           "--disable-background-networking", "--disable-component-update", "--disable-sync",
           f"--user-data-dir={profile}", "--host-resolver-rules=MAP * ~NOTFOUND, EXCLUDE 127.0.0.1",
           "--virtual-time-budget=30000", "--dump-dom", url]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=240)
    assert res.returncode == 0 and "<body" in res.stdout, f"{browser} failed ({res.returncode}): {res.stderr[-2000:]}"
    return res.stdout


class MathCensus(HTMLParser):
    """Counts math in a page: ``arithmatex`` elements, typeset ``mjx-container`` elements directly in them,
    MathJax error nodes, and the TeX delimiters left in the visible text (outside scripts, styles and code).
    """

    SKIP = {"script", "style", "code", "pre"}

    def __init__(self) -> None:
        super().__init__()
        self.math = 0            # arithmatex elements (one equation each)
        self.typeset = 0         # arithmatex elements that hold an mjx-container
        self.errors = 0          # mjx-merror nodes (a TeX error MathJax shows in red)
        self.raw = []            # TeX delimiters found in the visible text
        self._stack: list[tuple[str, bool]] = []   # (tag, starts an arithmatex element)
        self._skip = 0
        self._in_math = 0
        self._seen_container = False

    def handle_starttag(self, tag, attrs):
        classes = (dict(attrs).get("class") or "").split()
        starts_math = "arithmatex" in classes
        if tag in self.SKIP:
            self._skip += 1
        if starts_math:
            self.math += 1
            self._in_math += 1
            self._seen_container = False
        if tag == "mjx-container" and self._in_math and not self._seen_container:
            self.typeset += 1
            self._seen_container = True
        if tag == "mjx-merror":
            self.errors += 1
        self._stack.append((tag, starts_math))

    def handle_endtag(self, tag):
        if all(open_tag != tag for open_tag, _ in self._stack):
            return  # a stray end tag
        while self._stack:
            open_tag, was_math = self._stack.pop()
            if open_tag in self.SKIP:
                self._skip -= 1
            if was_math:
                self._in_math -= 1
            if open_tag == tag:
                break

    def handle_data(self, data):
        if not self._skip:
            self.raw += re.findall(r"\\[\[\]()]", data)


def census(html: str) -> MathCensus:
    c = MathCensus()
    c.feed(html)
    c.close()
    return c


def test_the_site_loads_no_script_or_style_from_another_host(site):
    for page in PAGES:
        html = (site / page).read_text(encoding="utf-8")
        refs = re.findall(r'<(?:script|link)\b[^>]*(?:src|href)="([^"]+)"', html)
        assert refs, page
        remote = [r for r in refs if re.match(r"(https?:)?//", r)]
        assert not remote, f"{page} loads {remote}"
        assert "javascripts/mathjax/tex-mml-chtml.js" in html
    assert (site / MATHJAX_SCRIPT.lstrip("/")).is_file()
    assert list((site / "javascripts/mathjax/output/chtml/fonts/woff-v2").glob("*.woff")), "MathJax fonts missing"


@pytest.mark.parametrize("page", PAGES)
def test_equations_are_typeset_offline(site, server, page, tmp_path):
    browser = _browser()
    if browser is None:
        pytest.skip("no Chromium or Chrome on PATH (Debian: apt-get install chromium; or set BUSHFRAME_CHROMIUM)")
    static = census((site / page).read_text(encoding="utf-8"))
    # without scripts the page holds its equations as raw TeX: what the rendered page must not show
    assert static.math > 5 and static.typeset == 0 and len(static.raw) >= 2 * static.math, page
    base, requested = server
    start = len(requested)
    dom = render(f"{base}/{page.rsplit('index.html', 1)[0]}", tmp_path / "profile", browser)
    rendered = census(dom)
    assert rendered.raw == [], f"{page}: raw TeX delimiters left in the rendered text: {rendered.raw[:10]}"
    assert rendered.math == static.math, page
    assert rendered.typeset == static.math, f"{page}: {rendered.typeset} of {static.math} equations typeset"
    assert rendered.errors == 0, f"{page}: {rendered.errors} TeX errors (mjx-merror) in the rendered page"
    asked = requested[start:]
    assert MATHJAX_SCRIPT in asked, f"MathJax was not loaded from the site: {asked}"
    assert any(p.endswith(".woff") for p in asked), f"no MathJax font loaded from the site: {asked}"


def test_mathjax_is_the_version_the_lock_file_pins(site):
    lock = json.loads((ROOT / "package-lock.json").read_text(encoding="utf-8"))
    pinned = lock["packages"]["node_modules/mathjax"]["version"]
    assert json.loads((ROOT / "package.json").read_text(encoding="utf-8"))["dependencies"]["mathjax"] == pinned
    script = (site / MATHJAX_SCRIPT.lstrip("/")).read_text(encoding="utf-8")
    assert re.findall(r'\.VERSION="([^"]+)"', script)[:1] == [pinned], f"the site's MathJax is not version {pinned}"

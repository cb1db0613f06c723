"""mkdocs hook: the documentation serves MathJax from its own site, so equations render without network.

MathJax comes from the npm registry, pinned with its integrity hash in the
repository's ``package.json`` / ``package-lock.json``. ``npm ci`` (run by
``.ci/run``; this hook runs it too when ``node_modules/mathjax`` is missing
or not the pinned version) installs it into ``node_modules/``; after every
build the hook copies its browser bundle (``es5/``: the ``tex-mml-chtml``
component and the files it loads on demand: fonts, TeX extensions, menu,
accessibility) into ``SITE/javascripts/mathjax/``, where ``mkdocs.yml``'s
``extra_javascript`` points. The build stops with a clear message when
MathJax cannot be had, and when a script or style sheet is configured from
another host.
"""
from __future__ import annotations

import json
import logging
import shutil
import subprocess
from pathlib import Path

from mkdocs.exceptions import PluginError

__all__ = ["MATHJAX_URL", "on_config", "on_post_build"]

ROOT = Path(__file__).resolve().parents[2]
LOCK = ROOT / "package-lock.json"
MATHJAX = ROOT / "node_modules" / "mathjax"
#: Where the bundle goes in the site, and the script ``mkdocs.yml`` loads.
SITE_FOLDER = "javascripts/mathjax"
MATHJAX_URL = f"{SITE_FOLDER}/tex-mml-chtml.js"
#: What ``tex-mml-chtml.js`` may load at run time (relative to ``es5/``); the other combined
#: components are left out, and so is ``latest.js``, which redirects to a CDN.
_PARTS = ("tex-mml-chtml.js", "a11y", "input", "output", "sre", "ui")

log = logging.getLogger("mkdocs.hooks.mathjax_offline")


def _pinned_version() -> str:
    try:
        return json.loads(LOCK.read_text(encoding="utf-8"))["packages"]["node_modules/mathjax"]["version"]
    except (OSError, KeyError, ValueError) as exc:
        raise PluginError(f"{LOCK} does not pin mathjax ({exc}); restore it from git") from None


def _installed_version() -> str | None:
    try:
        return json.loads((MATHJAX / "package.json").read_text(encoding="utf-8"))["version"]
    except (OSError, KeyError, ValueError):
        return None


def _install() -> None:
    """``npm ci`` in the repository root (MathJax from the npm registry, checked against the lock file)."""
    npm = shutil.which("npm")
    if npm is None:
        raise PluginError("MathJax is not installed and npm is not on PATH: install Node.js/npm, then run "
                          "`npm ci` in the repository root (the documentation serves MathJax itself, no CDN)")
    log.info("installing MathJax %s from the npm registry (npm ci)", _pinned_version())
    res = subprocess.run([npm, "ci", "--no-audit", "--no-fund"], cwd=ROOT, capture_output=True, text=True)
    if res.returncode != 0:
        raise PluginError(f"`npm ci` failed ({res.returncode}): {res.stderr.strip() or res.stdout.strip()}")


def on_config(config):
    """Refuse scripts and styles from other hosts; have the pinned MathJax in ``node_modules``."""
    remote = [str(getattr(s, "path", s)) for s in list(config["extra_javascript"]) + list(config["extra_css"])
              if str(getattr(s, "path", s)).startswith(("http://", "https://", "//"))]
    if remote:
        raise PluginError(f"mkdocs.yml loads {', '.join(remote)} from another host; the documentation must "
                          "render offline: serve it from the site (see docs/javascripts/mathjax_offline.py)")
    if MATHJAX_URL not in [str(getattr(s, "path", s)) for s in config["extra_javascript"]]:
        raise PluginError(f"mkdocs.yml's extra_javascript must list {MATHJAX_URL} (the local MathJax)")
    if _installed_version() != _pinned_version():
        _install()
    if _installed_version() != _pinned_version():
        raise PluginError(f"node_modules/mathjax is version {_installed_version()}, package-lock.json pins "
                          f"{_pinned_version()}: run `npm ci` in the repository root")
    return config


def on_post_build(config):
    """Copy MathJax's browser bundle into ``SITE/javascripts/mathjax/``."""
    target = Path(config["site_dir"]) / SITE_FOLDER
    target.mkdir(parents=True, exist_ok=True)
    for part in _PARTS:
        src = MATHJAX / "es5" / part
        if src.is_dir():
            shutil.copytree(src, target / part, dirs_exist_ok=True)
        else:
            shutil.copy2(src, target / part)
    shutil.copy2(MATHJAX / "LICENSE", target / "LICENSE")

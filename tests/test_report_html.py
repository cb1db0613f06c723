"""The self-contained HTML reports of ``bushframe fit`` and ``bushframe study``, checked in headless Chromium."""
from __future__ import annotations

import base64
import hashlib
import re
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from bushframe import __version__
from bushframe.cli import app
from bushframe.report_html import markdown_to_html

from browser import chromium, probe_page, screenshot
from conftest import DATA_CSV

ROOT = Path(__file__).resolve().parents[1]
BROWSER = chromium()
needs_browser = pytest.mark.skipif(BROWSER is None, reason="no Chromium or Chrome on PATH (Debian: apt-get install "
                                                           "chromium, as .ci/run does; or set BUSHFRAME_CHROMIUM)")
PNG_1x1 = base64.b64decode("iVBORw0KGgoAAAANSUhEUgAAAAEAAAABCAYAAAAfFcSJAAAADUlEQVR42mNk+M9QDwADhgGAWjR9awAAAABJRU5ErkJggg==")


def external_references(page: str) -> list[str]:
    """Every src/href that is not a data: URI or an anchor in the page (a self-contained page has none)."""
    refs = re.findall(r'(?:src|href)\s*=\s*"([^"]*)"', page) + re.findall(r"url\(([^)]*)\)", page)
    return [r for r in refs if not (r.startswith("data:") or r.startswith("#"))]


def test_markdown_subset(tmp_path):
    (tmp_path / "f.png").write_bytes(PNG_1x1)
    md = ("# Title\n\nA `code` and **bold** <b>x</b>.\n\n## Table 1. RMS\n\n| model | 0.1 mm |\n|---|---|\n"
          "| II | 3.79 % |\n\nHeld: text\n- one\n- two\n\n![Fig. 1](f.png)\n\n![Fig. 2](missing.png)\n")
    body, headings = markdown_to_html(md, image_dir=tmp_path)
    assert headings == [(1, "title", "Title"), (2, "table-1-rms", "Table 1. RMS")]
    assert "<code>code</code>" in body and "<strong>bold</strong>" in body and "&lt;b&gt;x&lt;/b&gt;" in body
    assert "<th>0.1 mm</th>" in body and "<td>3.79 %</td>" in body
    assert "<p>Held: text</p>" in body and "<ul><li>one</li><li>two</li></ul>" in body
    assert f'src="data:image/png;base64,{base64.b64encode(PNG_1x1).decode()}"' in body
    assert "missing.png was not written" in body and external_references(body) == []


@pytest.fixture(scope="module")
def fit_report(tmp_path_factory):
    out = tmp_path_factory.mktemp("fit")
    res = CliRunner().invoke(app, ["fit", "II", "--data", str(DATA_CSV), "--method", "tf", "--per-amplitude",
                                   "--amplitudes", "0.1,2", "--vary", "k_r,eta_r,alpha_c", "--out", str(out)])
    assert res.exit_code == 0, res.output
    assert "report.html" in res.output
    return out / "report.html"


def test_fit_report_is_self_contained_with_provenance(fit_report):
    page = fit_report.read_text(encoding="utf-8")
    assert external_references(page) == [] and "<script" not in page
    assert page.count("<img") == 1 and "data:image/png;base64," in page         # fit.png embedded
    for text in ("Contents", 'href="#fit-at-0-1mm"', 'href="#provenance"', "RMS error fitted", "k_r", "eta_r",
                 __version__, hashlib.sha256(DATA_CSV.read_bytes()).hexdigest(), "<th>command</th>"):
        assert text in page, text


def _assert_page_renders(page: Path, shot: Path, n_images: int):
    found, console = probe_page(BROWSER, page)
    assert found["errors"] == [] and found["console_errors"] == [] and found["failed_resources"] == [], found
    assert console == "", console                            # the report writes nothing to the console
    assert len(found["images"]) == n_images
    for im in found["images"]:
        assert im["complete"] and im["naturalWidth"] > 100 and im["naturalHeight"] > 100, im
    screenshot(BROWSER, page, shot)
    from matplotlib.image import imread

    pixels = imread(shot)[..., :3].reshape(-1, 3)
    colours = np.unique(np.round(pixels * 255).astype(np.uint8), axis=0)
    assert len(colours) > 50                                  # text, tables and figures, not a blank page
    assert pixels.std(axis=0).max() > 0.05


@pytest.mark.slow
@needs_browser
def test_fit_report_in_chromium(fit_report, tmp_path):
    _assert_page_renders(fit_report, tmp_path / "fit-report.png", n_images=1)


@pytest.mark.slow
@needs_browser
def test_probe_catches_errors_and_broken_images(tmp_path):
    """The browser check itself fails on a page with a script error, a console error and a broken image."""
    bad = tmp_path / "bad.html"
    bad.write_text('<!DOCTYPE html><html><head><title>x</title></head><body><img alt="gone" src="gone.png">'
                   '<script>console.error("boom"); undefinedFunction();</script></body></html>')
    found, console = probe_page(BROWSER, bad)
    assert found["console_errors"] == ["boom"] and "undefinedFunction" in found["errors"][0]
    assert found["failed_resources"] and found["images"][0]["naturalWidth"] == 0
    assert "boom" in console


@pytest.mark.slow
@needs_browser
def test_study_report_in_chromium(tmp_path):
    """``bushframe study --quick`` writes report.html: every figure embedded and decoded, contents, provenance."""
    out = tmp_path / "study"
    res = CliRunner().invoke(app, ["study", "--data", str(DATA_CSV), "--quick", "--out", str(out), "-q"])
    assert res.exit_code == 0, res.output
    page_text = (out / "report.html").read_text(encoding="utf-8")
    md = (out / "report.md").read_text(encoding="utf-8")
    n_figures = len(re.findall(r"!\[[^\]]*\]\(([^)]+)\)", md))
    assert n_figures >= 14 and page_text.count("<img") == n_figures
    assert external_references(page_text) == [] and "<script" not in page_text
    for text in ('href="#table-2-', 'href="#table-4-', 'href="#provenance"', __version__,
                 hashlib.sha256(DATA_CSV.read_bytes()).hexdigest(), "numpy"):
        assert text in page_text, text
    _assert_page_renders(out / "report.html", tmp_path / "study-report.png", n_images=n_figures)

"""Self-contained HTML reports: one file that opens in any browser, nothing loaded from elsewhere.

:func:`markdown_to_html` turns the Markdown subset bushframe's reports use
(headings, paragraphs, pipe tables, lists, images, ``code``, ``**bold**``)
into HTML, with each image read from the report's folder and embedded as a
base64 PNG. :func:`html_page` wraps a body in a page with its own style
sheet, a contents list of the section headings and a provenance table
(:func:`provenance`: bushframe, Python and numpy versions, the data file's
SHA-256, the command line). :func:`fit_report_html` is the small page
``bushframe fit`` writes beside fit.json, :func:`study_report_html` the
``report.html`` of ``bushframe study``. The pages hold no script and no
reference to another file or host.
"""
from __future__ import annotations

import base64
import hashlib
import html
import platform
import re
import sys
import time
from pathlib import Path

__all__ = ["markdown_to_html", "html_page", "provenance", "png_img", "fit_report_html", "study_report_html",
           "file_sha256"]

_STYLE = """
body { font-family: system-ui, -apple-system, "Segoe UI", Roboto, Helvetica, Arial, sans-serif; margin: 0;
       color: #1d2330; background: #ffffff; line-height: 1.45; }
main { max-width: 1100px; margin: 0 auto; padding: 1.5rem 2rem 3rem; }
h1 { font-size: 1.7rem; border-bottom: 3px solid #2f6db5; padding-bottom: .3rem; }
h2 { font-size: 1.3rem; margin-top: 2.2rem; border-bottom: 1px solid #c9d3e0; padding-bottom: .2rem; }
h3 { font-size: 1.1rem; margin-top: 1.5rem; }
table { border-collapse: collapse; margin: .8rem 0; font-size: .92rem; }
th, td { border: 1px solid #c9d3e0; padding: .25rem .6rem; text-align: right; }
th { background: #eaf0f8; }
td:first-child, th:first-child { text-align: left; }
code { background: #f1f3f6; padding: 0 .25rem; border-radius: 3px; font-size: .9em; }
img { max-width: 100%; height: auto; display: block; margin: .8rem 0; border: 1px solid #e2e6ec; }
nav.contents { background: #f6f8fb; border: 1px solid #dde3ec; padding: .6rem 1.2rem; margin: 1rem 0; }
nav.contents ol { margin: .2rem 0; }
table.provenance td { text-align: left; font-family: ui-monospace, Menlo, Consolas, monospace; font-size: .85rem;
                      word-break: break-all; }
"""


def file_sha256(path) -> str | None:
    """SHA-256 of a file's bytes (hex), None if it cannot be read."""
    try:
        return hashlib.sha256(Path(path).read_bytes()).hexdigest()
    except OSError:
        return None


def provenance(data_file=None, command: list[str] | None = None) -> dict[str, str]:
    """What made a report: versions, the data file and its SHA-256, the command line, the time."""
    import numpy as np  # noqa: PLC0415

    from . import __version__  # noqa: PLC0415

    rec = {"bushframe": __version__, "python": platform.python_version(), "numpy": np.__version__,
           "platform": f"{platform.system()} {platform.machine()}", "created": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
    if data_file is not None:
        rec["data file"] = str(Path(data_file).resolve())
        rec["data SHA-256"] = file_sha256(data_file) or "(not readable)"
    rec["command"] = " ".join(command if command is not None else sys.argv)
    return rec


def png_img(png: bytes, alt: str) -> str:
    """An ``<img>`` with the PNG embedded as a data URI."""
    data = base64.b64encode(png).decode("ascii")
    return f'<img alt="{html.escape(alt)}" src="data:image/png;base64,{data}">'


def _inline(text: str) -> str:
    """``code`` and **bold** of one line of Markdown, the rest escaped."""
    parts = re.split(r"(`[^`]*`)", text)
    out = []
    for part in parts:
        if part.startswith("`") and part.endswith("`") and len(part) >= 2:
            out.append(f"<code>{html.escape(part[1:-1])}</code>")
        else:
            esc = html.escape(part)
            out.append(re.sub(r"\*\*(.+?)\*\*", r"<strong>\1</strong>", esc))
    return "".join(out)


def _cells(row: str) -> list[str]:
    return [c.strip() for c in row.strip().strip("|").split("|")]


def _table(rows: list[str]) -> str:
    head, body = _cells(rows[0]), [_cells(r) for r in rows[2:]]
    out = ["<table><thead><tr>" + "".join(f"<th>{_inline(c)}</th>" for c in head) + "</tr></thead><tbody>"]
    out += ["<tr>" + "".join(f"<td>{_inline(c)}</td>" for c in r) + "</tr>" for r in body]
    return "\n".join(out) + "</tbody></table>"


def _slug(text: str, used: set) -> str:
    base = re.sub(r"[^a-z0-9]+", "-", text.lower()).strip("-") or "section"
    slug, n = base, 2
    while slug in used:
        slug, n = f"{base}-{n}", n + 1
    used.add(slug)
    return slug


_IMAGE = re.compile(r"^!\[(?P<alt>[^\]]*)\]\((?P<src>[^)]+)\)$")


def _kind(line: str) -> str:
    stripped = line.strip()
    if stripped.startswith("#"):
        return "heading"
    if stripped.startswith("|"):
        return "table"
    if stripped.startswith("- "):
        return "list"
    return "image" if _IMAGE.match(stripped) else "para"


def _runs(lines: list[str]) -> list[tuple[str, list[str]]]:
    """Consecutive lines of one kind (a heading and an image are runs of their own)."""
    runs: list[tuple[str, list[str]]] = []
    for line in lines:
        kind = _kind(line)
        if runs and runs[-1][0] == kind and kind not in ("heading", "image"):
            runs[-1][1].append(line)
        else:
            runs.append((kind, [line]))
    return runs


def _image(line: str, image_dir) -> str:
    m = _IMAGE.match(line.strip())
    path = Path(image_dir or ".") / m["src"]
    try:
        return png_img(path.read_bytes(), m["alt"])
    except OSError:
        return f"<p><em>figure {html.escape(m['src'])} was not written</em></p>"


def markdown_to_html(text: str, image_dir=None) -> tuple[str, list[tuple[int, str, str]]]:
    """The HTML of a Markdown report and its headings (level, id, text) for the contents list.

    Parameters
    ----------
    text : str
        Markdown (the subset in the module docstring).
    image_dir : path, optional
        Folder the image paths are relative to; each image is embedded. An
        image that cannot be read becomes a visible note, not a broken reference.
    """
    out, headings, used = [], [], set()
    for block in re.split(r"\n\s*\n", text.strip()):
        for kind, lines in _runs([ln for ln in block.splitlines() if ln.strip()]):
            if kind == "heading":
                first = lines[0].strip()
                level = len(first) - len(first.lstrip("#"))
                title = first[level:].strip()
                slug = _slug(title, used)
                headings.append((level, slug, title))
                out.append(f'<h{level} id="{slug}">{_inline(title)}</h{level}>')
            elif kind == "table" and len(lines) >= 2:
                out.append(_table(lines))
            elif kind == "list":
                out.append("<ul>" + "".join(f"<li>{_inline(ln.lstrip()[2:])}</li>" for ln in lines) + "</ul>")
            elif kind == "image":
                out.append(_image(lines[0], image_dir))
            else:
                out.append("<p>" + " ".join(_inline(ln.strip()) for ln in lines) + "</p>")
    return "\n".join(out), headings


def study_report_html(markdown: str, out_dir, data_file=None, default_title: str = "bushframe study") -> str:
    """``report.html`` of ``bushframe study`` (and ``compare``): its report.md as a page, the figures of
    ``out_dir`` embedded; the title is the first level-1 heading (else ``default_title``)."""
    body, headings = markdown_to_html(markdown, image_dir=out_dir)
    title = next((t for level, _, t in headings if level == 1), default_title)
    return html_page(title, body, headings, provenance(data_file))


def html_page(title: str, body: str, headings: list[tuple[int, str, str]], prov: dict[str, str]) -> str:
    """A complete page: style, ``title``, a contents list of the level-2/3 ``headings``, ``body``, provenance."""
    items, open_sub = [], False
    for level, slug, text in headings:
        if level == 2:
            if open_sub:
                items.append("</ol></li>")
                open_sub = False
            items.append(f'<li><a href="#{slug}">{_inline(text)}</a>')
            items.append("<ol>")
            open_sub = True
        elif level == 3 and open_sub:
            items.append(f'<li><a href="#{slug}">{_inline(text)}</a></li>')
    if open_sub:
        items.append("</ol></li>")
    items.append('<li><a href="#provenance">Provenance</a></li>')
    contents = '<nav class="contents"><strong>Contents</strong><ol>' + "".join(items) + "</ol></nav>"
    contents = contents.replace("<ol></ol>", "")
    rows = "".join(f"<tr><th>{html.escape(k)}</th><td>{html.escape(str(v))}</td></tr>" for k, v in prov.items())
    prov_html = f'<h2 id="provenance">Provenance</h2>\n<table class="provenance">{rows}</table>'
    # the contents list goes after the first heading (the title) when the body starts with one
    head, _, rest = body.partition("\n")
    if head.startswith("<h1"):
        body = head + "\n" + contents + "\n" + rest
    else:
        body = f"<h1>{html.escape(title)}</h1>\n{contents}\n{body}"
    return (f'<!DOCTYPE html>\n<html lang="en">\n<head>\n<meta charset="utf-8">\n'
            f'<meta name="viewport" content="width=device-width, initial-scale=1">\n'
            f"<title>{html.escape(title)}</title>\n<style>{_STYLE}</style>\n</head>\n<body>\n<main>\n{body}\n"
            f"{prov_html}\n</main>\n</body>\n</html>\n")


def _fmt(v, spec: str = ".5g") -> str:
    return "-" if v is None else format(v, spec)


def _fit_section(key: str | None, fit: dict) -> list[str]:
    """Markdown of one fit of a fit.json: stop reason, RMS error, parameters."""
    title = f"Fit at {key}" if key else "Fit"
    L = [f"## {title}", f"{fit.get('message', '')} after {fit.get('iterations', '-')} iterations, "
         f"{fit.get('function_evaluations', '-')} evaluations, {_fmt(fit.get('elapsed_s'), '.2f')} s; "
         f"method `{fit.get('method', '')}`; RMS error (eq. 13) normalised by "
         f"K0 = {_fmt(fit.get('K0_n_per_m'), '.6g')} N/m."]
    rms = fit.get("rms_error") or {}
    L.append("| amplitude | RMS error at the start | RMS error fitted |\n|---|---|---|\n" + "\n".join(
        f"| {a} | {_fmt(None if (fit.get('rms_error_start') or {}).get(a) is None else 100 * fit['rms_error_start'][a], '.2f')} % "
        f"| {_fmt(None if v is None else 100 * v, '.2f')} % |" for a, v in rms.items()))
    rows = ["| parameter | start | fitted | std. error | note |", "|---|---|---|---|---|"]
    for name, p in (fit.get("parameters") or {}).items():
        note = ", ".join(x for x in (f"on {p['at_bound']} bound" if p.get("at_bound") else "",
                                     "" if p.get("identifiable", True) else "not identifiable") if x)
        rows.append(f"| {name} | {_fmt(p.get('start'))} | {_fmt(p.get('value'))} | {_fmt(p.get('stderr'), '.3g')} "
                    f"| {note} |")
    L.append("\n".join(rows))
    notes = [c.get("text", "") for c in fit.get("non_identifiable") or []] + list(fit.get("notes") or [])
    if notes:
        L.append("\n".join(f"- {n}" for n in notes))
    return L


def fit_report_html(record: dict, out_dir, data_file=None) -> str:
    """The page ``bushframe fit`` writes beside fit.json: summary, parameters, fit.png, provenance.

    Parameters
    ----------
    record : dict
        The content of fit.json.
    out_dir : path
        The fit's folder (fit.png is read from it when present).
    data_file : path, optional
        The measured data file (hashed for the provenance).
    """
    per_amp = bool(record.get("per_amplitude"))
    model = record.get("model")
    model_name = model.get("name", "") if isinstance(model, dict) else str(model or "")
    L = [f"# bushframe fit: model {model_name}"]
    fits = record.get("fits") if per_amp else None
    first = next(iter(fits.values())) if fits else record
    L.append(f"Data `{first.get('data', data_file or '')}`, method `{record.get('method', '')}`"
             + (", one parameter set per amplitude." if per_amp else ", one parameter set for all amplitudes."))
    if (Path(out_dir) / "fit.png").is_file():
        L += ["## Fitted model against the data", "![fit.png](fit.png)"]
    for key, fit in (fits.items() if fits else [(None, record)]):
        L += _fit_section(key, fit)
    files = record.get("fitted_files") or {}
    if files:
        L += ["## Files", "\n".join(f"- `{v}` ({k})" if isinstance(files, dict) else f"- `{v}`"
                                     for k, v in (files.items() if isinstance(files, dict) else enumerate(files)))]
    body, headings = markdown_to_html("\n\n".join(L), image_dir=out_dir)
    command = record.get("command")
    return html_page(f"bushframe fit: model {model_name}", body, headings,
                     provenance(data_file, command if isinstance(command, list) else None))

"""Golden outputs: a refactor changes no number.

``tests/golden/golden-*.json`` hold, for every shipped model and method, the
``stiffness.csv`` text and the full-precision ``K`` recorded before a
refactor (``python tests/golden/make_golden.py`` writes them; read its
docstring before regenerating). Every point must agree to 1e-12 relative and
the CSV text must be identical.
"""
from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent / "golden"
_spec = importlib.util.spec_from_file_location("make_golden", HERE / "make_golden.py")
golden = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(golden)

CASES = [(m, meth) for m in golden.MODELS for meth in golden.METHODS]


def _recorded(grid: str) -> dict:
    return json.loads(golden.path_of(grid).read_text())


@pytest.mark.parametrize("model,method", CASES, ids=[f"{m}-{k}" for m, k in CASES])
def test_quick_grid_matches_golden(model, method):
    old = _recorded("quick")[f"{model}:{method}"]
    assert golden.compare(old, golden.compute(model, method, "quick")) == []


@pytest.mark.slow
@pytest.mark.parametrize("model,method", CASES, ids=[f"{m}-{k}" for m, k in CASES])
def test_default_sweep_matches_golden(model, method):
    old = _recorded("full")[f"{model}:{method}"]
    assert golden.compare(old, golden.compute(model, method, "full")) == []


def test_compare_detects_a_change():
    """The comparison itself fails on a change of 1e-10 in one K and on a flipped flag."""
    rec = _recorded("quick")["IV-1:hb"]
    moved = dict(rec, K_re=[rec["K_re"][0] * (1 + 1e-10)] + rec["K_re"][1:])
    assert any("K differs" in p for p in golden.compare(rec, moved))
    flipped = dict(rec, converged=[not rec["converged"][0]] + rec["converged"][1:])
    assert "converged flags differ" in golden.compare(rec, flipped)


def test_compare_checks_the_recorded_csv_columns_and_allows_added_ones():
    """A cell of a recorded column that changes is a difference; a column added after the record is not."""
    rec = _recorded("quick")["IV-1:hb"]
    lines = rec["csv"].splitlines()
    added = dict(rec, csv="\n".join([lines[0] + ",extra"] + [l + ",1" for l in lines[1:]]) + "\n")
    assert golden.compare(rec, added) == []
    cells = lines[1].split(",")
    cells[3] = cells[3][:-1] + ("1" if cells[3][-1] != "1" else "2")
    changed = dict(rec, csv="\n".join([lines[0], ",".join(cells)] + lines[2:]) + "\n")
    assert golden.compare(rec, changed) == ["stiffness.csv text differs"]
    dropped = dict(rec, csv="\n".join(",".join(l.split(",")[:-1]) for l in lines) + "\n")
    assert golden.compare(rec, dropped) == ["stiffness.csv text differs"]

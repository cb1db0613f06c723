"""Record (or check) golden outputs of every shipped model under every method.

A refactor changes no number: this script writes, for each file in
``model_defs/`` and each method (``tf``, ``rk4gl``, ``rk4gl-rest``, ``hb``), the
``stiffness.csv`` text the CLI would write and the full-precision complex
``K`` per point, on two grids:

* ``quick``: 2 amplitudes x 6 frequencies, RK4/GL at N_h = 64 (the default
  test run compares these, ``tests/test_golden.py``);
* ``full``: the CLI's default 4 x 50 sweep with the model's default settings
  (compared by the slow test).

Usage::

    python tests/golden/make_golden.py            # write tests/golden/*.json
    python tests/golden/make_golden.py --check    # compare, exit 1 on a difference

Regenerate only for a change that is meant to change numbers, and say so in
the commit (with the independent check that shows the new numbers are right).

``rk4gl-rest`` is RK4/GL started from rest (``RK4GLSettings(start="rest")``,
the paper's start and the default before the periodic start): its records
are the RK4/GL records made before the periodic start became the default,
and must stay bit-identical.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
MODELS = ["I", "II", "III", "IV-0", "IV-1", "IV-2"]
METHODS = ["tf", "rk4gl", "rk4gl-rest", "hb"]
GRIDS = {
    "quick": {"amplitudes_mm": [0.1, 2.0], "freqs_hz": [1.0, 5.0, 10.0, 15.0, 30.0, 50.0],
              "points_per_period": 64},
    "full": {"amplitudes_mm": [0.1, 0.5, 1.0, 2.0], "freqs_hz": [float(f) for f in range(1, 51)],
             "points_per_period": None},
}


def compute(model_name: str, method: str, grid: str) -> dict:
    """The golden record of one model, method and grid (settings as the CLI builds them)."""
    from bushframe.model import load_model
    from bushframe.output import stiffness_csv_text
    from bushframe.sweep import default_settings, run

    g = GRIDS[grid]
    model = load_model(ROOT / "model_defs" / f"{model_name}.yaml")
    solver = "rk4gl" if method == "rk4gl-rest" else method
    settings = default_settings(model, solver) if solver != "tf" else None
    if solver == "rk4gl" and g["points_per_period"] is not None:
        settings.points_per_period = g["points_per_period"]
    if method == "rk4gl-rest":
        settings.start = "rest"
    res = run(model, np.array(g["amplitudes_mm"]) * 1e-3, np.array(g["freqs_hz"]), solver, settings)
    return {"model": model_name, "method": method, "grid": grid,
            "K_re": [float(k.real) for k in res.K], "K_im": [float(k.imag) for k in res.K],
            "converged": [bool(c) for c in res.converged],
            "csv": stiffness_csv_text(res)}


def path_of(grid: str) -> Path:
    return HERE / f"golden-{grid}.json"


def compare(old: dict, new: dict, rtol: float = 1e-12) -> list[str]:
    """Differences between two golden records (empty when equal to ``rtol``)."""
    problems = []
    if old["converged"] != new["converged"]:
        problems.append("converged flags differ")
    Ko = np.array(old["K_re"]) + 1j * np.array(old["K_im"])
    Kn = np.array(new["K_re"]) + 1j * np.array(new["K_im"])
    both = np.isfinite(Ko) & np.isfinite(Kn)
    if not np.array_equal(np.isfinite(Ko), np.isfinite(Kn)):
        problems.append("finite K at different points")
    if np.any(both):
        rel = np.abs(Ko[both] - Kn[both]) / np.abs(Ko[both])
        if rel.max() > rtol:
            problems.append(f"K differs by up to {rel.max():.3g} (relative)")
    if old["csv"] != new["csv"]:
        problems.append("stiffness.csv text differs")
    return problems


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true", help="compare with the recorded goldens")
    ap.add_argument("--grid", choices=list(GRIDS), action="append", help="grid(s) (default: all)")
    ap.add_argument("--method", choices=METHODS, action="append", help="method(s) (default: all)")
    args = ap.parse_args(argv)
    bad = 0
    for grid in args.grid or list(GRIDS):
        methods = args.method or METHODS
        records = {f"{m}:{meth}": compute(m, meth, grid) for m in MODELS for meth in methods}
        if args.check:
            old = json.loads(path_of(grid).read_text())
            for key, rec in records.items():
                probs = compare(old[key], rec)
                print(f"{grid} {key}: {'ok' if not probs else '; '.join(probs)}")
                bad += bool(probs)
        else:
            if args.method and path_of(grid).exists():   # keep the other methods' records
                records = {**json.loads(path_of(grid).read_text()), **records}
            path_of(grid).write_text(json.dumps(records, indent=0) + "\n")
            print(f"wrote {path_of(grid)}")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())

"""Benchmarks of the fitter (pytest-benchmark).

* ``jacobian``: one finite-difference Jacobian of a joint fit, all
  perturbed parameter sets in ONE batched evaluation (rows = sets x points)
  against one evaluation per set, for model II (tf, 9 free parameters, the
  200-point shipped data set) and model IV-1 (rk4gl and, when available, hb;
  10 free parameters, 2 amplitudes x 10 frequencies);
* ``fit``: the per-amplitude fit of model II to the shipped data set (tf);
* ``hb_jacobian_warm``: one LM Jacobian of the IV-1 hb fit (k_r, eta_c,
  mu_c, xi_R; 0.1 and 2 mm x 50 frequencies of the shipped data; step
  2e-3 in both), the perturbed sets solved cold (full refinement,
  ``warm_start=False``) or warm-started from the base evaluation's state
  (the default).

Run::

    python -m pytest benchmarks/bench_fit.py --benchmark-enable -q
    PYTHONPATH=. python benchmarks/bench_fit.py          # table: batched vs one set per call

The script prints wall time per Jacobian and the speed-up of batching.
"""
from __future__ import annotations

import sys
import time

import numpy as np
import pytest

from bushframe.data import load_measured
from bushframe.fit import Evaluator, _Problem, _scaling, fit, hb_available, resolve_vary, static_stiffness
from bushframe.model import load_model

from conftest import MODEL_DEFS, ROOT

__all__ = ["jacobian_sets", "time_jacobian", "table"]

DATA = ROOT / "examples" / "data" / "measured_dynamic_stiffness.csv"


def jacobian_sets(model, keys, step=1e-3):
    """The forward-difference parameter sets of one Jacobian: each free parameter up by ``step`` (relative)."""
    vals = {e.key: e.value for e in model.parameters.entries()}
    return [{k: vals[k] * (1 + step)} for k in keys]


def _case(name, method):
    model = load_model(MODEL_DEFS / f"{name}.yaml")
    if method == "tf":
        d = load_measured(DATA)
        amp, freq = d.amplitude_pp_m, d.frequency_hz
    else:
        amp = np.repeat([1e-4, 2e-3], 10)
        freq = np.tile(np.linspace(2.0, 47.0, 10), 2)
    keys = resolve_vary(model)
    return Evaluator(model, amp, freq, method), jacobian_sets(model, keys)


def time_jacobian(name, method, batched=True):
    """Wall time [s] of one Jacobian's model evaluations (batched or one call per set)."""
    ev, sets = _case(name, method)
    t0 = time.perf_counter()
    if batched:
        b = ev.evaluate(sets)
        assert b.ok.all()
    else:
        for s in sets:
            assert ev.evaluate([s]).ok.all()
    return time.perf_counter() - t0


CASES = [("II", "tf"), ("IV-1", "rk4gl")] + ([("IV-1", "hb")] if hb_available() else [])


@pytest.mark.parametrize("name, method", CASES)
@pytest.mark.parametrize("batched", [True, False], ids=["batched", "per-set"])
def test_jacobian(benchmark, name, method, batched):
    ev, sets = _case(name, method)

    def run():
        if batched:
            return ev.evaluate(sets)
        return [ev.evaluate([s]) for s in sets]
    benchmark.pedantic(run, rounds=1 if method != "tf" else 5, iterations=1)
    benchmark.extra_info.update(model=name, method=method, sets=len(sets), points=ev.n)


def test_fit_II_per_amplitude(benchmark):
    model = load_model(MODEL_DEFS / "II.yaml")
    data = load_measured(DATA)
    keys = [k for k in resolve_vary(model) if k != "I_i"]
    res = benchmark.pedantic(lambda: fit(model, data, vary=keys, per_amplitude=True), rounds=3, iterations=1)
    assert res.success
    benchmark.extra_info.update(rms={f"{a * 1e3:g}mm": v for a, v in res.rms.items()})


def hb_jacobian_problem(warm: bool, keys=("k_r", "eta_c", "mu_c", "xi_R")):
    """The fitter's problem for IV-1 (hb, default settings) at 0.1 and 2 mm, its base already evaluated."""
    model = load_model(MODEL_DEFS / "IV-1.yaml")
    d = load_measured(DATA)
    sel = np.isin(np.round(d.amplitude_pp_m * 1e3, 6), [0.1, 2.0])
    ev = Evaluator(model, d.amplitude_pp_m[sel], d.frequency_hz[sel], "hb")
    scl, _ = _scaling(model, list(keys))
    prob = _Problem(ev, scl, d.K[sel], static_stiffness(model, d), 2e-3, warm_start=warm)
    u0 = np.zeros(len(keys))
    prob.fun(u0)
    return prob, u0


@pytest.mark.skipif(not hb_available(), reason="bushframe.solvers.hb not available")
@pytest.mark.parametrize("warm", [False, True], ids=["cold", "warm"])
def test_hb_jacobian_warm(benchmark, warm):
    benchmark.group = "fit Jacobian, IV-1 hb, 4 sets x 100 points"
    prob, u0 = hb_jacobian_problem(warm)
    J = benchmark.pedantic(lambda: prob.jac(u0), rounds=3, iterations=1)
    assert np.all(np.isfinite(J))
    benchmark.extra_info.update(warm=warm, sets=len(u0), points=prob.ev.n)


def table(cases=CASES) -> str:
    """Markdown table of one Jacobian's evaluation time, batched and per set."""
    lines = ["| model | method | sets x points | batched [s] | one set per call [s] | speed-up |",
             "|---|---|---|---|---|---|"]
    for name, method in cases:
        ev, sets = _case(name, method)
        tb = time_jacobian(name, method, True)
        ts = time_jacobian(name, method, False)
        lines.append(f"| {name} | {method} | {len(sets)} x {ev.n} | {tb:.3f} | {ts:.3f} | {ts / tb:.1f} |")
    return "\n".join(lines)


if __name__ == "__main__":  # pragma: no cover
    sys.path.insert(0, str(ROOT / "benchmarks"))
    print(table())

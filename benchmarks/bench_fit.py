"""Benchmarks of the fitter (pytest-benchmark): today's fitter against the fitter before sensitivities.

"legacy" is :meth:`FitOptions.legacy() <bushframe.fit.FitOptions.legacy>`, the
fitter as it was before solver sensitivities (batched finite-difference
Jacobians, warm-started for hb; every residual refined from scratch; the
file's start values; no static datum; weak combinations only reported),
kept reachable for exactly this comparison. Each case runs legacy first and
records the ratio legacy/new of the same session in ``extra_info``:

* ``jacobian``: one LM Jacobian of the IV-1 hb fit (10 free parameters x
  the 200 points of the shipped data): finite differences, the perturbed sets
  warm-started from the base state, against the implicit-function-theorem
  sensitivities of one solve (``Solver.solve(..., sensitivities=...)``);
* ``fit_IV-1``: ``bushframe fit model_defs/IV-1.yaml --data
  examples/data/measured_dynamic_stiffness.csv`` (every amplitude, every
  ``vary`` parameter) through :func:`bushframe.fit.fit`; the legacy fit takes
  minutes (run with ``-k "not legacy"`` to skip it, the ratio is then missing);
* ``fit_IV-1_small``: the tutorial's IV-1 fit (k_r, eta_c, mu_c, xi_R at 0.1 and
  2 mm);
* ``fit_II``: the per-amplitude fit of model II (tf) to the shipped data.

Run::

    python -m pytest benchmarks/bench_fit.py --benchmark-enable -q -s
"""
from __future__ import annotations

import time

import numpy as np
import pytest

from bushframe.data import load_measured
from bushframe.fit import Evaluator, FitOptions, _Problem, _scaling, fit, hb_available, resolve_vary, static_stiffness
from bushframe.model import load_model

from conftest import MODEL_DEFS, ROOT

DATA = ROOT / "examples" / "data" / "measured_dynamic_stiffness.csv"
MODES = ["legacy", "new"]

pytestmark = pytest.mark.skipif(not hb_available(), reason="bushframe.solvers.hb not available")


def _record(benchmark, shared_results, case: str, mode: str, seconds: float, **info) -> None:
    """Store this mode's time; on the new mode, the ratio legacy/new measured in this session."""
    shared_results[(case, mode)] = seconds
    benchmark.extra_info.update(mode=mode, seconds=seconds, **info)
    old = shared_results.get((case, "legacy"))
    if mode == "new" and old:
        benchmark.extra_info["speedup_vs_legacy"] = old / seconds
        print(f"\n{case}: legacy {old:.2f} s, new {seconds:.2f} s, ratio {old / seconds:.1f}")


def _timed(benchmark, fn, rounds: int = 1):
    out = {}

    def run():
        t0 = time.perf_counter()
        out["value"] = fn()
        out["seconds"] = time.perf_counter() - t0
    benchmark.pedantic(run, rounds=rounds, iterations=1)
    return out["value"], benchmark.stats.stats.min if benchmark.stats else out["seconds"]


def iv1_problem(mode: str):
    """The IV-1 hb problem on all 200 points, base already evaluated (legacy: FD; new: sensitivities)."""
    model = load_model(MODEL_DEFS / "IV-1.yaml")
    d = load_measured(DATA)
    keys = resolve_vary(model)
    ev = Evaluator(model, d.amplitude_pp_m, d.frequency_hz, "hb")
    scl, _ = _scaling(model, keys)
    if mode == "legacy":
        prob = _Problem(ev, scl, d.K, static_stiffness(model, d), 5e-4, warm_start=True)
    else:
        prob = _Problem(ev, scl, d.K, static_stiffness(model, d), 5e-4, jacobian="solver", discretisation="fixed")
    return prob, np.zeros(len(keys))


@pytest.mark.parametrize("mode", MODES)
def test_jacobian(benchmark, shared_results, mode):
    """One LM Jacobian of the IV-1 fit: FD (warm) after a residual vs one solve with sensitivities."""
    benchmark.group = "fit Jacobian, IV-1 hb, 10 parameters x 200 points"

    def one():
        prob, u0 = iv1_problem(mode)
        prob.fun(u0)                                  # the residual (cold)
        u1 = u0 + 0.01                                # an LM step: residual + Jacobian there
        prob.fun(u1)
        return prob.jac(u1)
    J, _ = _timed(benchmark, one, rounds=2)
    assert np.all(np.isfinite(J))
    _record(benchmark, shared_results, "jacobian", mode, benchmark.stats.stats.min)


def _fit_case(case: str, mode: str):
    d = load_measured(DATA)
    opts = FitOptions.legacy() if mode == "legacy" else FitOptions()
    if case == "fit_IV-1":
        model = load_model(MODEL_DEFS / "IV-1.yaml")
        return lambda: fit(model, d, options=opts)
    if case == "fit_IV-1_small":
        model = load_model(MODEL_DEFS / "IV-1.yaml")
        return lambda: fit(model, d, vary=["k_r", "eta_c", "mu_c", "xi_R"], amplitudes=[1e-4, 2e-3], options=opts)
    model = load_model(MODEL_DEFS / "II.yaml")
    keys = [k for k in resolve_vary(model) if k != "I_i"]
    return lambda: fit(model, d, vary=keys, per_amplitude=True, options=opts)


@pytest.mark.parametrize("case", ["fit_IV-1", "fit_IV-1_small", "fit_II"])
@pytest.mark.parametrize("mode", MODES)
def test_fit(benchmark, shared_results, case, mode):
    benchmark.group = case
    res, _ = _timed(benchmark, _fit_case(case, mode), rounds=1 if case.startswith("fit_IV-1") else 3)
    rms = {f"{a * 1e3:g}mm": v for a, v in res.rms.items()}
    _record(benchmark, shared_results, case, mode, benchmark.stats.stats.min, rms=rms, cost=getattr(res, "cost", None))


def hb_jacobian_problem(warm: bool, keys=("k_r", "eta_c", "mu_c", "xi_R")):
    """The finite-difference problem for IV-1 (hb, default settings) at 0.1 and 2 mm, its base already evaluated."""
    model = load_model(MODEL_DEFS / "IV-1.yaml")
    d = load_measured(DATA)
    sel = np.isin(np.round(d.amplitude_pp_m * 1e3, 6), [0.1, 2.0])
    ev = Evaluator(model, d.amplitude_pp_m[sel], d.frequency_hz[sel], "hb")
    scl, _ = _scaling(model, list(keys))
    prob = _Problem(ev, scl, d.K[sel], static_stiffness(model, d), 2e-3, warm_start=warm)
    u0 = np.zeros(len(keys))
    prob.fun(u0)
    return prob, u0


@pytest.mark.parametrize("warm", [False, True], ids=["cold", "warm"])
def test_hb_jacobian_warm(benchmark, warm):
    """Finite-difference Jacobians (jacobian="fd"): perturbed sets solved cold or warm-started from the base."""
    benchmark.group = "fit Jacobian, IV-1 hb, 4 sets x 100 points"
    prob, u0 = hb_jacobian_problem(warm)
    J = benchmark.pedantic(lambda: prob.jac(u0), rounds=3, iterations=1)
    assert np.all(np.isfinite(J))
    benchmark.extra_info.update(warm=warm, sets=len(u0), points=prob.ev.n)

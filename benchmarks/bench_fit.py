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

Every case also checks its result against a reference computed in the same
test (outside the timed part): the Jacobian against central differences of
the residual at the discretisation the solver sensitivities use; every fit
against an independent re-solve of its fitted model (the solver contract,
its default settings) with eq. (13) recomputed here, and against the start
model's RMS error on the same points (the fit must lower the mean error).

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
from bushframe.solvers import get_solver

from conftest import MODEL_DEFS, ROOT, full_or_quick, quick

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
    benchmark.pedantic(run, rounds=full_or_quick(rounds, 1), iterations=1)
    # with --benchmark-disable (quick mode) pytest-benchmark keeps no stats: the one run's own time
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
    J, seconds = _timed(benchmark, one, rounds=2)
    assert np.all(np.isfinite(J))
    err = _jacobian_error(J)
    # sensitivities: the derivative of the same discretisation (1e-4, as tests/test_fit_sensitivity.py);
    # finite differences of re-solved points carry their step's truncation and the resolution's jumps
    assert err < (1e-4 if mode == "new" else 5e-2), err
    _record(benchmark, shared_results, "jacobian", mode, seconds, max_column_error=err)


def _jacobian_error(J: np.ndarray, h: float = 1e-5) -> float:
    """Largest column error of ``J`` relative to the column's scale, against central differences of the
    residual at the fixed discretisation of the sensitivity problem (the reference, not timed)."""
    prob, u0 = iv1_problem("new")
    prob.fun(u0)                                      # the same path as the timed Jacobian: its discretisation
    u1 = u0 + 0.01
    prob.fun(u1)
    worst = 0.0
    for j in range(len(u1)):
        up, um = u1.copy(), u1.copy()
        up[j] += h
        um[j] -= h
        fd = (prob.fun(up) - prob.fun(um)) / (2 * h)
        scale = max(np.max(np.abs(fd)), 1e-12)
        worst = max(worst, float(np.max(np.abs(J[:, j] - fd)) / scale))
    return worst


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
    if quick() and mode == "legacy" and case == "fit_IV-1":
        pytest.skip("quick mode: the legacy fitter's full IV-1 fit takes minutes (its new counterpart runs, "
                    "and the legacy fitter runs in fit_IV-1_small and fit_II)")
    benchmark.group = case
    res, seconds = _timed(benchmark, _fit_case(case, mode), rounds=1 if case.startswith("fit_IV-1") else 3)
    rms = {f"{a * 1e3:g}mm": v for a, v in res.rms.items()}
    fitted, start = _reference_rms(res)
    for a, v in res.rms.items():          # the reported RMS is that of the fitted model, re-solved
        assert v == pytest.approx(fitted[a], rel=5e-3, abs=2e-4), (a, v, fitted[a])
    assert np.mean(list(fitted.values())) < np.mean(list(start.values())), (fitted, start)
    target = {}
    if case == "fit_IV-1" and mode == "new":
        # issue 11: k_r physical (the fitter before it ended at 14.7 N/m on its bound) ...
        k_r = res.parameters["k_r"]
        assert k_r.value > 1e5 and not k_r.at_bound, k_r
        # ... and the RMS of that fitter (9.68 / 10.22 / 5.50 / 24.91 %, k_r unphysical): recorded, not asserted
        # (with the static datum the fit ends about 0.5 points above it at 0.1 and 2 mm; see the report)
        target = {f"{a * 1e3:g}mm": fitted[a] / before
                  for a, before in {1e-4: 0.0968, 5e-4: 0.1022, 1e-3: 0.0550, 2e-3: 0.2491}.items()}
        print(f"\nfit_IV-1 RMS / issue-11 baseline per amplitude: {target}")
    _record(benchmark, shared_results, case, mode, seconds, rms=rms, cost=getattr(res, "cost", None),
            rms_resolved={f"{a * 1e3:g}mm": v for a, v in fitted.items()},
            rms_start={f"{a * 1e3:g}mm": v for a, v in start.items()}, rms_over_issue_baseline=target)


def _model_rms(model, amps, freqs, K_meas, K0: float, method: str) -> dict:
    """Eq. (13) per amplitude of ``model`` solved at the points by the solver contract (default settings)."""
    asm = model.assembly()
    prep = asm.prepare(model.parameters.evaluate(amps), amps.size)
    res = get_solver(method)().solve(asm, prep, freqs, amps)
    assert res.converged.all(), res.message
    out = {}
    for a in np.unique(amps):
        sel = amps == a
        out[float(a)] = float(np.sqrt(np.mean(np.abs(res.K[sel] - K_meas[sel]) ** 2)) / K0)
    return out


def _reference_rms(res):
    """(fitted, start) RMS per amplitude, recomputed outside the fitter (not timed)."""
    fits = res.results if hasattr(res, "results") else {None: res}
    fitted, start = {}, {}
    for r in fits.values():
        amps, freqs, K = np.asarray(r.amplitude_m), np.asarray(r.frequency_hz), np.asarray(r.K_meas)
        fitted.update(_model_rms(r.model, amps, freqs, K, r.K0, r.method))
        start.update(_model_rms(r.start_model, amps, freqs, K, r.K0, r.method))
    return fitted, start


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


#: models of the sensitivity-cost benchmark: IV-1 (10 parameters) and the compare tutorial's dual-track variant (15)
SENS_MODELS = {"IV-1": MODEL_DEFS / "IV-1.yaml",
               "IV-2-dual-track": ROOT / "examples" / "variants" / "IV-2-dual-track.yaml"}


@pytest.mark.parametrize("name", list(SENS_MODELS))
@pytest.mark.parametrize("part", ["solve", "solve+sensitivities"])
def test_hb_sensitivity_cost(benchmark, shared_results, name, part):
    """What a fit evaluation costs: one warm HB solve of the shipped data's points at a fixed discretisation
    (as the fitter's residual), alone and with ``dK/dtheta`` for every varied parameter; the ratio of the two
    in this session is the price of the sensitivities. The sensitivities are checked against central
    differences of warm re-solves of two parameters (outside the timed part)."""
    benchmark.group = f"fit evaluation, {name} hb: solve vs solve with sensitivities"
    model = load_model(SENS_MODELS[name])
    d = load_measured(DATA)
    keep = full_or_quick(slice(None), slice(0, None, 10))
    amp, freq = d.amplitude_pp_m[keep], d.frequency_hz[keep]
    asm = model.assembly()
    vals = model.parameters.evaluate(amp)
    prep = asm.prepare(vals, amp.size)
    names = sorted({b for el in model.network.elements for b in el.bindings.values()
                    if isinstance(b, str) and b in {e.name for e in model.parameters.entries() if e.vary}})
    targets = {n: {i: k for i, el in enumerate(asm.network.elements) for k, b in el.bindings.items() if b == n}
               for n in names}
    cls = get_solver("hb")
    first = cls(cls.Settings()).solve(asm, prep, freq, amp)
    assert first.converged.all(), first.message
    warm = cls(cls.Settings().replace(warm_refine=False, warm_fallback=False))
    sens = targets if part == "solve+sensitivities" else None
    res = benchmark.pedantic(lambda: warm.solve(asm, prep, freq, amp, start=first.state, sensitivities=sens),
                             rounds=full_or_quick(5, 1), iterations=1, warmup_rounds=full_or_quick(1, 0))
    assert res.converged.all(), res.message
    seconds = benchmark.stats.stats.median if benchmark.stats else float("nan")
    shared_results[("sens", name, part)] = seconds
    benchmark.extra_info.update(parameters=len(names), points=int(amp.size), seconds=seconds)
    base = shared_results.get(("sens", name, "solve"))
    if sens is None:
        return
    if base:
        benchmark.extra_info["ratio_to_solve"] = seconds / base
        print(f"\n{name}: solve {base:.3f} s, with {len(names)} sensitivities {seconds:.3f} s, "
              f"ratio {seconds / base:.2f}")
    for n in names[:1] + names[-1:]:             # reference: central differences of warm re-solves
        h = 1e-5
        K = []
        for sg in (1.0, -1.0):
            v2 = dict(vals)
            v2[n] = vals[n] * (1 + sg * h)
            K.append(warm.solve(asm, asm.prepare(v2, amp.size), freq, amp, start=first.state).K)
        fd = (K[0] - K[1]) / (2 * h * vals[n])
        err = np.max(np.abs(res.sensitivities[n] - fd)) / np.max(np.abs(fd))
        assert err < 1e-3, (n, err)

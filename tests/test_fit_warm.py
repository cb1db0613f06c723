"""Warm starts of harmonic balance (``solve_hb(start=...)``) and the fitter's warm-started Jacobian.

* a converged state restarts in one Newton iteration to the same K,
* a state from nearby parameters converges to the cold solution of the same
  discretisation (H, M),
* failed warm rows fall back to a cold solve (or are reported), Ctrl-C keeps
  the finished rows and their states,
* the fit Jacobian (forward differences, warm-started perturbed sets) agrees
  with central-difference references, in one batched solver call.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from bushframe.data import MeasuredData
from bushframe.errors import SolverInterrupted
from bushframe.fit import _DIFF_STEPS, Evaluator, FitOptions, _Problem, _scaling, fit
from bushframe.model import load_model
from bushframe.solvers import SteadyState
from bushframe.solvers.hb import HBSettings, HBStart, solve_hb

from conftest import MODEL_DEFS

ST = HBSettings(k_tol=1e-4)           #: the fitter's default resolution
AMPS = np.repeat([1e-4, 2e-3], 5)     #: 0.1 and 2 mm peak-to-peak [m]
FREQS = np.tile([2.0, 8.0, 15.0, 27.0, 45.0], 2)   #: [Hz]
KEYS = ["k_r", "eta_c", "mu_c", "xi_R"]


@pytest.fixture(scope="module")
def iv1():
    return load_model(MODEL_DEFS / "IV-1.yaml")


def _solve(model, start=None, **kw):
    asm = model.assembly()
    prep = asm.prepare(model.parameters.evaluate(AMPS), AMPS.size)
    return solve_hb(asm, prep, FREQS, AMPS, kw.pop("settings", ST), start=start, **kw)


@pytest.fixture(scope="module")
def base(iv1):
    r = _solve(iv1)
    assert r.converged.all()
    return r


def _nearby(model, rel=2e-3):
    return model.with_values({k: model.parameters[k].value * (1 + rel) for k in KEYS}, origin="test")


# --------------------------------------------------------------------------- solve_hb
def test_result_carries_the_state_of_converged_rows(base):
    s = base.state
    assert isinstance(s, HBStart) and len(s) == AMPS.size and s.has.all()
    assert np.array_equal(s.harmonics, base.diagnostics["harmonics"])
    assert np.array_equal(s.samples, base.diagnostics["samples"])
    for b in range(AMPS.size):
        assert s.Z[b].shape[-1] == 2 * s.harmonics[b] + 1 and s.Y[b].shape[0] == s.samples[b]
    # a result built without a state has none (state defaults to None)
    assert SteadyState("hb", base.K, base.converged, base.reason, base.message).state is None


def test_warm_start_at_the_same_parameters_is_a_fixed_point(iv1, base):
    """(a) From its own converged state a row needs at most 2 Newton iterations and returns the same K."""
    r = _solve(iv1, start=base.state, refine=False)
    assert r.converged.all() and r.diagnostics["warm_start"].all()
    assert r.diagnostics["iterations"].max() <= 2
    assert np.max(np.abs(r.K - base.K) / np.abs(base.K)) < 1e-10
    assert np.array_equal(r.diagnostics["harmonics"], base.diagnostics["harmonics"])
    assert np.array_equal(r.diagnostics["samples"], base.diagnostics["samples"])
    assert np.isnan(r.diagnostics["k_change"]).all()     # no refinement was made


def test_warm_start_from_nearby_parameters_matches_the_cold_solve_of_its_discretisation(iv1, base):
    """(b) Parameters 0.2 % away: converged, a few iterations, K equal to a cold solve at the same (H, M)."""
    near = _nearby(iv1)
    r = _solve(near, start=base.state, refine=False)
    assert r.converged.all() and r.diagnostics["warm_start"].all()
    assert r.diagnostics["iterations"].max() <= 5
    H, M = base.state.harmonics, base.state.samples
    assert np.array_equal(r.diagnostics["harmonics"], H) and np.array_equal(r.diagnostics["samples"], M)
    # a cold solve pinned to (H, M): the first level is (H, M) and no refinement is allowed
    asm = near.assembly()
    for h, m in sorted(set(zip(H.tolist(), M.tolist()))):
        g = np.flatnonzero((H == h) & (M == m))
        prep = asm.prepare(near.parameters.evaluate(AMPS[g]), g.size)
        pinned = HBSettings(k_tol=1e-4, harmonics=h, max_harmonics=h, samples_per_harmonic=m // h, max_samples=m)
        cold = solve_hb(asm, prep, FREQS[g], AMPS[g], pinned)
        Kc = cold.diagnostics["K_last"]
        assert np.all(cold.diagnostics["samples"] == m) and np.all(np.isfinite(Kc))
        assert np.max(np.abs(r.K[g] - Kc) / np.abs(Kc)) < 1e-8, (h, m)
    # and the difference from the base is the perturbation's, not noise: it differs from 0 clearly
    assert np.min(np.abs(r.K - base.K) / np.abs(base.K)) > 1e-6


def test_refine_true_continues_the_ladder_from_the_start(iv1, base):
    r = _solve(_nearby(iv1), start=base.state, refine=True)
    assert r.converged.all()
    assert np.all(r.diagnostics["k_change"] < ST.k_tol)
    assert np.all(r.diagnostics["samples"] >= base.state.samples)


def test_failed_warm_rows_fall_back_to_a_cold_solve(iv1, base):
    bad = HBStart(list(base.state.Z), list(base.state.Y))
    bad.Z[3] = np.full_like(bad.Z[3], np.nan)            # a state Newton cannot start from
    bad.Z[7] = None                                       # and a row without a state
    bad.Y[7] = None
    bad = HBStart(bad.Z, bad.Y)
    r = _solve(iv1, start=bad, refine=False)
    assert r.converged.all()
    w = r.diagnostics["warm_start"]
    assert not w[3] and not w[7] and w[np.setdiff1d(np.arange(AMPS.size), [3, 7])].all()
    # the fallen-back and state-less rows are ordinary cold solves
    for b in (3, 7):
        assert r.K[b] == pytest.approx(base.K[b], rel=1e-12)
    r2 = _solve(iv1, start=bad, refine=False, fallback=False)
    assert not r2.converged[3] and r2.message[3].startswith("warm start:")
    assert r2.converged[np.arange(AMPS.size) != 3].all()


def test_bad_start_shapes_are_refused(iv1, base):
    with pytest.raises(ValueError, match="rows"):
        _solve(iv1, start=base.state.take([0, 1]))
    Z = list(base.state.Z)
    Z[0] = Z[0][:2]
    with pytest.raises(ValueError, match="do not fit"):
        _solve(iv1, start=HBStart(Z, base.state.Y))


def test_interrupt_keeps_finished_warm_rows_and_their_states(iv1, base):
    """Ctrl-C (from progress) after the first round: warm rows (one level) are done, cold ones are not."""
    half = HBStart(list(base.state.Z), list(base.state.Y))
    cold_rows = [0, 5, 6]
    for b in cold_rows:
        half.Z[b] = half.Y[b] = None
    half = HBStart(half.Z, half.Y)
    full = _solve(iv1, start=half, refine=False)

    def stop(done, total):
        raise KeyboardInterrupt

    with pytest.raises(SolverInterrupted) as exc:
        _solve(iv1, start=half, refine=False, progress=stop)
    done, part = exc.value.done, exc.value.partial
    warm = half.has
    assert done[warm].all() and not done[cold_rows].any()
    np.testing.assert_allclose(part.K[done], full.K[done], rtol=1e-12)
    assert np.isnan(part.K[~done]).all()
    assert set(part.message[~done]) == {"interrupted before this point finished"}
    assert part.state.has[done].all() and not part.state.has[~done].any()
    assert part.diagnostics["warm_start"][done].all()


# --------------------------------------------------------------------------- fitter
def _problem(model, k_tol, h, warm):
    ev = Evaluator(model, AMPS, FREQS, "hb", HBSettings(k_tol=k_tol))
    scl, _ = _scaling(model, KEYS)
    Km = np.full(AMPS.size, 1.3e6 + 2e5j)
    return _Problem(ev, scl, Km, 1.2e6, h, warm_start=warm)


def _colerr(J, R):
    return np.linalg.norm(J - R, axis=0) / np.linalg.norm(R, axis=0)


@pytest.mark.parametrize("h, tol", [(_DIFF_STEPS["hb"][0], 1e-3), (2e-3, 3e-3)])
def test_fit_jacobian_with_warm_starts_matches_central_references(iv1, monkeypatch, h, tol):
    """(c) Forward differences of warm-started sets against central references (h = 1e-4).

    Against the central difference of the same discretisation (base resolved
    to k_tol = 1e-4) the error is the forward truncation error, about 0.4 h
    per column (measured 1.8e-4 at the default h = 5e-4, 7e-4 at 2e-3;
    tolerances 1e-3 and 3e-3). Against the derivative of the well-resolved K
    (base at k_tol = 1e-6) it is dominated by the k_tol = 1e-4
    discretisation, measured 1.2e-3 at most here (tolerance 1e-2).
    """
    from bushframe.solvers.hb import solver as hbmod   # the module the hb solver calls solve_hb from

    calls = []
    orig = hbmod.solve_hb

    def spy(*a, **kw):
        calls.append((a[1].B, kw.get("start") is not None, kw["settings"].warm_refine))
        return orig(*a, **kw)

    monkeypatch.setattr(hbmod, "solve_hb", spy)
    u0 = np.zeros(len(KEYS))
    p = _problem(iv1, 1e-4, h, True)
    J = p.jac(u0)
    # the base evaluation (cold, full ladder) and ONE warm batch of 4 sets x 10 points, without refinement
    assert calls == [(AMPS.size, False, True), (len(KEYS) * AMPS.size, True, False)]
    monkeypatch.setattr(hbmod, "solve_hb", orig)
    R_base = _problem(iv1, 1e-4, 1e-4, True).jac(u0, central=True)
    R_fine = _problem(iv1, 1e-6, 1e-4, True).jac(u0, central=True)
    assert np.all(_colerr(J, R_base) < tol), _colerr(J, R_base)
    assert np.all(_colerr(J, R_fine) < 1e-2), _colerr(J, R_fine)
    # the cold Jacobian at the same step is no closer to the reference
    Jc = _problem(iv1, 1e-4, h, False).jac(u0)
    assert np.all(_colerr(J, R_base) <= _colerr(Jc, R_base) * (1 + 1e-6) + 1e-9)


def test_failed_base_points_are_solved_cold_in_the_jacobian(iv1):
    """A base point without a state (it failed) is evaluated cold in the perturbed sets: no holes."""
    p = _problem(iv1, 1e-4, 2e-3, True)
    u0 = np.zeros(len(KEYS))
    p.fun(u0)
    st = p.cache_state
    st.Z[2] = st.Y[2] = None
    p.cache_state = HBStart(st.Z, st.Y)
    b = p._perturbed(u0, [(0, 2e-3), (1, 2e-3)])
    assert b.ok.all()
    assert b.state[0].has.all() and b.state[1].has.all()


@pytest.mark.slow
def test_warm_and_cold_jacobians_fit_to_the_same_parameters(iv1):
    """A small IV-1 fit to synthetic data: warm and cold Jacobians agree to a small fraction of the errors."""
    true = iv1.with_values({"k_r": 1.05e6, "eta_c": 2.0e4, "mu_c": 6.0})
    b = Evaluator(true, AMPS, FREQS, "hb").evaluate([{}])
    rng = np.random.default_rng(3)
    eps = 0.005 * (rng.standard_normal(AMPS.size) + 1j * rng.standard_normal(AMPS.size)) / math.sqrt(2)
    data = MeasuredData(AMPS, FREQS, b.K[0] * (1 + eps), K0=1e6, source="synthetic IV-1")
    start = iv1.with_values({"k_r": 1.2e6, "eta_c": 1.6e4, "mu_c": 4.5})
    keys = ["k_r", "eta_c", "mu_c"]
    # finite-difference Jacobians, warm against cold: the fitter's finite-difference path (FitOptions.legacy();
    # its default Jacobian is the solver's sensitivities, and every evaluation then warm-starts)
    fd = FitOptions.legacy()
    rw = fit(start, data, vary=keys, method="hb", max_nfev=30, warm_start=True, options=fd)
    rc = fit(start, data, vary=keys, method="hb", max_nfev=30, warm_start=False, options=fd)
    assert rw.success and rc.success
    assert rw.settings["warm_start_jacobian"] and not rc.settings["warm_start_jacobian"]
    assert rw.settings["diff_step"] == _DIFF_STEPS["hb"][0] and rc.settings["diff_step"] == 2e-3
    assert rw.settings["warm_start_rows"] > 0 and rc.settings["warm_start_rows"] == 0
    for k in keys:
        assert abs(rw.values[k] - rc.values[k]) < 0.05 * rc.stderr[k], k
        assert rw.stderr[k] == pytest.approx(rc.stderr[k], rel=0.05)

"""RK4/GL from a periodic start (``RK4GLSettings(start="periodic")``, :mod:`bushframe.solvers.rk4gl.start`).

* the periodic GL past is the GL sum over the infinite periodic history:
  exactly (truncated histories, against a direct sum over enough repeated
  periods) and to the tail bound (the unlimited history);
* starting from the periodic estimate the march confirms the steady state
  in 2 to 3 periods, and the result does not depend on the start beyond the
  steady-state tolerance: from rest and from the periodic start the same K
  within the tolerance, on IV-1 and on a parameter set far from it;
* the fast batched solver and the one-row reference agree from the periodic
  start as they do from rest.
"""
from __future__ import annotations

import numpy as np
import pytest

from bushframe.gl import gl_weights
from bushframe.model import load_model
from bushframe.solvers.reference import solve_reference
from bushframe.solvers.rk4gl import RK4GLSettings, solve_rk4gl
from bushframe.solvers.rk4gl.start import SOURCE_HB, periodic_history, periodic_start
from bushframe.sweep import batch_grid

from conftest import MODEL_DEFS

#: far from the IV-1 baseline (the slow HB/RK4 comparison of tests/test_hb.py uses it too)
FAR = {"eta_c": 3 * 1.5e4, "mu_c": 5 * 4.0, "alpha_c": 0.6}


def _iv1_batch(values=None, amps=(5e-4, 2e-3), freqs=(2.0, 8.0, 12.0, 25.0, 50.0)):
    m = load_model(MODEL_DEFS / "IV-1.yaml")
    if values:
        m = m.with_values(values)
    asm = m.assembly()
    amp, f = batch_grid(amps, freqs)
    return asm, asm.prepare(m.parameters.evaluate(amp), len(amp)), f, amp


# --------------------------------------------------------------------------- the periodic past
@pytest.mark.parametrize("n_j", [7, 100, 1000])
def test_periodic_history_equals_the_direct_sum_of_a_truncated_history(n_j):
    rng = np.random.default_rng(1)
    N, alpha = 32, np.array([0.3, 0.75])
    u = rng.standard_normal((2, N)) + 0.4                     # with a mean
    T = periodic_history(u, alpha, n_j)
    w = gl_weights(alpha, n_j + 1)                            # (2, n_j + 1)
    n = np.arange(N)
    direct = np.stack([sum(w[r, j] * u[r, (n - j) % N] for j in range(1, n_j + 1)) for r in range(2)])
    np.testing.assert_allclose(T, direct, rtol=0, atol=1e-12 * np.abs(direct).max())


def test_periodic_history_of_the_unlimited_past_is_the_limit_of_long_histories():
    """Zero-mean periodic input: the sum over P periods of the past approaches T_p like |w_PN| / sin(pi/N)."""
    rng = np.random.default_rng(2)
    N, alpha = 16, 0.3
    u = rng.standard_normal(N)
    u -= u.mean()
    T = periodic_history(u, alpha)
    for P in (50, 800):
        w = gl_weights(alpha, P * N + 1)
        hist = np.tile(u, P)[::-1]                            # u[-1], u[-2], ..., u[-P N]
        T0 = np.dot(w[1:], hist)                              # T(0) from P periods of the past
        bound = np.abs(w[P * N]) * np.abs(u).max() / np.sin(np.pi / N)
        assert abs(T0 - T[0]) <= 2 * bound, (P, abs(T0 - T[0]), bound)
    # and the GL derivative of the periodic sequence has no mean (the derivative of a constant is 0)
    assert abs(np.mean(u + 0.7 + periodic_history(u + 0.7, alpha))) < 1e-12


def test_periodic_start_comes_from_harmonic_balance():
    asm, prep, f, amp = _iv1_batch()
    st = periodic_start(asm, prep, f, amp, 64)
    assert np.all(st.source == SOURCE_HB)
    assert st.z0.shape == (asm.layout.n_states, prep.B) and st.u.shape == (len(asm.layout.frac), prep.B, 64)
    # the rubber damper reads the excitation: its periodic input is x = (x_a/2) sin(w t) exactly
    k = asm.layout.frac.index(next(i for i in asm.layout.frac if asm.network.elements[i].name == "rubber_damper"))
    x = 0.5 * amp[:, None] * np.sin(2 * np.pi * np.arange(64) / 64)
    np.testing.assert_allclose(st.u[k], x, rtol=0, atol=1e-15)


# --------------------------------------------------------------------------- the march
@pytest.mark.parametrize("values", [None, FAR], ids=["IV-1", "far"])
def test_the_result_does_not_depend_on_the_start_beyond_the_tolerance(values):
    asm, prep, f, amp = _iv1_batch(values)
    for tol in (1e-4, 1e-5):
        K = {}
        for start in ("rest", "periodic"):
            r = solve_rk4gl(asm, prep, f, amp, RK4GLSettings(points_per_period=128, tolerance=tol, start=start))
            assert r.converged.all(), (start, tol)
            K[start] = r.K
            if start == "periodic":
                assert np.all(r.diagnostics["start"] == SOURCE_HB)
        assert np.max(np.abs(K["periodic"] / K["rest"] - 1)) < 3 * tol, tol


def test_periodic_start_needs_few_periods_where_rest_needs_many():
    asm, prep, f, amp = _iv1_batch(amps=(1e-4, 5e-4, 1e-3, 2e-3), freqs=(1.0, 5.0, 12.0, 30.0, 50.0))
    per = solve_rk4gl(asm, prep, f, amp, RK4GLSettings(points_per_period=128))
    rest = solve_rk4gl(asm, prep, f, amp, RK4GLSettings(points_per_period=128, start="rest"))
    assert per.converged.all() and rest.converged.all()
    assert per.diagnostics["periods"].max() <= 3 < rest.diagnostics["periods"].max()
    assert np.all(rest.diagnostics["start"] == 0)


def test_fast_equals_reference_from_the_periodic_start():
    asm, prep, f, amp = _iv1_batch(amps=(1e-3,), freqs=(5.0, 40.0))
    st = RK4GLSettings(points_per_period=64)
    fast = solve_rk4gl(asm, prep, f, amp, st)
    ref = solve_reference(asm, prep, f, amp, st)
    assert fast.converged.all() and ref.converged.all()
    assert np.array_equal(fast.diagnostics["periods"], ref.diagnostics["periods"])
    assert np.max(np.abs(fast.K / ref.K - 1)) < 1e-9


def test_bad_start_setting_is_refused():
    asm, prep, f, amp = _iv1_batch(amps=(1e-3,), freqs=(5.0,))
    with pytest.raises(ValueError, match="start"):
        solve_rk4gl(asm, prep, f, amp, RK4GLSettings(start="sideways"))


def test_ctrl_c_while_the_estimate_is_solved_keeps_no_harmonic_balance_rows(monkeypatch):
    """Harmonic balance's partial result must not come out as RK4/GL's: a plain KeyboardInterrupt leaves."""
    from bushframe.errors import SolverInterrupted
    from bushframe.solvers import hb as hbmod

    asm, prep, f, amp = _iv1_batch(amps=(1e-3,), freqs=(5.0, 40.0))

    def interrupted(*a, **k):
        raise SolverInterrupted(object(), np.ones(prep.B, dtype=bool))
    monkeypatch.setattr(hbmod, "solve_hb", interrupted)
    with pytest.raises(KeyboardInterrupt) as exc:
        solve_rk4gl(asm, prep, f, amp, RK4GLSettings(points_per_period=32))
    assert not isinstance(exc.value, SolverInterrupted)

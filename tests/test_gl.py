"""Tests of bushframe.gl: GL weights, derivatives and the history engines."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.special import binom, gamma, gammaln

from bushframe.errors import BushframeError
from bushframe.gl import (
    DirectHistory,
    FastHistory,
    HistoryFullError,
    HistoryMemoryError,
    gl_derivative,
    gl_periodic_derivative,
    gl_symbol,
    gl_weights,
    make_history,
)

ALPHAS = (0.25, 0.5, 0.8)


# ---------------------------------------------------------------------------
# (1) weights
# ---------------------------------------------------------------------------

@pytest.mark.parametrize("alpha", [0.1, 0.25, 0.5, 0.75, 0.999, 1.5, 2.0])
def test_weights_equal_signed_binomials(alpha):
    n = 200
    j = np.arange(n)
    expected = (-1.0) ** j * binom(alpha, j)
    w = gl_weights(alpha, n)
    assert w.shape == (n,)
    # scipy's binom itself is only good to ~5e-12 relative near alpha = 1
    np.testing.assert_allclose(w, expected, rtol=1e-10, atol=1e-300)


def test_weights_alpha_one_is_backward_difference():
    w = gl_weights(1.0, 10)
    np.testing.assert_array_equal(w, [1.0, -1.0] + [0.0] * 8)
    # alpha = 1 applied to a signal is the first backward difference
    u = np.random.default_rng(0).standard_normal(50)
    d = gl_derivative(u, 1.0, 0.1)
    np.testing.assert_allclose(d, np.diff(u, prepend=0.0) / 0.1, rtol=1e-12, atol=1e-12)


def test_weights_batched_rows():
    alpha = np.array([0.2, 0.5, 0.9])
    w = gl_weights(alpha, 30)
    assert w.shape == (3, 30)
    for row, a in zip(w, alpha):
        np.testing.assert_array_equal(row, gl_weights(a, 30))
    assert gl_weights(0.5, 0).shape == (0,)
    assert gl_weights(alpha, 0).shape == (3, 0)
    with pytest.raises(ValueError):
        gl_weights(0.5, -1)


# ---------------------------------------------------------------------------
# (2) power laws: D^a t^b = Gamma(b+1)/Gamma(b+1-a) t^(b-a), first order
# ---------------------------------------------------------------------------

@pytest.mark.parametrize("alpha", ALPHAS)
@pytest.mark.parametrize("b", [1.0, 2.0, 1.5])
def test_power_law_first_order(alpha, b):
    t_end = 1.0
    exact = gamma(b + 1) / gamma(b + 1 - alpha) * t_end ** (b - alpha)
    errors = []
    for N in (100, 200, 400, 800):
        h = t_end / N
        t = np.arange(N + 1) * h
        d = gl_derivative(t ** b, alpha, h)
        errors.append(abs(d[-1] - exact))
    errors = np.array(errors)
    ratios = errors[:-1] / errors[1:]
    assert np.all((ratios > 1.8) & (ratios < 2.2)), ratios
    assert errors[-1] < 1e-2 * exact


# ---------------------------------------------------------------------------
# (3) sin from rest against the Caputo series, first order
# ---------------------------------------------------------------------------

def caputo_sin(t, alpha, terms=80):
    """sum_k (-1)^k t^(2k+1-a) / Gamma(2k+2-a), the Caputo D^a sin(t)."""
    k = np.arange(terms)[:, None]
    t = np.atleast_1d(np.asarray(t, dtype=float))
    return np.sum((-1.0) ** k * np.exp((2 * k + 1 - alpha) * np.log(t)
                                       - gammaln(2 * k + 2 - alpha)), axis=0)


def test_caputo_series_sanity():
    # alpha -> 0 gives sin itself; the series must also be converged at t = 4
    t = np.array([0.5, 1.0, 4.0])
    np.testing.assert_allclose(caputo_sin(t, 1e-12), np.sin(t), rtol=1e-9)


@pytest.mark.parametrize("alpha", ALPHAS)
def test_sin_from_rest_first_order(alpha):
    probe = np.array([1.0, 2.0, 4.0])
    exact = caputo_sin(probe, alpha)
    errors = []
    for N in (50, 100, 200, 400):
        h = 1.0 / N
        t = np.arange(4 * N + 1) * h
        d = gl_derivative(np.sin(t), alpha, h)
        errors.append(np.abs(d[(probe * N).astype(int)] - exact))
    errors = np.array(errors)
    ratios = errors[:-1] / errors[1:]
    assert np.all((ratios > 1.8) & (ratios < 2.2)), ratios


# ---------------------------------------------------------------------------
# (4) periodic steady state of sin(omega t)
# ---------------------------------------------------------------------------

@pytest.mark.parametrize("alpha", ALPHAS)
def test_sin_steady_state(alpha):
    f, n_h, periods = 3.0, 256, 80
    omega, h = 2 * np.pi * f, 1.0 / (f * n_h)
    t = np.arange(periods * n_h) * h
    d = gl_derivative(np.sin(omega * t), alpha, h)
    # periodic GL steady state (infinite history) from the operator symbol
    steady = np.imag(h ** -alpha * gl_symbol(alpha, omega * h) * np.exp(1j * omega * t))
    np.testing.assert_allclose(
        gl_periodic_derivative(np.sin(omega * t[:n_h]), alpha, h), steady[:n_h],
        rtol=0, atol=1e-12 * omega ** alpha)

    def transient(p):
        s = slice(p * n_h, (p + 1) * n_h)
        return np.max(np.abs(d[s] - steady[s]))

    # the start-up transient decays like t^-(1 + alpha)
    e5, e20, e79 = transient(5), transient(20), transient(periods - 1)
    assert e20 < e5 / 4 ** (1 + alpha) * 1.5
    assert e79 < e20 / (79 / 20) ** (1 + alpha) * 1.5
    assert e79 < 2e-4 * omega ** alpha
    # and the steady state is the continuous omega^a sin(omega t + a pi/2) to O(h)
    last = slice((periods - 1) * n_h, periods * n_h)
    limit = omega ** alpha * np.sin(omega * t[last] + alpha * np.pi / 2)
    rel = np.max(np.abs(d[last] - limit)) / omega ** alpha
    assert rel < alpha * omega * h  # first-order error ~ alpha * omega * h / 2


def test_symbol():
    theta = np.array([1e-6, 1e-3, 0.3, 1.0, np.pi, 5.0])
    for a in (0.0, 0.3, 1.0, 1.7):
        ref = (1.0 - np.exp(-1j * theta[2:])) ** a
        np.testing.assert_allclose(gl_symbol(a, theta[2:]), ref, rtol=1e-13)
        np.testing.assert_allclose(gl_symbol(a, theta[:2]), (1j * theta[:2]) ** a, rtol=1e-3)
    assert gl_symbol(0.5, 0.0) == 0
    assert gl_symbol(0.0, 0.0) == 1
    assert gl_symbol(np.array([0.2, 0.4])[:, None], theta).shape == (2, theta.size)


def test_derivative_methods_truncation_and_rows():
    rng = np.random.default_rng(3)
    u = rng.standard_normal((3, 500))
    alpha = np.array([0.3, 0.6, 0.9])
    h = np.array([0.01, 0.02, 0.03])
    for n_j in (None, 0, 7, 100):
        d_fft = gl_derivative(u, alpha, h, n_j, method="fft")
        d_dir = gl_derivative(u, alpha, h, n_j, method="direct")
        np.testing.assert_allclose(d_fft, d_dir, rtol=0, atol=1e-11 * np.max(np.abs(d_dir)))
        for b in range(3):   # row by row with a scalar order equals the batched call
            np.testing.assert_allclose(gl_derivative(u[b], alpha[b], h[b], n_j), d_fft[b],
                                       rtol=1e-12, atol=1e-12 * np.max(np.abs(d_dir)))
    np.testing.assert_allclose(gl_derivative(u, 0.5, 0.01, 0), u / 0.1)
    with pytest.raises(ValueError):
        gl_derivative(u, alpha[:2], 0.01)
    with pytest.raises(ValueError):
        gl_derivative(u, 0.5, 0.0)


# ---------------------------------------------------------------------------
# (5) the history engines
# ---------------------------------------------------------------------------

def abs_sums(u, alpha, n_j):
    """S(m) = sum_{j=1}^{min(m, n_j)} |w_j u[m - j]|, shape (B, N + 1)."""
    B, N = u.shape
    L = N if n_j is None else min(N, n_j)
    w = np.abs(gl_weights(np.broadcast_to(alpha, (B,)), L + 1))
    w[:, 0] = 0.0
    out = np.zeros((B, N + 1))
    for b in range(B):
        c = np.convolve(np.abs(u[b]), w[b])[:N + 1]
        out[b, :c.size] = c
    return out


def run_engine(engine, u, keep_at=None, mask=None):
    """Push all samples; returns T(1..N) for the rows still present at the end."""
    B, N = u.shape
    rows = np.arange(B)
    out = np.full((B, N + 1), np.nan)
    out[:, 0] = engine.t_current
    for k in range(N):
        if keep_at is not None and k == keep_at:
            engine.keep(mask)
            rows = rows[mask]
            np.testing.assert_array_equal(engine.t_current, out[rows, k])
        t = engine.push(u[rows, k])
        out[rows, k + 1] = t
        assert engine.n == k + 1
    np.testing.assert_array_equal(engine.t_current, out[rows, N])
    return out, rows


CASES = [
    # (B, alpha, n_j, near)
    (1, 0.3, None, 16),
    (1, 0.7, 1000, 16),
    (7, "rows", None, 16),
    (7, "rows", 700, 16),
    (7, "rows", 5, 16),
    (7, 0.45, 2048, 128),
    (7, "rows", None, 128),
    (7, "rows", 0, 16),
]


@pytest.mark.parametrize("B, alpha, n_j, near", CASES)
@pytest.mark.parametrize("with_keep", [False, True])
def test_engines_agree(B, alpha, n_j, near, with_keep):
    rng = np.random.default_rng(B * 1000 + (n_j or 0) + near)
    N = 3000
    if alpha == "rows":
        alpha = rng.uniform(0.05, 1.0, B)
        alpha[1::3] = alpha[0]          # some rows share an order
    u = rng.standard_normal((B, N)) * rng.uniform(0.1, 10.0, (B, 1))
    if with_keep:
        mask = np.ones(B, bool)
        mask[::3] = False if B > 1 else True
        keep_at = 1234
    else:
        mask, keep_at = None, None

    direct = DirectHistory(alpha, N, n_j, batch=B)
    fast = FastHistory(alpha, N, n_j, batch=B, near=near)
    t_dir, rows = run_engine(direct, u, keep_at, mask)
    t_fast, rows_f = run_engine(fast, u, keep_at, mask)
    np.testing.assert_array_equal(rows, rows_f)
    scale = abs_sums(u, alpha, n_j)[rows] + 1e-300

    # fast equals direct to rounding
    err = np.abs(t_fast[rows] - t_dir[rows]) / scale
    assert np.nanmax(err) < 1e-12, np.nanmax(err)

    # both equal the whole-signal GL derivative: h^a D[m] - u[m] = T(m), h = 1
    d = gl_derivative(u, alpha, 1.0, n_j)
    t_ref = d - u                                        # T(0..N-1)
    err = np.abs(t_dir[rows, :N] - t_ref[rows]) / (scale[:, :N] + np.abs(u[rows]))
    assert np.nanmax(err) < 1e-11, np.nanmax(err)
    assert np.all(t_dir[:, 0] == 0.0)


def test_keep_down_to_one_shared_order():
    # rows with two orders; after keep() only one order is left (shared fast path)
    rng = np.random.default_rng(11)
    alpha = np.array([0.3, 0.6, 0.3, 0.6])
    u = rng.standard_normal((4, 1500))
    mask = np.array([True, False, True, False])
    t_dir, rows = run_engine(DirectHistory(alpha, 1500), u, 700, mask)
    t_fast, _ = run_engine(FastHistory(alpha, 1500, near=8), u, 700, mask)
    scale = abs_sums(u, alpha, None)[rows] + 1e-300
    assert np.max(np.abs(t_fast[rows] - t_dir[rows]) / scale) < 1e-12
    ref = gl_derivative(u[rows], 0.3, 1.0) - u[rows]
    assert np.max(np.abs(t_dir[rows, :1500] - ref) / (scale[:, :1500] + np.abs(u[rows]))) < 1e-11


def push_with_drops(engines, u, drops):
    """Push every sample into each engine; ``drops[k]``: rows leaving before sample k."""
    B, N = u.shape
    rows = np.arange(B)
    outs = [np.full((B, N + 1), np.nan) for _ in engines]
    for e, out in zip(engines, outs):
        out[:, 0] = e.t_current                 # T(0) = 0
    for k in range(N):
        if k in drops:
            mask = ~np.isin(rows, drops[k])
            rows = rows[mask]
            for e in engines:
                e.keep(mask)
        for e, out in zip(engines, outs):
            out[rows, k + 1] = e.push(u[rows, k])
    return outs, rows


def test_repeated_keep_at_block_boundaries():
    rng = np.random.default_rng(5)
    B, N = 9, 3000
    alpha = rng.uniform(0.1, 0.9, B)
    u = rng.standard_normal((B, N))
    engines = [DirectHistory(alpha, N, batch=B), FastHistory(alpha, N, batch=B, near=16),
               FastHistory(alpha, N, 1500, batch=B, near=32)]
    outs, rows = push_with_drops(engines, u, {1024: [0], 2048: [3, 4], 2500: [8]})
    assert list(rows) == [1, 2, 5, 6, 7]
    ref_full = (gl_derivative(u, alpha, 1.0) - u)[rows, 1:]
    ref_trunc = (gl_derivative(u, alpha, 1.0, 1500) - u)[rows, 1:]
    for out, ref in zip(outs, (ref_full, ref_full, ref_trunc)):
        err = np.abs(out[rows, 1:N] - ref) / (np.abs(ref) + np.abs(u[rows, 1:]) + 1.0)
        assert np.max(err) < 1e-12


def test_engine_scalar_alpha_batch_and_shapes():
    for cls in (DirectHistory, FastHistory):
        e = cls(0.5, 10)
        assert e.batch == 1 and e.n == 0 and e.t_current.shape == (1,)
        t1 = e.push(2.0)                          # scalar accepted for B = 1
        np.testing.assert_allclose(t1, [-0.5 * 2.0])   # w_1 = -alpha
        e = cls(0.5, 10, batch=4)
        assert e.batch == 4
        with pytest.raises(ValueError):
            e.push(np.zeros(3))
        with pytest.raises(ValueError):
            e.keep(np.ones(3, bool))
        with pytest.raises(ValueError):
            cls(np.array([0.1, 0.2]), 10, batch=3)
        e.keep(np.zeros(4, bool))                 # all rows leave
        assert e.push(np.zeros(0)).shape == (0,)


def test_returned_arrays_are_private():
    e = FastHistory(0.4, 100, batch=2, near=4)
    t = e.push([1.0, 2.0])
    t[:] = 99.0
    assert np.all(e.t_current != 99.0)
    tc = e.t_current
    tc[:] = 5.0
    assert np.all(e.t_current != 5.0)


def test_make_history():
    assert isinstance(make_history(0.5, 1000), DirectHistory)
    assert isinstance(make_history(0.5, 100000, n_j=512), DirectHistory)
    assert isinstance(make_history(0.5, 100000, near=64), FastHistory)
    assert isinstance(make_history(0.5, 100, kind="fast"), FastHistory)
    with pytest.raises(ValueError):
        make_history(0.5, 100, kind="magic")


# ---------------------------------------------------------------------------
# (6) capacity and memory limits
# ---------------------------------------------------------------------------

@pytest.mark.parametrize("cls", [DirectHistory, FastHistory])
def test_push_past_n_max_raises(cls):
    e = cls(np.array([0.3, 0.6]), 5)
    for _ in range(5):
        e.push(np.ones(2))
    with pytest.raises(HistoryFullError, match="n_max=5"):
        e.push(np.ones(2))
    assert e.n == 5
    with pytest.raises(IndexError):
        cls(0.5, 0).push(0.0)


@pytest.mark.parametrize("cls", [DirectHistory, FastHistory])
def test_memory_limit(cls):
    with pytest.raises(HistoryMemoryError, match="GiB") as info:
        cls(0.5, 10**8, batch=200)
    assert isinstance(info.value, MemoryError)
    assert isinstance(info.value, BushframeError)
    with pytest.raises(HistoryMemoryError):
        cls(0.5, 10_000, batch=200, max_bytes=10**6)
    e = cls(0.5, 10_000, batch=10)
    assert 8 * 10 * 10_000 <= e.memory_estimate() < 2**30


def test_bad_arguments():
    with pytest.raises(ValueError):
        DirectHistory(0.5, 10, n_j=-1)
    with pytest.raises(ValueError):
        DirectHistory(0.5, 10, n_j=2.5)
    with pytest.raises(ValueError):
        FastHistory(0.5, 10, near=12)
    with pytest.raises(ValueError):
        FastHistory(np.ones((2, 2)), 10)

"""Edges of bushframe.gl the main tests do not reach: argument checks and what their messages say, signal
lengths at the boundaries (one sample, FFT sizes that would wrap around, odd periods), the periodic derivative
of several harmonics against its closed form, and the engines' memory estimates against the buffers they hold.

Found by mutation testing (``scripts/mutation_test.py bushframe/gl/``): each test fails on a planted change
of the code it names, and checks a property the documentation states, not an implementation detail.
"""
from __future__ import annotations

import numpy as np
import pytest

from bushframe.gl import (
    DirectHistory,
    FastHistory,
    HistoryFullError,
    HistoryMemoryError,
    gl_derivative,
    gl_periodic_derivative,
    gl_symbol,
    gl_weights,
)


# ---------------------------------------------------------------------------
# weights and whole-signal derivatives
# ---------------------------------------------------------------------------

def test_weights_argument_errors_name_the_argument():
    with pytest.raises(ValueError, match="n must be >= 0, got -1"):
        gl_weights(0.5, -1)
    with pytest.raises(ValueError, match=r"alpha must be a scalar or 1-D, got shape \(2, 2\)"):
        gl_weights(np.full((2, 2), 0.5), 3)


def test_derivative_of_one_sample_is_the_scaled_sample():
    # D[0] = h^-a w_0 u[0] (everything before t_0 is rest)
    for a, h in ((0.5, 0.01), (1.3, 2.0)):
        np.testing.assert_allclose(gl_derivative([3.0], a, h), [3.0 * h ** -a], rtol=1e-15)
        np.testing.assert_allclose(gl_derivative([[3.0], [-1.0]], a, h), [[3.0 * h ** -a], [-h ** -a]],
                                   rtol=1e-15)
    assert gl_derivative(np.zeros((2, 0)), 0.5, 0.1).shape == (2, 0)
    with pytest.raises(ValueError, match="time axis"):
        gl_derivative(1.0, 0.5, 0.1)
    for h in (0.0, -0.1, np.array([0.1, -0.1])):
        with pytest.raises(ValueError, match="h must be > 0"):
            gl_derivative(np.ones((2, 5)), 0.5, h)


def test_derivative_rows_with_decreasing_orders():
    # every row takes its own order, whatever their sequence (the shared-order shortcut must not trigger)
    rng = np.random.default_rng(4)
    u = rng.standard_normal((3, 40))
    alpha = np.array([0.9, 0.5, 0.2])
    d = gl_derivative(u, alpha, 0.1)
    for b in range(3):
        w = gl_weights(alpha[b], 40)
        expected = np.convolve(u[b], w)[:40] * 0.1 ** -alpha[b]
        np.testing.assert_allclose(d[b], expected, rtol=1e-12, atol=1e-12)


def test_derivative_fft_has_no_wrap_around_at_any_length():
    # the FFT convolution must be as long as the linear one (N + L - 1) at every signal length, also where
    # a shorter size would be a fast FFT length and the last term would wrap onto the first samples
    rng = np.random.default_rng(8)
    for N in range(1, 80):
        u = rng.standard_normal(N)
        for n_j in (None, N // 2):
            d_fft = gl_derivative(u, 0.6, 0.5, n_j, method="fft")
            d_dir = gl_derivative(u, 0.6, 0.5, n_j, method="direct")
            np.testing.assert_allclose(d_fft, d_dir, rtol=0, atol=1e-13 * np.max(np.abs(d_dir)), err_msg=f"N={N}")


def test_derivative_direct_method_is_the_lag_by_lag_sum():
    # "direct" sums lag by lag: a signal at rest up to sample k has an exactly zero derivative before k
    # (an FFT convolution leaves rounding noise there), at any history length
    u = np.zeros((2, 300))
    u[:, 200:] = np.linspace(1.0, 2.0, 100)
    d = gl_derivative(u, np.array([0.4, 0.7]), 0.01, method="direct")
    assert np.all(d[:, :200] == 0.0)
    assert np.all(d[:, 200:] != 0.0)


def test_derivative_nj_accepts_integers_of_any_type_and_rejects_the_rest():
    u = np.random.default_rng(2).standard_normal(50)
    ref = gl_derivative(u, 0.5, 0.1, 7)
    for n_j in (np.int64(7), np.int32(7), 7.0):
        np.testing.assert_array_equal(gl_derivative(u, 0.5, 0.1, n_j), ref)
    for bad in (True, 2.5, -1):
        with pytest.raises(ValueError, match="n_j must be a non-negative integer or None"):
            gl_derivative(u, 0.5, 0.1, bad)


def test_symbol_is_periodic_in_theta():
    # (1 - exp(-i theta))^a is 2 pi periodic: negative angles and angles past 2 pi give the principal value
    theta = np.array([0.3, 1.0, 3.0, 5.5])
    for a in (0.3, 1.0, 1.7):
        ref = (1.0 - np.exp(-1j * theta)) ** a
        for k in (-2, -1, 1, 3):
            np.testing.assert_allclose(gl_symbol(a, theta + 2 * np.pi * k), ref, rtol=1e-12)
    np.testing.assert_array_equal(gl_symbol(np.array([0.0, 0.5, 0.5]), 2 * np.pi * np.array([1.0, -1.0, 2.0])),
                                  [1.0, 0.0, 0.0])


@pytest.mark.parametrize("N", [16, 17])
def test_periodic_derivative_of_harmonics_closed_form(N):
    # u[n] = sum_k c_k cos(theta_k n + phi_k), theta_k = 2 pi k / N (the mean and, for even N, the Nyquist
    # harmonic included): D u[n] = Re sum_k c_k h^-a (1 - exp(-i theta_k))^a exp(i (theta_k n + phi_k)),
    # per row with its own order and step
    rng = np.random.default_rng(N)
    alpha = np.array([0.3, 0.8, 1.5])
    h = np.array([0.01, 0.5, 2.0])
    n = np.arange(N)
    ks = np.arange(N // 2 + 1)
    c = rng.uniform(0.5, 2.0, (3, ks.size))
    phi = rng.uniform(0, 2 * np.pi, (3, ks.size))
    phi[:, 0] = 0.0
    if N % 2 == 0:
        phi[:, -1] = 0.0                       # the Nyquist harmonic of a real signal is a cosine
    th = 2 * np.pi * ks / N
    arg = th[None, :, None] * n + phi[:, :, None]                                 # (rows, k, n)
    u = np.sum(c[:, :, None] * np.cos(arg), axis=1)
    sym = (1.0 - np.exp(-1j * th)) ** alpha[:, None] * (h ** -alpha)[:, None]     # (rows, k)
    expected = np.real(np.sum((c * sym)[:, :, None] * np.exp(1j * arg), axis=1))
    d = gl_periodic_derivative(u, alpha, h)
    np.testing.assert_allclose(d, expected, rtol=0, atol=1e-12 * np.max(np.abs(expected)))
    for b in range(3):
        np.testing.assert_allclose(gl_periodic_derivative(u[b], alpha[b], h[b]), d[b], rtol=1e-14, atol=1e-14)


# ---------------------------------------------------------------------------
# the history engines: argument checks, capacity, memory estimates
# ---------------------------------------------------------------------------

def _arrays_held(engine) -> int:
    """Bytes of the arrays an engine holds (whole buffers behind views, cached spectra included)."""
    seen, total = set(), 0
    for v in vars(engine).values():
        for a in (v.values() if isinstance(v, dict) else [v]):
            if isinstance(a, np.ndarray):
                base = a if a.base is None else a.base
                if id(base) not in seen:
                    seen.add(id(base))
                    total += base.nbytes
    return total


@pytest.mark.parametrize("n_max", [3000, 5000])          # below and past the first growth (4096 samples)
@pytest.mark.parametrize("alpha", [0.4, np.array([0.3, 0.6, 0.3])])
def test_direct_memory_estimate_is_what_it_holds_at_n_max(n_max, alpha):
    # full history: at n_max samples the sample buffer, the weights (and the per-row weights when the orders
    # differ) have their full length, and the estimate is their size (up to the per-row bookkeeping)
    e = DirectHistory(alpha, n_max, batch=3)
    est = e.memory_estimate()
    rng = np.random.default_rng(1)
    for _ in range(n_max):
        e.push(rng.standard_normal(3))
        assert _arrays_held(e) <= est + 8 * (3 * 3 + 2)
    U = np.unique(alpha).size
    assert est == pytest.approx(8 * (3 * n_max + U * n_max + (3 * n_max if U > 1 else 0)), abs=8 * 3 * 3)
    assert abs(_arrays_held(e) - est) <= 8 * (3 * 3 + 2)


@pytest.mark.parametrize("cls, kw", [(DirectHistory, {}), (FastHistory, {"near": 16})])
@pytest.mark.parametrize("n_j", [None, 300])
def test_memory_estimate_covers_what_the_engine_holds(cls, kw, n_j):
    n_max = 5000
    e = cls(np.array([0.3, 0.6, 0.9]), n_max, n_j, **kw)
    est = e.memory_estimate()
    rng = np.random.default_rng(2)
    for k in range(n_max):
        e.push(rng.standard_normal(3))
        if k % 97 == 0 or k == n_max - 1:
            assert _arrays_held(e) <= est + 8 * (3 * 3 + 3)


@pytest.mark.parametrize("cls", [DirectHistory, FastHistory])
def test_max_bytes_is_an_inclusive_ceiling_named_in_the_message(cls):
    est = cls(0.5, 1000, batch=4).memory_estimate()
    assert cls(0.5, 1000, batch=4, max_bytes=est).memory_estimate() == est      # exactly at the ceiling: fine
    with pytest.raises(HistoryMemoryError) as info:
        cls(0.5, 1000, batch=4, max_bytes=est - 1)
    msg = str(info.value)
    assert f"about {est / 2**20:.1f} MiB" in msg
    assert f"max_bytes={(est - 1) / 2**20:.1f} MiB" in msg
    assert "B=4 rows x n_max=1000 samples, 1 distinct alpha, n_j=None" in msg
    assert "split the batch, shorten n_max, truncate the history (n_j) or raise max_bytes" in msg
    with pytest.raises(HistoryMemoryError, match=r"3 distinct alpha, n_j=7\)"):
        cls(np.array([0.1, 0.2, 0.3, 0.1]), 1000, 7, max_bytes=100)


def test_memory_message_switches_to_gib_from_a_quarter_gib():
    # sizes from 2**28 bytes on are given in GiB with two decimals, smaller ones in MiB with one; one row of
    # n_max samples with one order needs 16 n_max + 16 bytes (samples, weights, T and its copy)
    assert DirectHistory(0.5, 2**24 - 2, batch=1).memory_estimate() == 2**28 - 16
    with pytest.raises(HistoryMemoryError, match=r"about 256\.0 MiB .* max_bytes=1\.0 MiB"):
        DirectHistory(0.5, 2**24 - 2, batch=1, max_bytes=2**20)
    assert DirectHistory(0.5, 2**24 - 1, batch=1).memory_estimate() == 2**28
    with pytest.raises(HistoryMemoryError, match=r"about 0\.25 GiB .* max_bytes=256\.0 MiB"):
        DirectHistory(0.5, 2**24 - 1, batch=1, max_bytes=2**28 - 1)
    with pytest.raises(HistoryMemoryError, match=r"about 2\.25 GiB .* max_bytes=0\.50 GiB"):
        DirectHistory(0.5, 3 * 2**25, batch=2, max_bytes=2**29)


@pytest.mark.parametrize("cls", [DirectHistory, FastHistory])
def test_engine_argument_errors_say_what_is_wrong(cls):
    with pytest.raises(ValueError, match="alpha must be finite"):
        cls(np.array([0.5, np.nan]), 10)
    with pytest.raises(ValueError, match=r"alpha must be a scalar or shape \(B,\), got shape \(2, 2\)"):
        cls(np.full((2, 2), 0.5), 10)
    with pytest.raises(ValueError, match=r"batch=3 does not match alpha of shape \(2,\)"):
        cls(np.array([0.1, 0.2]), 10, batch=3)
    for bad in (-1, 2.5):
        with pytest.raises(ValueError, match="n_max must be a non-negative integer"):
            cls(0.5, bad)
    assert cls(np.array([0.1, 0.2]), 10, batch=2).batch == 2
    assert cls(0.5, np.int64(10)).n_max == 10
    e = cls(np.zeros(0), 10)                       # an empty batch is allowed
    assert e.batch == 0 and e.push(np.zeros(0)).shape == (0,)


@pytest.mark.parametrize("cls", [DirectHistory, FastHistory])
def test_push_and_keep_shapes(cls):
    e = cls(0.5, 10)
    np.testing.assert_allclose(e.push(np.array([2.0])), [-1.0])       # T(1) = w_1 u[0] = -alpha u[0]
    with pytest.raises(ValueError, match=r"push: expected shape \(1,\), got \(1, 1\)"):
        e.push(np.ones((1, 1)))
    e = cls(0.5, 3, batch=2)
    with pytest.raises(ValueError, match=r"keep: mask must be boolean of shape \(2,\), got int64 \(2,\)"):
        e.keep(np.array([1, 0]))
    for _ in range(3):
        e.push(np.ones(2))
    with pytest.raises(HistoryFullError, match="cannot push sample 4, the engine holds at most n_max=3 samples"):
        e.push(np.ones(2))

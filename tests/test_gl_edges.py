"""Edges of bushframe.gl the main tests do not reach: argument checks and what their messages say, signal
lengths at the boundaries (one sample, FFT sizes that would wrap around, odd periods), the periodic derivative
of several harmonics against its closed form, and the engines' memory estimates against the buffers they hold.

Found by mutation testing (``scripts/mutation_test.py bushframe/gl/``): each test fails on a planted change
of the code it names, and checks a property the documentation states, not an implementation detail.
"""
from __future__ import annotations

import re
import warnings

import numpy as np
import pytest

from test_gl import abs_sums  # shared with the engine tests

from bushframe.gl import (
    DEFAULT_MAX_BYTES,
    DirectHistory,
    FastHistory,
    HistoryEngine,
    HistoryFullError,
    HistoryMemoryError,
    gl_derivative,
    gl_periodic_derivative,
    gl_symbol,
    gl_weights,
    make_history,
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
    with warnings.catch_warnings():
        warnings.simplefilter("error")           # the zero frequency (the mean) raises no warning (log of 0)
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
    # the worst case is the sample buffer, the weights, the per-row weights (distinct orders only), T and
    # the copy push returns, all at their n_max length
    per_row = e._wrev_rows.nbytes if np.unique(alpha).size > 1 else 0
    assert e._u.shape == (3, n_max) and e._wrev_u.shape[1] == n_max
    assert est == e._u.nbytes + e._wrev_u.nbytes + per_row + 2 * e._t.nbytes
    assert abs(_arrays_held(e) - est) <= 8 * (3 * 3 + 2)


@pytest.mark.parametrize("cls, kw", [(DirectHistory, {}), (FastHistory, {"near": 16})])
@pytest.mark.parametrize("n_max, n_j", [(5000, None), (5000, 300), (6000, 3000)])
def test_memory_estimate_covers_what_the_engine_holds(cls, kw, n_max, n_j):
    # the worst case (n_max samples) bounds what the engine holds at every step: also a truncated history
    # whose window outgrows the first buffer close to n_max (the last growth is capped at what can still be
    # addressed)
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


def test_default_memory_ceiling_is_4_gib():
    # one row of n_max samples with one order needs 16 n_max + 16 bytes: 4 GiB exactly is allowed
    assert DEFAULT_MAX_BYTES == 4 * 2**30
    assert DirectHistory(0.5, 2**28 - 1).memory_estimate() == 4 * 2**30
    with pytest.raises(HistoryMemoryError, match=r"about 4\.00 GiB .* exceeds max_bytes=4\.00 GiB"):
        DirectHistory(0.5, 2**28)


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
    for batch in (1, 3):
        with pytest.raises(ValueError, match=rf"batch={batch} does not match alpha of shape \(2,\)"):
            cls(np.array([0.1, 0.2]), 10, batch=batch)
    assert cls(np.full(300, 0.5), 10, batch=np.int64(300)).batch == 300     # any integer type, any size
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
    for bad in (np.ones(1), np.ones(3), 1.0, np.ones((2, 1))):    # nothing is broadcast to the rows
        with pytest.raises(ValueError, match=rf"push: expected shape \(2,\), got {re.escape(str(np.shape(bad)))}"):
            e.push(bad)
    assert e.n == 0
    with pytest.raises(ValueError, match=r"keep: mask must be boolean of shape \(2,\), got int64 \(2,\)"):
        e.keep(np.array([1, 0]))
    for n in (1, 3):
        with pytest.raises(ValueError, match=rf"keep: mask must be boolean of shape \(2,\), got bool \({n},\)"):
            e.keep(np.ones(n, bool))
    for _ in range(3):
        e.push(np.ones(2))
    with pytest.raises(HistoryFullError, match="cannot push sample 4, the engine holds at most n_max=3 samples"):
        e.push(np.ones(2))


def _sample_buffers(engine) -> list:
    """The per-row sample buffers that grow with the pushes (samples, and pending far sums of FastHistory)."""
    return [getattr(engine, name) for name in ("_u", "_acc") if hasattr(engine, name)]


@pytest.mark.parametrize("cls", [DirectHistory, FastHistory])
def test_keep_compacts_in_place_until_half_the_rows_leave(cls):
    # rows leaving: while more than half of the allocated rows stay, the sample buffers are compacted in the
    # same memory (no new allocation); once at most half stay, they move to smaller buffers and the memory
    # is released. The sums are those of the remaining rows either way.
    rng = np.random.default_rng(6)
    B, N = 8, 300
    alpha = np.linspace(0.1, 0.9, B)
    u = rng.standard_normal((B, N))
    e = cls(alpha, N, batch=B)
    for k in range(100):
        e.push(u[:, k])
    full = _sample_buffers(e)
    five = np.array([1, 1, 0, 1, 1, 0, 1, 0], bool)           # 5 of 8 stay: in place
    e.keep(five)
    assert all(a.shape[0] == 5 and np.shares_memory(a, b) for a, b in zip(_sample_buffers(e), full))
    three = np.array([1, 0, 1, 1, 0], bool)                   # 3 of the 8 allocated rows stay: released
    e.keep(three)
    assert all(a.shape[0] == 3 and a.base is None and not np.shares_memory(a, b)
               for a, b in zip(_sample_buffers(e), full))
    rows = np.flatnonzero(five)[three]
    ref = cls(alpha[rows], N, batch=3)
    for k in range(N):
        t_ref = ref.push(u[rows, k])
        if k >= 100:
            np.testing.assert_allclose(e.push(u[rows, k]), t_ref, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("cls", [DirectHistory, FastHistory])
def test_keep_of_exactly_half_the_rows_releases_their_memory(cls):
    e = cls(np.linspace(0.1, 0.9, 8), 300, batch=8)
    for _ in range(50):
        e.push(np.ones(8))
    full = _sample_buffers(e)
    e.keep(np.arange(8) % 2 == 0)
    assert all(a.shape[0] == 4 and a.base is None and not np.shares_memory(a, b)
               for a, b in zip(_sample_buffers(e), full))


# ---------------------------------------------------------------------------
# FastHistory's options and make_history's choice
# ---------------------------------------------------------------------------

def _agree_with_direct(fast: FastHistory, alpha, u, n_j=None):
    B, N = u.shape
    ref = DirectHistory(alpha, N, n_j, batch=B)
    scale = abs_sums(u, alpha, n_j)
    for k in range(N):
        t_f, t_d = fast.push(u[:, k]), ref.push(u[:, k])
        assert np.all(np.abs(t_f - t_d) <= 1e-12 * scale[:, k + 1] + 1e-300), k


@pytest.mark.parametrize("alpha", [0.45, np.array([0.2, 0.7, 0.2, 1.3, 0.9])], ids=["shared", "rows"])
@pytest.mark.parametrize("cache_bytes, chunk_bytes", [(0, 1), (16 * 40, 16 * 64 * 2), (512 * 2**20, 8 * 2**20)],
                         ids=["no-cache-row-chunks", "some-levels-cached", "defaults"])
def test_fast_options_change_no_number(alpha, cache_bytes, chunk_bytes):
    # the spectrum cache budget (levels over it transform their weights at each use) and the FFT chunk size
    # (rows processed in chunks) only trade memory for time
    rng = np.random.default_rng(11)
    u = rng.standard_normal((5, 700))
    e = FastHistory(alpha, 700, batch=5, near=4, cache_bytes=cache_bytes, chunk_bytes=chunk_bytes)
    _agree_with_direct(e, alpha, u)
    held = sum(v.nbytes for v in e._spec.values())
    assert held <= cache_bytes


def test_fast_truncated_history_with_small_near():
    rng = np.random.default_rng(12)
    alpha = np.array([0.3, 0.8, 1.6])
    for n_j in (3, 4, 5, 63, 64, 65, 200):
        u = rng.standard_normal((3, 400))
        _agree_with_direct(FastHistory(alpha, 400, n_j, near=4, chunk_bytes=1), alpha, u, n_j)


def test_near_must_be_a_power_of_two():
    for bad in (0, 1, 3, 12):
        with pytest.raises(ValueError, match=f"near must be a power of two >= 2, got {bad}"):
            FastHistory(0.5, 10, near=bad)
    rng = np.random.default_rng(13)
    u = rng.standard_normal((1, 100))
    _agree_with_direct(FastHistory(0.5, 100, near=2), 0.5, u)


def test_make_history_picks_the_direct_engine_below_2048_lags():
    assert type(make_history(0.5, 2047)) is DirectHistory
    assert type(make_history(0.5, 2048)) is FastHistory
    assert type(make_history(0.5, 10**5, n_j=2047)) is DirectHistory
    assert type(make_history(0.5, 10**5, n_j=2048)) is FastHistory
    assert type(make_history(0.5, 10**5, kind="direct", near=64, workers=2, cache_bytes=1, chunk_bytes=1)) \
        is DirectHistory                      # the fast engine's options are dropped
    e = make_history(np.array([0.2, 0.4]), 100, 7, kind="fast", near=8, max_bytes=10**6)
    assert type(e) is FastHistory and e.n_j == 7 and e.batch == 2 and e._r == 8
    with pytest.raises(ValueError, match="make_history: unknown kind 'magic'"):
        make_history(0.5, 100, kind="magic")


def test_history_engine_is_abstract_in_its_hooks():
    # an engine must implement the push, keep and memory hooks; a subclass missing one cannot be built
    def hooks(skip):
        body = {"_push": lambda self, u: u, "_keep": lambda self, mask, used: None,
                "_memory_estimate": lambda self, B, U: 0.0}
        body.pop(skip)
        return type(f"Without{skip}", (HistoryEngine,), body)

    for missing in ("_push", "_keep", "_memory_estimate"):
        with pytest.raises(TypeError, match=missing):
            hooks(missing)(0.5, 10)
    complete = type("Complete", (HistoryEngine,), {"_push": lambda self, u: u, "_keep": lambda self, mask, used: None,
                                                   "_memory_estimate": lambda self, B, U: 0.0})
    np.testing.assert_array_equal(complete(0.5, 10).push(3.0), [3.0])

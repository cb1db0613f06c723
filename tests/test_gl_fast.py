"""FastHistory's budgets and bookkeeping: the spectrum cache (``cache_bytes``), the FFT chunks
(``chunk_bytes``), the worst-case memory estimate against the buffers it holds, and the sums at the
places where the index bookkeeping could slip (the last samples before ``n_max``, levels that reach it,
rows leaving at block boundaries), each against the direct O(n^2) engine.

Found by mutation testing (``scripts/mutation_test.py bushframe/gl/fast.py``): each test fails on a
planted change of the code it names and checks a documented property (a limit respected, a sum equal to
the direct one), not the literal value of a default.
"""
from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
import scipy.fft
from test_gl import abs_sums, push_with_drops

import bushframe.gl.fast as fast_module
from bushframe.gl import DirectHistory, FastHistory, make_history


def _spectra_bytes(engine) -> int:
    return sum(v.nbytes for v in engine._spec.values())


def _push_all(engine, u):
    """Push every column of ``u``; returns T(1..N), shape (B, N)."""
    return np.stack([engine.push(u[:, k]) for k in range(u.shape[1])], axis=1)


def _direct(alpha, u, n_j=None):
    B, N = u.shape
    return _push_all(DirectHistory(alpha, N, n_j, batch=B), u)


def _assert_sums_equal(t_fast, t_dir, u, alpha, n_j=None):
    """Equal to rounding: relative to the sum of the absolute terms of each T(m)."""
    scale = abs_sums(u, alpha, n_j)[:, 1:t_fast.shape[1] + 1] + 1e-300
    err = np.abs(t_fast - t_dir) / scale
    assert np.max(err) < 1e-12, (np.max(err), np.unravel_index(np.argmax(err), err.shape))


class _FFTSpy:
    """Stands in for ``scipy.fft`` in bushframe.gl.fast: records the sample blocks transformed."""

    def __init__(self, engine_ref):
        self.engine_ref = engine_ref            # a one-element list: the engine, set after construction
        self.blocks = []                        # (rows, columns, padded size) of each sample block

    def module(self):
        def rfft(x, n, *args, **kwargs):
            e = self.engine_ref[0] if self.engine_ref else None
            if e is not None and np.shares_memory(x, e._u):
                self.blocks.append((x.shape[0], x.shape[1], n))
            return scipy.fft.rfft(x, n, *args, **kwargs)
        return SimpleNamespace(rfft=rfft, irfft=scipy.fft.irfft)


# ---------------------------------------------------------------------------
# the arguments
# ---------------------------------------------------------------------------

def test_fast_arguments_by_name_and_keyword_only_options():
    # alpha, n_max and n_j can be given by name (as HistoryEngine documents them); the options after them
    # are keyword-only, so that a fourth positional argument is not silently taken as the batch size
    e = FastHistory(alpha=0.5, n_max=100, n_j=7, batch=3, near=8)
    assert e.n_j == 7 and e.n_max == 100 and e.batch == 3 and e._r == 8
    with pytest.raises(TypeError):
        FastHistory(0.5, 100, None, 3)


# ---------------------------------------------------------------------------
# the spectrum cache: levels are cached while they fit in cache_bytes, never beyond it
# ---------------------------------------------------------------------------

def test_spectra_cached_while_they_fit_in_cache_bytes():
    # levels come into use in order s = near, 2 near, ...; a level's spectrum set (one rfft of length 2s per
    # distinct order: s + 1 complex numbers each) is cached when it fits in what the budget has left, so
    # the cached levels are the longest prefix whose cumulative size is within cache_bytes (inclusive).
    # Two distinct orders among three rows: the per-order size matters, not the number of rows.
    rng = np.random.default_rng(21)
    alpha = np.array([0.35, 0.8, 0.35])
    N, near = 300, 4
    u = rng.standard_normal((3, N))
    t_dir = _direct(alpha, u)
    levels = [4, 8, 16, 32, 64, 128, 256]
    need = np.cumsum([16 * 2 * (s + 1) for s in levels])
    budgets = sorted({0, 1, *need.tolist(), *(need - 1).tolist(), 10 * int(need[-1])})
    for budget in budgets:
        e = FastHistory(alpha, N, near=near, cache_bytes=budget)
        t = _push_all(e, u)
        k = int(np.sum(need <= budget))
        assert sorted(e._spec) == levels[:k], budget
        assert _spectra_bytes(e) == (need[k - 1] if k else 0) <= budget
        _assert_sums_equal(t, t_dir, u, alpha)


def test_default_cache_holds_spectra_of_several_mib():
    # the default budget (512 MiB) holds the spectra of 64 distinct orders over 4096 lags (7.9 MiB)
    rng = np.random.default_rng(22)
    alpha = np.linspace(0.05, 1.2, 64)
    N = 4096
    e = FastHistory(alpha, N)
    u = rng.standard_normal((64, N))
    for k in range(N):
        e.push(u[:, k])
    levels = [128, 256, 512, 1024, 2048, 4096]
    assert sorted(e._spec) == levels
    assert _spectra_bytes(e) == sum(16 * 64 * (s + 1) for s in levels) > 7 * 2**20


def test_default_cache_budget_bounds_the_estimate():
    # with the defaults, an engine whose spectra would need far more than 512 MiB counts 512 MiB at most
    # for them in its worst case (the documented default budget)
    alpha = np.linspace(0.05, 1.2, 16)               # 16 orders x 2**22 samples: 2 GiB of spectra
    kw = dict(max_bytes=2**50)
    big = FastHistory(alpha, 2**22, **kw)
    none = FastHistory(alpha, 2**22, cache_bytes=0, **kw)
    everything = FastHistory(alpha, 2**22, cache_bytes=2**50, **kw)
    assert everything.memory_estimate() - none.memory_estimate() > 2**30
    assert 0 < big.memory_estimate() - none.memory_estimate() <= 512 * 2**20


# ---------------------------------------------------------------------------
# the FFT chunks: a chunk's padded block stays within chunk_bytes
# ---------------------------------------------------------------------------

@pytest.mark.parametrize("alpha", [0.45, np.array([0.2, 0.7, 0.2, 1.3, 0.9])], ids=["shared", "rows"])
def test_fft_chunks_stay_within_chunk_bytes(alpha, monkeypatch):
    # every level transforms each row's block once, in chunks of rows whose padded block (rows x 2s
    # samples of 8 bytes) is at most chunk_bytes, one row per chunk when a single row does not fit
    rng = np.random.default_rng(23)
    B, N, near = 5, 300, 4
    u = rng.standard_normal((B, N))
    t_dir = _direct(alpha, u)
    ref = []
    spy = _FFTSpy(ref)
    monkeypatch.setattr(fast_module, "_scipy_fft", spy.module)
    for chunk in (1, 64 * 16 - 1, 64 * 16, 3 * 64 * 16, 3 * 64 * 16 + 1, 2 * 256 * 16, 8 * 2**20):
        spy.blocks.clear()
        ref[:] = [FastHistory(alpha, N, batch=B, near=near, chunk_bytes=chunk)]
        t = _push_all(ref[0], u)
        _assert_sums_equal(t, t_dir, u, alpha)
        assert spy.blocks
        for rows, cols, n2 in spy.blocks:
            assert n2 == 2 * cols
            assert rows == 1 or 8 * rows * n2 <= chunk, (chunk, rows, cols)
        # each level use covers all B rows: as many rows as (level uses) x B
        uses = sum(N // s for s in (4, 8, 16, 32, 64, 128, 256))
        assert sum(r for r, _, _ in spy.blocks) == uses * B


def test_default_chunk_stays_within_8_mib(monkeypatch):
    # 300 rows of a 2048-sample level: 9.8 MB padded; the default chunk (8 MiB) splits it
    rng = np.random.default_rng(24)
    B, N = 300, 2048
    ref = []
    spy = _FFTSpy(ref)
    monkeypatch.setattr(fast_module, "_scipy_fft", spy.module)
    ref.append(FastHistory(0.6, N, batch=B))
    u = rng.standard_normal((B, N))
    for k in range(N):
        ref[0].push(u[:, k])
    assert max(cols for _, cols, _ in spy.blocks) == 2048
    assert max(8 * rows * n2 for rows, _, n2 in spy.blocks) <= 8 * 2**20
    assert sum(rows for rows, cols, _ in spy.blocks if cols == 2048) == B


# ---------------------------------------------------------------------------
# the worst-case memory estimate is what the engine holds at n_max, plus the FFT work buffers
# ---------------------------------------------------------------------------

def _chunk_rows(spy, s):
    return max(rows for rows, cols, _ in spy.blocks if cols == s)


@pytest.mark.parametrize("alpha", [0.4, np.array([0.3, 0.6, 0.9])], ids=["shared", "rows"])
@pytest.mark.parametrize("chunk_bytes", [1, 30720, 33000, 8 * 2**20], ids=["row-chunks", "one-row", "two-rows", "all-rows"])
def test_fast_memory_estimate_is_what_it_holds_at_n_max(alpha, chunk_bytes, monkeypatch):
    # n_max = 2000 < the first buffer's 4096 columns: at n_max the sample buffer (n_max + near - 1 columns,
    # the first near - 1 are the rest before t_0), the pending sums (n_max + 1), the weights (lags up to
    # twice the largest level, 1024) and every level's spectra (all cached) have their full size. The
    # estimate is that, plus 8 bytes per row and near lag (the per-row near weights and T) and the FFT work
    # buffers of the largest level: four arrays of one chunk's rows x (s + 1) complex numbers.
    B, n_max, near = 3, 2000, 16
    ref = []
    spy = _FFTSpy(ref)
    monkeypatch.setattr(fast_module, "_scipy_fft", spy.module)
    ref.append(FastHistory(alpha, n_max, batch=B, near=near, chunk_bytes=chunk_bytes))
    e = ref[0]
    est = e.memory_estimate()
    u = np.random.default_rng(25).standard_normal((B, n_max))
    for k in range(n_max):
        e.push(u[:, k])
    U = np.unique(alpha).size
    assert e._u.shape == (B, n_max + near - 1) and e._acc.shape == (B, n_max + 1)
    assert e._w_u.shape == (U, 2048)
    spectra = _spectra_bytes(e)
    assert sorted(e._spec) == [16, 32, 64, 128, 256, 512, 1024]
    rows = _chunk_rows(spy, 1024)
    work = 4 * rows * 16 * (1024 + 1)
    assert est == e._u.nbytes + e._acc.nbytes + e._w_u.nbytes + spectra + 8 * B * near + work
    # a budget below the spectra's size: the estimate counts the budget for them
    for budget in (0, spectra // 3, spectra, 2 * spectra):
        e_b = FastHistory(alpha, n_max, batch=B, near=near, chunk_bytes=chunk_bytes, cache_bytes=budget)
        assert e_b.memory_estimate() == est - spectra + min(budget, spectra)


def test_fast_memory_estimate_of_a_truncated_history():
    # levels only up to n_j: the weights and spectra of lags beyond it are never built nor counted
    B, n_max, near, n_j = 2, 2000, 16, 300
    e = FastHistory(np.array([0.3, 0.7]), n_max, n_j, batch=B, near=near)
    u = np.random.default_rng(26).standard_normal((B, n_max))
    t = _push_all(e, u)
    _assert_sums_equal(t, _direct(np.array([0.3, 0.7]), u, n_j), u, np.array([0.3, 0.7]), n_j)
    assert sorted(e._spec) == [16, 32, 64, 128, 256] and e._w_u.shape == (2, 512)
    work = 4 * B * 16 * (256 + 1)
    assert e.memory_estimate() == (8 * B * (n_max + near - 1) + 8 * B * (n_max + 1) + e._w_u.nbytes
                                   + _spectra_bytes(e) + 8 * B * near + work)


# ---------------------------------------------------------------------------
# the index bookkeeping: growth from small buffers, rows leaving, levels cached after rows left
# ---------------------------------------------------------------------------

GROWTH_CASES = [
    # (near, n_j, drops: rows leaving before sample k)
    (2, None, {}),
    (4, None, {1: [0, 5], 64: [11], 129: [2, 3, 30]}),    # rows leave right after the first sample
    (16, None, {96: [1], 200: [4, 7]}),
    (16, 40, {33: [0], 160: [9, 10]}),
    (4, 5, {8: [3], 100: [6]}),
    (16, 5, {0: [1], 50: [2]}),        # n_j < near: no levels, only the near sum; a row leaves at once
    (8, 8, {}),                        # n_j = near: one level
    (2, 1, {}),                        # no levels, more rows than pending-sum columns
]


@pytest.mark.parametrize("near, n_j, drops", GROWTH_CASES)
def test_growth_from_small_buffers_with_many_rows(near, n_j, drops, monkeypatch):
    # initial buffers of 8 columns (instead of 4096) and 40 rows: every growth, in-place shift and keep()
    # of the sample and pending-sum buffers happens within 300 samples, with more rows than columns. The
    # sums equal the direct engine's, and a buffer that grows never reaches past its virtual length (n_max +
    # near - 1 sample columns, n_max + 1 pending sums; an in-place shift keeps the buffer's length).
    monkeypatch.setattr(fast_module, "_INITIAL_COLUMNS", 8)
    rng = np.random.default_rng(near * 100 + (n_j or 0))
    B, N = 40, 300
    alpha = rng.uniform(0.05, 1.5, B)
    alpha[::4] = alpha[1]                             # some rows share an order
    u = rng.standard_normal((B, N))
    e = FastHistory(alpha, N, n_j, batch=B, near=near)
    ref = DirectHistory(alpha, N, n_j, batch=B)
    rows = np.arange(B)
    scale = abs_sums(u, alpha, n_j)
    grown = {"_u": 0, "_acc": 0}
    for k in range(N):
        if k in drops:
            mask = ~np.isin(rows, drops[k])
            rows = rows[mask]
            e.keep(mask)
            ref.keep(mask)
        widths = {name: getattr(e, name).shape[1] for name in grown}
        t, t_ref = e.push(u[rows, k]), ref.push(u[rows, k])
        assert np.all(np.abs(t - t_ref) <= 1e-12 * scale[rows, k + 1] + 1e-300), k
        for name, limit, off in (("_u", N + near - 1, e._u_off), ("_acc", N + 1, e._acc_off)):
            if getattr(e, name).shape[1] > widths[name]:
                grown[name] += 1
                assert off + getattr(e, name).shape[1] <= limit, (name, k)
    assert grown["_u"] or e._u_off > 0           # the sample buffer grew or shifted


def test_level_cached_after_rows_leave_uses_its_own_lags():
    # a budget too small for the three orders' spectra of the larger levels: once rows leave and one order
    # is left, those levels fit and are cached at their next use, from the weights of their own lags
    # [s, 2s) although the weights have grown further by then
    rng = np.random.default_rng(27)
    alpha = np.array([0.3, 0.6, 0.9])
    N, near = 600, 4
    u = rng.standard_normal((3, N))
    budget = 16 * 1 * sum(s + 1 for s in (4, 8, 16, 32, 64, 128))     # one order's spectra up to 128
    e = FastHistory(alpha, N, near=near, cache_bytes=budget)
    ref = DirectHistory(alpha, N)
    for k in range(300):
        e.push(u[:, k])
        ref.push(u[:, k])
    assert 64 not in e._spec                       # three orders: over budget
    mask = np.array([False, True, False])
    e.keep(mask)
    ref.keep(mask)
    scale = abs_sums(u[1:2], 0.6, None)
    for k in range(300, N):
        t, t_ref = e.push(u[1:2, k]), ref.push(u[1:2, k])
        assert np.all(np.abs(t - t_ref) <= 1e-12 * scale[:, k + 1]), k
    assert {32, 64, 128} <= set(e._spec) and _spectra_bytes(e) <= budget
    assert e._w_u.shape[1] > 256


def test_fast_memory_estimate_without_levels():
    # n_j < near: no far-history levels, no spectra and no FFT work buffers; at n_max the estimate is the
    # sample buffer, the pending sums (all zero), the near weights and 8 bytes per row and near lag
    B, n_max, near = 3, 500, 16
    for n_j in (0, 5, 15):
        e = FastHistory(np.array([0.2, 0.9, 0.2]), n_max, n_j, batch=B, near=near)
        u = np.random.default_rng(28).standard_normal((B, n_max))
        t = _push_all(e, u)
        _assert_sums_equal(t, _direct(np.array([0.2, 0.9, 0.2]), u, n_j), u, np.array([0.2, 0.9, 0.2]), n_j)
        assert not e._levels and not e._spec
        assert e._w_u.shape == (2, near)
        assert e.memory_estimate() == e._u.nbytes + e._acc.nbytes + e._w_u.nbytes + 8 * B * near


def test_make_history_kind_from_a_runtime_string():
    # the kind comes from the solver settings (rk4gl's history): a string equal to "direct" / "auto" / "fast" but not the same
    # object as the literal picks the same engine
    direct, auto, fast = ("".join(["dir", "ect"]), "".join(["au", "to"]), "".join(["fa", "st"]))
    assert type(make_history(0.5, 10**5, kind=direct, near=64)) is DirectHistory
    assert type(make_history(0.5, 10**5, kind=auto)) is FastHistory
    assert type(make_history(0.5, 100, kind=auto)) is DirectHistory
    assert type(make_history(0.5, 100, kind=fast)) is FastHistory


def test_near_sum_only_past_the_first_buffer():
    # n_j < near over more samples than the first buffers hold (4096 columns): the sample buffer slides and
    # the pending-sum buffer (all zero, no levels) is shifted at its end
    rng = np.random.default_rng(29)
    alpha = np.array([0.4, 1.1])
    N, n_j = 5000, 6
    u = rng.standard_normal((2, N))
    e = FastHistory(alpha, N, n_j, near=16)
    _assert_sums_equal(_push_all(e, u), _direct(alpha, u, n_j), u, alpha, n_j)
    assert e._u_off > 0 and e._acc_off > 0


@pytest.mark.parametrize("near", [2, 4])
def test_orders_leave_while_the_weights_are_short(near):
    # the smallest near (weights of `near` lags before the first level): rows leave after one sample and
    # take an order with them; the remaining rows keep their own orders' weights
    rng = np.random.default_rng(30)
    alpha = np.array([0.2, 0.5, 0.9, 0.5])
    u = rng.standard_normal((4, 40))
    (t_dir,), rows = push_with_drops([DirectHistory(alpha, 40)], u, {1: [1, 3]})
    (t_fast,), _ = push_with_drops([FastHistory(alpha, 40, near=near)], u, {1: [1, 3]})
    assert list(rows) == [0, 2]
    scale = abs_sums(u, alpha, None)[rows] + 1e-300
    assert np.max(np.abs(t_fast[rows] - t_dir[rows]) / scale) < 1e-12

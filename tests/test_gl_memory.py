"""Memory behaviour of the GL history engines: buffers grow with the samples pushed.

The engines allocate their per-row buffers, weights and weight spectra on
demand (capacity doubling, dropping the columns no push can read any more),
so what they hold follows the samples pushed and not ``n_max``; the results
must not change through the growth steps, ``keep()`` calls and window
shifts of a truncated history. ``memory_estimate()`` stays the worst case.
"""
from __future__ import annotations

import numpy as np
import pytest
from test_gl import abs_sums, push_with_drops  # shared with the engine tests

from bushframe.gl import (
    DirectHistory,
    FastHistory,
    HistoryFullError,
    HistoryMemoryError,
    gl_derivative,
    gl_weights,
)


def held_bytes(engine) -> int:
    """Bytes of all arrays an engine holds (whole buffers behind views, spectra included)."""
    seen, total = set(), 0

    def add(a):
        nonlocal total
        base = a if a.base is None else a.base
        if isinstance(base, np.ndarray) and id(base) not in seen:
            seen.add(id(base))
            total += base.nbytes

    for v in vars(engine).values():
        if isinstance(v, np.ndarray):
            add(v)
        elif isinstance(v, dict):
            for a in v.values():
                if isinstance(a, np.ndarray):
                    add(a)
    return total


def test_weights_are_prefix_consistent():
    # weights are built in pieces as lags come into use: a longer run must
    # start with exactly the shorter one
    a = np.array([0.05, 0.3, 0.77, 1.4])
    long = gl_weights(a, 20000)
    for n in (1, 2, 129, 4096, 8193):
        np.testing.assert_array_equal(gl_weights(a, n), long[:, :n])


@pytest.mark.parametrize("n_j, near", [(None, 16), (None, 128), (3000, 32), (700, 16)])
def test_equal_through_growth_and_keep(n_j, near):
    # n_max far above the samples pushed; rows leave at growth boundaries
    # (4096, 8192 samples) and in between, shared and distinct orders
    rng = np.random.default_rng(17 + (n_j or 0) + near)
    B, N, n_max = 9, 10000, 300_000
    alpha = rng.uniform(0.05, 1.0, B)
    alpha[1::3] = alpha[0]
    u = rng.standard_normal((B, N)) * rng.uniform(0.1, 10.0, (B, 1))
    drops = {511: [2], 4096: [0, 5], 4097: [7], 8192: [1], 8200: [3]}
    engines = [DirectHistory(alpha, n_max, n_j, batch=B),
               FastHistory(alpha, n_max, n_j, batch=B, near=near),
               FastHistory(alpha, n_max, n_j, batch=B, near=near, cache_bytes=0)]
    (t_dir, t_fast, t_nocache), rows = push_with_drops(engines, u, drops)
    assert list(rows) == [4, 6, 8]
    scale = abs_sums(u, alpha, n_j)[rows] + 1e-300
    for t in (t_fast, t_nocache):
        assert np.max(np.abs(t[rows] - t_dir[rows]) / scale) < 1e-12
    # the weight spectra are deterministic: cached or not, the same numbers
    np.testing.assert_array_equal(t_fast[rows], t_nocache[rows])
    ref = (gl_derivative(u, alpha, 1.0, n_j) - u)[rows]        # T(0..N-1)
    err = np.abs(t_dir[rows, :N] - ref) / (scale[:, :N] + np.abs(u[rows]))
    assert np.max(err) < 1e-11


@pytest.mark.parametrize("cls, kw", [(DirectHistory, {}), (FastHistory, {"near": 8})])
def test_truncated_window_shifts(cls, kw):
    # a short history over many samples: the buffers slide instead of growing
    rng = np.random.default_rng(4)
    B, N, n_j = 4, 20000, 50
    alpha = np.array([0.2, 0.5, 0.5, 0.9])
    u = rng.standard_normal((B, N))
    e = cls(alpha, 10**6, n_j, batch=B, **kw)
    (t,), rows = push_with_drops([e], u, {9000: [1]})
    ref = (gl_derivative(u, alpha, 1.0, n_j) - u)[rows, 1:]
    scale = abs_sums(u, alpha, n_j)[rows, 1:N] + np.abs(u[rows, 1:])
    assert np.max(np.abs(t[rows, 1:N] - ref) / scale) < 1e-12
    # holds the window and the initial capacity, not the 20000 samples pushed
    assert e._u.shape[1] <= 4096 + 2 * n_j
    assert held_bytes(e) < 8 * B * 4 * 4096


def test_fill_to_n_max_across_growth():
    # n_max just past a doubling: the last growth is capped at n_max
    rng = np.random.default_rng(9)
    n_max = 4096 + 300
    u = rng.standard_normal((3, n_max))
    alpha = np.array([0.3, 0.6, 0.3])
    engines = [DirectHistory(alpha, n_max), FastHistory(alpha, n_max, near=16)]
    (t_dir, t_fast), rows = push_with_drops(engines, u, {})
    scale = abs_sums(u, alpha, None) + 1e-300
    assert np.max(np.abs(t_fast - t_dir) / scale) < 1e-12
    for e in engines:
        assert e.n == n_max
        with pytest.raises(HistoryFullError):
            e.push(np.zeros(3))
    assert engines[0]._u.shape[1] == n_max


@pytest.mark.parametrize("alpha", [0.3, "rows"])
@pytest.mark.parametrize("cls", [DirectHistory, FastHistory])
def test_held_memory_follows_samples_pushed(cls, alpha):
    B, n_max = 8, 2_000_000
    if alpha == "rows":
        alpha = np.linspace(0.1, 0.9, B)                   # one weight set per row
    e = cls(alpha, n_max, batch=B)
    # worst-case estimate for the planner, and nothing of that size up front
    assert e.memory_estimate() >= 8 * B * n_max
    assert held_bytes(e) <= 8 * 3 * B * 8192
    rng = np.random.default_rng(0)
    sizes = []
    for n in (1000, 5000, 20000):
        while e.n < n:
            e.push(rng.standard_normal(B))
        sizes.append(held_bytes(e))
        # O(n) per row: sample and pending-sum buffers, weights (and their
        # spectra, one set per distinct order), a few times n at most
        U = len(np.unique(alpha))
        assert held_bytes(e) <= 8 * (B + U) * 16 * max(n, 4096)
        assert e._u.shape[1] <= 2 * max(n, 4096) + 256
        if cls is FastHistory:
            assert e._acc.shape[1] <= 4 * max(n, 4096)
            assert e._w_u.shape[1] <= 4 * max(n, 4096)
            assert all(s <= n for s in e._spec)           # spectra only of levels used
    assert sizes[-1] < e.memory_estimate() / 20
    # rows leaving release their memory once at most half of them are left
    before = held_bytes(e)
    e.keep(np.arange(B) < 2)
    assert e._u.shape[0] == 2 and e._u.base is None
    assert held_bytes(e) < before / 2


def test_memory_limit_is_still_worst_case():
    # the construction check refuses on the n_max estimate although nothing is allocated yet
    with pytest.raises(HistoryMemoryError):
        FastHistory(0.5, 10**8, batch=200)
    e = FastHistory(0.5, 400 * 512 + 2, batch=400)
    assert e.memory_estimate() > 2 * 8 * 400 * 400 * 512
    assert held_bytes(e) < e.memory_estimate() / 50


@pytest.mark.parametrize("seed", range(6))
def test_random_batches_keep_masks_and_truncation(seed):
    # random orders, truncations, near sizes, n_max and keep() points
    rng = np.random.default_rng(1000 + seed)
    B = int(rng.integers(1, 10))
    N = int(rng.integers(2000, 9000))
    n_max = N + int(rng.integers(0, 3)) * 50_000
    near = int(2 ** rng.integers(1, 8))
    n_j = [None, int(rng.integers(0, 40)), int(rng.integers(100, 5000)), 8 * near][seed % 4]
    alpha = (rng.uniform(0.05, 1.5, B) if seed % 3 else
             np.where(rng.random(B) < 0.5, 0.3, 0.7))
    u = rng.standard_normal((B, N)) * rng.uniform(0.1, 10.0, (B, 1))
    drops, left = {}, list(range(B))
    for at in sorted(rng.integers(1, N, 3)):
        if len(left) > 1:
            gone = [int(r) for r in rng.choice(left, int(rng.integers(1, len(left))), replace=False)]
            drops[int(at)] = gone
            left = [r for r in left if r not in gone]
    engines = [DirectHistory(alpha, n_max, n_j, batch=B),
               FastHistory(alpha, n_max, n_j, batch=B, near=near)]
    (t_dir, t_fast), rows = push_with_drops(engines, u, drops)
    assert list(rows) == left
    scale = abs_sums(u, alpha, n_j)[rows] + 1e-300
    fin = np.isfinite(t_dir[rows])
    assert np.array_equal(fin, np.isfinite(t_fast[rows]))
    assert np.max(np.abs(t_fast[rows] - t_dir[rows])[fin] / scale[fin]) < 1e-12
    ref = (gl_derivative(u, alpha, 1.0, n_j) - u)[rows]
    err = np.abs(t_dir[rows, :N] - ref) / (scale[:, :N] + np.abs(u[rows]))
    assert np.nanmax(err) < 1e-11

"""Benchmarks of the GL history engines (pytest-benchmark).

Push loops of :class:`~bushframe.gl.DirectHistory` and
:class:`~bushframe.gl.FastHistory` at ``B = 200`` rows, with ``n_max`` equal
to the samples pushed and, as in the RK4/GL solver, ``n_max`` of 400 periods
of 512 points while only the first ``n`` samples are pushed (the engines'
buffers grow with the samples, so this must not cost more)::

    python -m pytest benchmarks/bench_gl.py --benchmark-enable -q
    python -m pytest benchmarks/bench_gl.py --benchmark-enable -q -m "not slow"

Every benchmark checks what the engine returned at every push, ``T(1) .. T(n)``, against the direct
sum ``T(m) = sum_{j=1}^{m} w_j u[m - j]`` computed in the same test by :func:`numpy.convolve`, with the
weights ``w_j = (-1)^j binom(alpha, j)`` from :func:`scipy.special.binom` (not the package's
recurrence), relative to ``sum_j |w_j u[m-j]|``: within ``GL_RTOL`` (the engines' documented accuracy is
about 1e-15 relative to that scale; the reference's own summation adds ``sqrt(n) eps``-level rounding).
In quick mode (``BUSHFRAME_BENCH_QUICK``, benchmarks/README.md) ``B = 20`` rows and ``n`` = 512, 2048
(and 4096 for the slow case), every row checked; at full size the check reads ``CHECK_ROWS`` rows.
The timed loop stores each returned ``T`` into a preallocated (n, B) array (one row copy per push,
which the figures recorded before this check did not include).

Run as a script for the accuracy / speed table (fast against direct, for
``B = 1, 50, 200`` and ``n`` up to 61440 = 120 periods of 512 points)::

    PYTHONPATH=. python benchmarks/bench_gl.py [--quick]
"""
from __future__ import annotations

import sys
import time

import numpy as np
import pytest
from scipy.special import binom

from bushframe.gl import DirectHistory, FastHistory, gl_weights

from conftest import full_or_quick, slow_in_full_mode

__all__ = ["push_all", "direct_history_sums", "check_against_direct_sum", "accuracy_and_speed"]

ALPHA = 0.3      # chamber-wall order of the baseline, [-]
B = full_or_quick(200, 20)          # rows: frequencies x amplitudes x parameter sets
#: samples pushed: (fast case, second case, slow case)
N_CASES = full_or_quick((4096, 16384, 65536), (512, 2048, 4096))
#: rows of the full-size runs checked against the direct sum (all rows in quick mode)
CHECK_ROWS = (0, 1, 99, 199)
#: largest |T_engine - T_direct| / sum_j |w_j u[m-j]| accepted [-]
GL_RTOL = 1e-12


def push_all(engine, u, out=None):
    """Push every row ``u[k]`` (shape (B,)) of ``u`` (shape (n, B)) into ``engine``; ``out[k]`` (shape
    (n, B), optional) receives the returned ``T(k + 1)``."""
    push = engine.push
    if out is None:
        for row in u:
            push(row)
    else:
        for k, row in enumerate(u):
            out[k] = push(row)
    return engine


def direct_history_sums(u, alpha):
    """``T(1..n)`` (shape (n, C)) of the columns of ``u`` (shape (n, C)) and their scales ``sum_j |w_j u[m-j]|``,
    by direct summation (:func:`numpy.convolve`) with ``w_j = (-1)^j binom(alpha, j)``."""
    n = u.shape[0]
    j = np.arange(1, n + 1)
    w = (-1.0) ** j * binom(alpha, j)                  # w_1 .. w_n
    T = np.column_stack([np.convolve(w, u[:, c])[:n] for c in range(u.shape[1])])
    scale = np.column_stack([np.convolve(np.abs(w), np.abs(u[:, c]))[:n] for c in range(u.shape[1])])
    return T, scale


def check_against_direct_sum(benchmark, engine, u, out):
    """Assert every returned ``T(m)`` (``out``, (n, B)) and ``engine.t_current`` against the direct sum."""
    n, batch = u.shape
    assert engine.n == n
    cols = np.arange(batch) if batch <= 20 else np.array(CHECK_ROWS)
    T, scale = direct_history_sums(u[:, cols], ALPHA)
    err = float(np.max(np.abs(out[:, cols] - T) / scale))
    benchmark.extra_info["max_rel_error_vs_direct_sum"] = err
    assert err < GL_RTOL, f"{type(engine).__name__}: T differs from the direct sum by {err:.2e} (relative)"
    assert np.allclose(engine.t_current[cols], T[-1], rtol=0, atol=GL_RTOL * scale[-1].max())


def _setup(cls, n, batch, seed=0, n_max=None):
    """Set-up of one round: a fresh engine, the signal ``u`` (n, batch) and the output array (kept in
    ``setup.last`` for the check after the rounds)."""
    def setup():
        u = np.random.default_rng(seed).standard_normal((n, batch))
        out = np.full((n, batch), np.nan)
        setup.last = (u, out)
        return (cls(ALPHA, n if n_max is None else n_max, batch=batch), u, out), {}
    return setup


@pytest.mark.parametrize("cls", [DirectHistory, FastHistory], ids=["direct", "fast"])
@pytest.mark.parametrize("n", [N_CASES[0], N_CASES[1], pytest.param(N_CASES[2], marks=slow_in_full_mode())])
def test_push_loop(benchmark, cls, n):
    benchmark.group = f"GL history push loop, B={B}, n={n}"
    rounds = 1 if (cls is DirectHistory and n > N_CASES[0]) or n > N_CASES[1] else 3
    setup = _setup(cls, n, B)
    t0 = time.perf_counter()
    engine = benchmark.pedantic(push_all, setup=setup, rounds=rounds, iterations=1, warmup_rounds=0)
    benchmark.extra_info["us_per_push"] = (time.perf_counter() - t0) / (rounds * n) * 1e6
    check_against_direct_sum(benchmark, engine, *setup.last)


#: ``n_max`` the RK4/GL solver reserves: 400 periods of 512 points (+2) [samples]
SOLVER_N_MAX = 400 * 512 + 2


@pytest.mark.parametrize("n", [N_CASES[0], N_CASES[1]])
def test_push_loop_solver_n_max(benchmark, n):
    benchmark.group = f"GL history push loop, B={B}, n={n}, n_max={SOLVER_N_MAX}"
    setup = _setup(FastHistory, n, B, n_max=SOLVER_N_MAX)
    t0 = time.perf_counter()
    engine = benchmark.pedantic(push_all, setup=setup, rounds=3, iterations=1, warmup_rounds=0)
    benchmark.extra_info["us_per_push"] = (time.perf_counter() - t0) / (3 * n) * 1e6
    check_against_direct_sum(benchmark, engine, *setup.last)


# ---------------------------------------------------------------------------
# accuracy / speed table (script)
# ---------------------------------------------------------------------------

def _abs_sum_last(u, alpha, m):
    """sum_{j=1}^{m} |w_j u[m-j]| per row, u shape (n, B)."""
    w = np.abs(gl_weights(alpha, m + 1))[1:]            # w_1 .. w_m
    return w @ np.abs(u[m - 1::-1][:m])


def accuracy_and_speed(batches=(1, 50, 200), n=61440, n_j=None, probe_every=1,
                       out=sys.stdout):
    """Run both engines on the same random signal and print error and time.

    The error is ``max |T_fast - T_direct| / sum_j |w_j u[m-j]|`` over all
    steps (``probe_every`` thins the steps whose scale is evaluated).
    """
    rng = np.random.default_rng(1)
    for batch in batches:
        u = rng.standard_normal((n, batch))
        times, results = {}, {}
        for cls in (DirectHistory, FastHistory):
            e = cls(ALPHA, n, n_j, batch=batch)
            res = np.empty((n, batch))
            t0 = time.perf_counter()
            push = e.push
            for k in range(n):
                res[k] = push(u[k])
            times[cls] = time.perf_counter() - t0
            results[cls] = res
        diff = np.abs(results[FastHistory] - results[DirectHistory])
        steps = np.arange(0, n, probe_every)
        worst = 0.0
        L = n if n_j is None else n_j
        for k in steps:
            m = k + 1
            uu = u[max(0, m - L):m]
            scale = _abs_sum_last(uu, ALPHA, uu.shape[0])
            worst = max(worst, float(np.max(diff[k] / scale)))
        td, tf = times[DirectHistory], times[FastHistory]
        print(f"B={batch:4d} n={n:6d} n_j={n_j}: direct {td:8.2f} s ({td / n * 1e6:7.1f} us/push)"
              f"  fast {tf:6.2f} s ({tf / n * 1e6:6.1f} us/push)  speed-up {td / tf:6.1f}"
              f"  max rel err {worst:.2e}", file=out, flush=True)


if __name__ == "__main__":
    if "--quick" in sys.argv:
        accuracy_and_speed(batches=(1, 50), n=16384, probe_every=7)
    else:
        for n in (4096, 16384):
            accuracy_and_speed(n=n, probe_every=7)
        accuracy_and_speed(n=61440, probe_every=61)
        accuracy_and_speed(batches=(50,), n=61440, n_j=10000, probe_every=61)

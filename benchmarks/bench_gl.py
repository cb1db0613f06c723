"""Benchmarks of the GL history engines (pytest-benchmark).

Push loops of :class:`~bushframe.gl.DirectHistory` and
:class:`~bushframe.gl.FastHistory` at ``B = 200`` rows, with ``n_max`` equal
to the samples pushed and, as in the RK4/GL solver, ``n_max`` of 400 periods
of 512 points while only the first ``n`` samples are pushed (the engines'
buffers grow with the samples, so this must not cost more)::

    python -m pytest benchmarks/bench_gl.py --benchmark-enable -q
    python -m pytest benchmarks/bench_gl.py --benchmark-enable -q -m "not slow"

Run as a script for the accuracy / speed table (fast against direct, for
``B = 1, 50, 200`` and ``n`` up to 61440 = 120 periods of 512 points)::

    PYTHONPATH=. python benchmarks/bench_gl.py [--quick]
"""
from __future__ import annotations

import sys
import time

import numpy as np
import pytest

from bushframe.gl import DirectHistory, FastHistory, gl_weights

__all__ = ["push_all", "accuracy_and_speed"]

ALPHA = 0.3      # chamber-wall order of the baseline, [-]
B = 200          # rows: frequencies x amplitudes x parameter sets


def push_all(engine, u):
    """Push every row ``u[k]`` (shape (B,)) of ``u`` (shape (n, B)) into ``engine``."""
    push = engine.push
    for row in u:
        push(row)
    return engine


def _setup(cls, n, batch, seed=0, n_max=None):
    def setup():
        u = np.random.default_rng(seed).standard_normal((n, batch))
        return (cls(ALPHA, n if n_max is None else n_max, batch=batch), u), {}
    return setup


@pytest.mark.parametrize("cls", [DirectHistory, FastHistory], ids=["direct", "fast"])
@pytest.mark.parametrize("n", [4096, 16384, pytest.param(65536, marks=pytest.mark.slow)])
def test_push_loop(benchmark, cls, n):
    benchmark.group = f"GL history push loop, B={B}, n={n}"
    rounds = 1 if (cls is DirectHistory and n > 4096) or n > 16384 else 3
    t0 = time.perf_counter()
    engine = benchmark.pedantic(push_all, setup=_setup(cls, n, B), rounds=rounds,
                                iterations=1, warmup_rounds=0)
    benchmark.extra_info["us_per_push"] = (time.perf_counter() - t0) / (rounds * n) * 1e6
    assert engine.n == n


#: ``n_max`` the RK4/GL solver reserves: 400 periods of 512 points (+2) [samples]
SOLVER_N_MAX = 400 * 512 + 2


@pytest.mark.parametrize("n", [4096, 16384])
def test_push_loop_solver_n_max(benchmark, n):
    benchmark.group = f"GL history push loop, B={B}, n={n}, n_max={SOLVER_N_MAX}"
    t0 = time.perf_counter()
    engine = benchmark.pedantic(push_all, setup=_setup(FastHistory, n, B, n_max=SOLVER_N_MAX),
                                rounds=3, iterations=1, warmup_rounds=0)
    benchmark.extra_info["us_per_push"] = (time.perf_counter() - t0) / (3 * n) * 1e6
    assert engine.n == n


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

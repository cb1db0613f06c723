"""Benchmarks of the harmonic-balance solver (pytest-benchmark).

The target case is model IV-1 (cubic chamber springs, tanh friction with
``sigma = 1000 s/m``, turbulent track) over the default sweep, 4 amplitudes
(0.1, 0.5, 1, 2 mm) x 50 frequencies (1..50 Hz), all 200 rows in one call of
:func:`bushframe.solvers.hb.solve_hb` with the default settings
(``k_tol = 1e-5``). Looser tolerances (1e-4, used by the fitter, and 1e-3)
and the linear model II show how the cost splits between the nonlinear
resolution and the fixed work. ``test_iv1_warm_start`` times the rows of a
finite-difference Jacobian: every parameter 0.2 % up, solved cold (full
refinement ladder) and warm-started from the base solution at its (H, M)
without refinement (``solve_hb(start=..., refine=False)``), as the fitter
does. Run::

    python -m pytest benchmarks/bench_hb.py --benchmark-enable -q
    python -m pytest benchmarks/bench_hb.py --benchmark-enable -q --benchmark-timer time.process_time

The second form reports CPU time of the benchmark process (less sensitive
to other load on a shared machine); ``extra_info`` holds both CPU
(``seconds``) and wall-clock (``wall_seconds``) time of every round, the
harmonic counts and instants the rows needed, and the Newton iterations.
"""
from __future__ import annotations

import time

import numpy as np
import pytest

from bushframe.solvers.hb import HBSettings, solve_hb

from conftest import AMPLITUDES, FREQUENCIES

__all__ = ["run_hb"]


def run_hb(benchmark, asm, prep, f, a, settings, rounds=3):
    """Benchmark ``solve_hb`` over ``rounds`` rounds; returns the last result."""
    out = {"cpu": [], "wall": []}

    def once():
        t0, c0 = time.perf_counter(), time.process_time()
        out["r"] = solve_hb(asm, prep, f, a, settings)
        out["wall"].append(time.perf_counter() - t0)
        out["cpu"].append(time.process_time() - c0)

    benchmark.pedantic(once, rounds=rounds, iterations=1, warmup_rounds=1)
    r = out["r"]
    d = r.diagnostics

    def hist(v):
        u, c = np.unique(v, return_counts=True)
        return {int(k): int(n) for k, n in zip(u, c)}

    benchmark.extra_info.update(
        rows=int(prep.B), converged=int(r.converged.sum()), seconds=min(out["cpu"]),
        wall_seconds=min(out["wall"]), harmonics=hist(d["harmonics"]), samples=hist(d["samples"]),
        newton_iterations_total=int(d["iterations"].sum()), newton_iterations_max=int(d["iterations"].max()),
        k_tol=settings.k_tol)
    return r


@pytest.mark.parametrize("k_tol", [1e-5, 1e-4, 1e-3], ids=["default-1e-5", "1e-4", "1e-3"])
def test_iv1_default_sweep(benchmark, batch, k_tol):
    benchmark.group = "HB, IV-1, 4 x 50 points"
    asm, prep, f, a = batch("IV-1", AMPLITUDES, FREQUENCIES)
    r = run_hb(benchmark, asm, prep, f, a, HBSettings(k_tol=k_tol), rounds=3 if k_tol == 1e-5 else 2)
    assert r.converged.all()
    assert np.all(r.diagnostics["k_change"] < k_tol)


def test_linear_ii_default_sweep(benchmark, batch):
    benchmark.group = "HB, II (linear), 4 x 50 points"
    asm, prep, f, a = batch("II", AMPLITUDES, FREQUENCIES)
    r = run_hb(benchmark, asm, prep, f, a, HBSettings())
    assert r.converged.all()
    K_tf = asm.stiffness(prep, 2j * np.pi * f)
    err = float(np.max(np.abs(r.K - K_tf) / np.abs(K_tf)))
    benchmark.extra_info["max_rel_error_vs_tf"] = err
    assert err < 1e-9


#: the parameters perturbed in test_iv1_warm_start (each 0.2 % up, as in a forward-difference Jacobian)
WARM_KEYS = ("k_r", "eta_c", "mu_c", "xi_R")


def jacobian_batch(name="IV-1", keys=WARM_KEYS, rel=2e-3, amplitudes=(1e-4, 2e-3), freqs=FREQUENCIES):
    """(asm, base prep, perturbed prep, f, a, tiled f, tiled a) of one forward-difference Jacobian's rows."""
    from bushframe.model import load_model
    from bushframe.sweep import batch_grid

    from conftest import MODEL_DEFS

    m = load_model(MODEL_DEFS / f"{name}.yaml")
    asm = m.assembly()
    amp, f = batch_grid(amplitudes, freqs)
    base = m.parameters.evaluate(amp)
    sets = [m.with_values({k: m.parameters[k].value * (1 + rel)}).parameters.evaluate(amp) for k in keys]
    stacked = {k: np.concatenate([s[k] for s in sets]) for k in base}
    n = len(keys)
    return (asm, asm.prepare(base, len(amp)), asm.prepare(stacked, n * len(amp)), f, amp,
            np.tile(f, n), np.tile(amp, n))


@pytest.mark.parametrize("mode", ["cold", "warm"])
def test_iv1_warm_start(benchmark, mode):
    benchmark.group = "HB, IV-1 Jacobian rows, 4 sets x 100 points"
    asm, pb, pp, f, a, ft, at = jacobian_batch()
    st = HBSettings(k_tol=1e-4)
    base = solve_hb(asm, pb, f, a, st)
    assert base.converged.all()
    start = base.state.take(np.tile(np.arange(len(f)), len(ft) // len(f))) if mode == "warm" else None
    out = {}

    def once():
        out["r"] = solve_hb(asm, pp, ft, at, st, start=start, refine=False)

    benchmark.pedantic(once, rounds=3, iterations=1, warmup_rounds=1)
    r = out["r"]
    assert r.converged.all()
    benchmark.extra_info.update(mode=mode, rows=int(pp.B),
                                newton_iterations_total=int(r.diagnostics["iterations"].sum()))


@pytest.mark.parametrize("batch_rows", [None, 400, 200, 50], ids=["all-at-once", "400", "200", "50"])
def test_iv1_parts(benchmark, batch, batch_rows):
    """2600 rows (13 parameter sets x 200 points, three parameters perturbed by 1 % per row), k_tol 1e-4,
    solved in parts of ``batch_rows`` rows (``HBSettings.batch_rows``)."""
    benchmark.group = "HB, IV-1, 2600 rows in parts"
    asm, prep, f, a = batch("IV-1", AMPLITUDES, FREQUENCIES)
    reps = 13
    f, a = np.tile(f, reps), np.tile(a, reps)
    from bushframe.model import load_model  # noqa: PLC0415

    from conftest import MODEL_DEFS  # noqa: PLC0415
    m = load_model(MODEL_DEFS / "IV-1.yaml")
    vals = m.parameters.evaluate(a)
    rng = np.random.default_rng(0)
    for k in ("eta_c", "mu_c", "k_r"):
        vals[k] = vals[k] * (1 + 0.01 * rng.standard_normal(a.size))
    prep = m.assembly().prepare(vals, a.size)
    r = run_hb(benchmark, m.assembly(), prep, f, a, HBSettings(k_tol=1e-4, batch_rows=batch_rows), rounds=1)
    assert r.converged.all()

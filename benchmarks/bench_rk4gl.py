"""Benchmarks of the RK4/GL steady-state solver (pytest-benchmark).

Model IV-1 (nonlinear: cubic chamber springs, friction, turbulent track),
default sweep 4 amplitudes (0.1, 0.5, 1, 2 mm) x 50 frequencies (1..50 Hz),
``N_h = 256``, tolerance 1e-3 unless stated otherwise. Every variant computes
the same numbers (same ``N_h``, same tolerance; the benchmarks check it):

* ``baseline``: :func:`bushframe.solvers.reference.solve_reference`, one row at
  a time, direct ``O(n)`` GL sums, Newton on the full Jacobian;
* ``newton``: the batched solver with Newton on the full Jacobian at every
  stage (``RK4GLSettings(algebraic="newton")``, the solver before the
  block-triangular solve);
* ``fast``: the batched solver as shipped (block-triangular solve, FastHistory).

The baseline over all 200 points takes about half an hour, so by default it
runs on 1 amplitude (1 mm) x 5 frequencies and is scaled per row-step (one row
advanced by one step) to the full sweep; the full baseline run is marked slow.
Run::

    python -m pytest benchmarks/bench_rk4gl.py --benchmark-enable \\
        --benchmark-timer time.process_time --benchmark-json benchmarks/results/rk4gl.json
    python benchmarks/bench_rk4gl.py benchmarks/results/rk4gl.json   # ratio table

(``-m slow`` adds the full 200-point baseline.)

Checks, every test against a reference computed in the same test (fixtures of the session, so a variant
run alone is checked too): every result against harmonic balance at ``k_tol = 1e-5`` (6e-6 from a
converged solution) within ``GL_BOUND[N_h]`` (the GL discretisation error documented in
benchmarks/README.md, max over the 200 points against ``N_h = 1024``, times 1.5); the variants
(baseline, newton, fast) against each other at the same ``N_h`` within ``SAME_RTOL`` (they compute the
same numbers); model II against its transfer function within ``TF_BOUND_II``; the starts against the
steady state of the same discretisation within ``2 x tolerance``. In quick mode (benchmarks/README.md) the
sweep is 2 amplitudes x 4 frequencies, the subset 1 mm x 1, 50 Hz, the start comparison 2 rows at
``N_h = 128``, and the full baseline runs (unmarked) on 0.1 and 2 mm at 25 Hz. The ``--benchmark-timer
time.process_time`` option makes the table CPU time of the benchmark process,
less sensitive to other load on a shared machine; ``extra_info`` holds both
CPU (``seconds``, used for the ratios) and wall-clock (``wall_seconds``) time.
"""
from __future__ import annotations

import json
import sys
import time

import numpy as np
import pytest

from bushframe.solvers.reference import solve_reference
from bushframe.solvers.rk4gl import RK4GLSettings, solve_rk4gl

from conftest import full_or_quick, slow_unless_quick, sweep_grid

N_H = 256
SUBSET_AMPS = (1e-3,)
SUBSET_FREQS = full_or_quick((1.0, 12.0, 25.0, 37.0, 50.0), (1.0, 50.0))
#: largest |K / K_hb - 1| of IV-1 at N_h (tolerance 1e-3): README's max over the 200 points against
#: N_h = 1024 (3.6e-3, 2.2e-3, 1.5e-3; the GL error falls as 1/N_h) times 1.5
GL_BOUND = {128: 5.4e-3, 256: 3.3e-3, 512: 2.25e-3}
#: largest |K / K_tf - 1| of model II at N_h = 256, tolerance 1e-3: README's 1.02e-3 times 1.5
TF_BOUND_II = 1.53e-3
#: variants computing the same numbers (same N_h, same tolerance) agree to rounding
SAME_RTOL = 1e-9
#: the full baseline's rows in quick mode (None: the sweep): 2 rows besides the subset's
BASELINE_SWEEP_GRID = full_or_quick(None, ((1e-4, 2e-3), (25.0,)))
#: the start comparison: rows and N_h (the default settings at full size)
START_GRID = full_or_quick(None, ((2e-3,), (10.0, 50.0)))
START_N_H = full_or_quick(None, 128)


def _check(benchmark, K, ref, bound, what):
    """Record and assert ``max |K / ref - 1| < bound``."""
    err = float(np.max(np.abs(K / ref - 1)))
    benchmark.extra_info[f"max_rel_diff_K_vs_{what}"] = err
    assert np.all(np.isfinite(K)), f"non-finite K ({what})"
    assert err < bound, f"max |K / K_{what} - 1| = {err:.3e}, above {bound:.3e}"
    return err


class _SameDiscretisation:
    """Results of a variant over a grid, cached: the same-discretisation reference of another variant."""

    def __init__(self, batch):
        self.batch, self.cache = batch, {}

    @staticmethod
    def _key(fn, name, amplitudes, freqs, settings):
        return fn.__name__, name, tuple(amplitudes), tuple(freqs), repr(settings)

    def get(self, fn, name, amplitudes, freqs, settings):
        """The result of ``fn`` (solve_rk4gl or solve_reference), computed now (untimed) unless stored."""
        key = self._key(fn, name, amplitudes, freqs, settings)
        if key not in self.cache:
            asm, prep, f, a = self.batch(name, amplitudes, freqs)
            r = fn(asm, prep, f, a, settings)
            assert r.converged.all()
            self.cache[key] = r
        return self.cache[key]

    def store(self, r, fn, name, amplitudes, freqs, settings):
        """Keep a benchmark's own result ``r`` (the same computation as :meth:`get` would do)."""
        self.cache[self._key(fn, name, amplitudes, freqs, settings)] = r


@pytest.fixture(scope="session")
def rk4gl_same(batch):
    return _SameDiscretisation(batch)


def _run(benchmark, fn, asm, prep, f, a, settings):
    out = {}

    def once():
        t0, c0 = time.perf_counter(), time.process_time()
        out["r"] = fn(asm, prep, f, a, settings)
        out["t"], out["cpu"] = time.perf_counter() - t0, time.process_time() - c0
    benchmark.pedantic(once, rounds=1, iterations=1, warmup_rounds=0)
    r = out["r"]
    benchmark.extra_info.update(
        rows=int(prep.B), steps=int(r.stats["steps"]), row_steps=int(r.stats["row_steps"]),
        wall_seconds=out["t"], seconds=out["cpu"], ms_per_step=1e3 * out["cpu"] / max(r.stats["steps"], 1),
        us_per_row_step=1e6 * out["cpu"] / max(r.stats["row_steps"], 1),
        periods_max=int(r.diagnostics["periods"].max()), periods_mean=float(r.diagnostics["periods"].mean()),
        converged=int(r.converged.sum()), engine=r.stats["history_engine"])
    return r


# ---------------------------------------------------------------------------
# baseline against fast at equal accuracy, on a subset of the sweep
# ---------------------------------------------------------------------------

@pytest.mark.parametrize("variant", ["baseline", "newton", "fast"])
def test_iv1_subset(benchmark, batch, shared_results, rk4gl_same, hb_converged, variant):
    benchmark.group = f"IV-1 subset 1 x {len(SUBSET_FREQS)} points, N_h={N_H}"
    asm, prep, f, a = batch("IV-1", SUBSET_AMPS, SUBSET_FREQS)
    st = RK4GLSettings(points_per_period=N_H, algebraic="newton" if variant == "newton" else "block")
    fn = solve_reference if variant == "baseline" else solve_rk4gl
    r = _run(benchmark, fn, asm, prep, f, a, st)
    assert r.converged.all()
    shared_results[("subset", variant)] = r
    _check(benchmark, r.K, hb_converged("IV-1", SUBSET_AMPS, SUBSET_FREQS), GL_BOUND[N_H], "hb")
    plain = RK4GLSettings(points_per_period=N_H)
    if variant == "baseline":   # the paper's algorithm against the shipped solver
        rk4gl_same.store(r, solve_reference, "IV-1", SUBSET_AMPS, SUBSET_FREQS, plain)
        ref = rk4gl_same.get(solve_rk4gl, "IV-1", SUBSET_AMPS, SUBSET_FREQS, plain)
        _check(benchmark, r.K, ref.K, SAME_RTOL, "fast")
    else:
        ref = rk4gl_same.get(solve_reference, "IV-1", SUBSET_AMPS, SUBSET_FREQS, plain)
        _check(benchmark, r.K, ref.K, SAME_RTOL, "baseline")


# ---------------------------------------------------------------------------
# the default sweep
# ---------------------------------------------------------------------------

@pytest.mark.parametrize("variant", ["newton", "fast"])
def test_iv1_default_sweep(benchmark, batch, shared_results, rk4gl_same, hb_converged, variant):
    benchmark.group = f"IV-1 default sweep 4 x 50 points, N_h={N_H}"
    asm, prep, f, a = batch("IV-1")
    st = RK4GLSettings(points_per_period=N_H, algebraic="newton" if variant == "newton" else "block")
    r = _run(benchmark, solve_rk4gl, asm, prep, f, a, st)
    assert r.converged.all()
    shared_results[("sweep", variant)] = r
    _check(benchmark, r.K, hb_converged("IV-1"), GL_BOUND[N_H], "hb")
    rk4gl_same.store(r, solve_rk4gl, "IV-1", *sweep_grid(), st)
    other = "block" if variant == "newton" else "newton"
    ref = rk4gl_same.get(solve_rk4gl, "IV-1", *sweep_grid(), RK4GLSettings(points_per_period=N_H, algebraic=other))
    _check(benchmark, r.K, ref.K, SAME_RTOL, "fast" if other == "block" else "newton")


@slow_unless_quick
def test_iv1_default_sweep_baseline(benchmark, batch, rk4gl_same, hb_converged):
    benchmark.group = f"IV-1 default sweep 4 x 50 points, N_h={N_H}"
    grid = BASELINE_SWEEP_GRID or sweep_grid()
    asm, prep, f, a = batch("IV-1", *grid)
    r = _run(benchmark, solve_reference, asm, prep, f, a, RK4GLSettings(points_per_period=N_H))
    assert r.converged.all()
    _check(benchmark, r.K, hb_converged("IV-1", *grid), GL_BOUND[N_H], "hb")
    ref = rk4gl_same.get(solve_rk4gl, "IV-1", *grid, RK4GLSettings(points_per_period=N_H))
    _check(benchmark, r.K, ref.K, SAME_RTOL, "fast")


# ---------------------------------------------------------------------------
# the periodic start against the start from rest, default settings (N_h = 512)
# ---------------------------------------------------------------------------

def _start_settings(**kw):
    return RK4GLSettings(**kw) if START_N_H is None else RK4GLSettings(points_per_period=START_N_H, **kw)


@pytest.fixture(scope="session")
def iv1_rk4gl_reference(batch):
    """The RK4/GL steady state of the default IV-1 sweep at N_h = 512 to tolerance 1e-7 (the same
    discretisation; rows marched until two periods agree to 1e-7), from the periodic start."""
    asm, prep, f, a = batch("IV-1", *(START_GRID or (None, None)))
    r = solve_rk4gl(asm, prep, f, a, _start_settings(tolerance=1e-7, max_periods=1000))
    assert r.converged.all()
    return r


@pytest.mark.parametrize("start", ["rest", "periodic"])
def test_iv1_default_sweep_start(benchmark, batch, shared_results, iv1_rk4gl_reference, start):
    """The default sweep with the default settings (N_h = 512, tolerance 1e-3), from rest and periodic."""
    benchmark.group = "IV-1 default sweep 4 x 50 points, default settings (N_h = 512): start"
    asm, prep, f, a = batch("IV-1", *(START_GRID or (None, None)))
    st = _start_settings(start=start)
    r = _run(benchmark, solve_rk4gl, asm, prep, f, a, st)
    assert r.converged.all()
    ref = iv1_rk4gl_reference.K
    err = np.abs(r.K / ref - 1)
    dphi = np.abs(np.degrees(np.angle(r.K)) - np.degrees(np.angle(ref)))
    benchmark.extra_info.update(start=start, max_rel_error_vs_steady_state=float(err.max()),
                                median_rel_error_vs_steady_state=float(np.median(err)),
                                max_loss_angle_error_deg=float(dphi.max()),
                                reference_periods_max=int(iv1_rk4gl_reference.diagnostics["periods"].max()))
    shared_results[("start", start)] = r
    other = shared_results.get(("start", "rest"))
    if start == "periodic" and other is not None:
        benchmark.extra_info["max_rel_diff_vs_rest"] = float(np.max(np.abs(r.K / other.K - 1)))
    # the steady-state test leaves an error of the order of its tolerance (recorded over the 200 points:
    # 1.39e-3 from rest, 4.0e-4 periodic, results/solvers-limit.json)
    _check(benchmark, r.K, ref, 2 * st.tolerance, "steady_state")


# ---------------------------------------------------------------------------
# growth with N_h and with the number of frequencies (fast solver)
# ---------------------------------------------------------------------------

@pytest.mark.parametrize("n_h", full_or_quick([128, 256, 512], [128, 256]))
def test_iv1_growth_points_per_period(benchmark, batch, hb_converged, n_h):
    benchmark.group = "IV-1 4 x 50 points, fast, growth with N_h"
    asm, prep, f, a = batch("IV-1")
    r = _run(benchmark, solve_rk4gl, asm, prep, f, a, RK4GLSettings(points_per_period=n_h))
    assert r.converged.all()
    _check(benchmark, r.K, hb_converged("IV-1"), GL_BOUND[n_h], "hb")


@pytest.mark.parametrize("n_freq", full_or_quick([10, 25, 50], [2, 4]))
def test_iv1_growth_frequencies(benchmark, batch, hb_converged, n_freq):
    benchmark.group = f"IV-1 4 amplitudes x n frequencies, fast, N_h={N_H}"
    freqs = tuple(float(x) for x in np.round(np.linspace(1, 50, n_freq)))
    amps = sweep_grid()[0]
    asm, prep, f, a = batch("IV-1", amps, freqs)
    r = _run(benchmark, solve_rk4gl, asm, prep, f, a, RK4GLSettings(points_per_period=N_H))
    assert r.converged.all()
    _check(benchmark, r.K, hb_converged("IV-1", amps, freqs), GL_BOUND[N_H], "hb")


@pytest.mark.parametrize("variant", ["newton", "fast"])
def test_ii_default_sweep(benchmark, batch, variant):
    """Model II (linear network, no cubic spring): the solver's own overhead."""
    benchmark.group = f"II default sweep 4 x 50 points, N_h={N_H}"
    asm, prep, f, a = batch("II")
    st = RK4GLSettings(points_per_period=N_H, algebraic="newton" if variant == "newton" else "block")
    r = _run(benchmark, solve_rk4gl, asm, prep, f, a, st)
    assert r.converged.all()
    _check(benchmark, r.K, asm.stiffness(prep, 2j * np.pi * f), TF_BOUND_II, "tf")


# ---------------------------------------------------------------------------
# summary table from a --benchmark-json file
# ---------------------------------------------------------------------------

def summarize(path: str, out=sys.stdout) -> dict:
    """Print absolute times and the ratios of one benchmark run."""
    data = json.load(open(path))
    by = {b["name"]: b["extra_info"] for b in data["benchmarks"] if "steps" in b["extra_info"]}
    for name, e in by.items():
        print(f"{name:50s} {e['seconds']:9.2f} s cpu {e['wall_seconds']:9.2f} s wall  {e['steps']:6d} steps  {e['ms_per_step']:7.3f} ms/step  "
              f"{e['us_per_row_step']:8.2f} us/row-step  rows {e['rows']}", file=out)
    res = {}
    sb, sn, sf = (by.get(f"test_iv1_subset[{v}]") for v in ("baseline", "newton", "fast"))
    fn, ff = by.get("test_iv1_default_sweep[newton]"), by.get("test_iv1_default_sweep[fast]")
    if sb and sf:
        res["subset baseline / fast"] = sb["seconds"] / sf["seconds"]
    if sb and sn:
        res["subset baseline / newton"] = sb["seconds"] / sn["seconds"]
    if sb and ff:
        est = sb["us_per_row_step"] * 1e-6 * ff["row_steps"]
        res["sweep baseline (scaled per row-step) [s]"] = est
        res["sweep baseline (scaled) / fast"] = est / ff["seconds"]
    full = by.get("test_iv1_default_sweep_baseline")
    if full and ff:
        res["sweep baseline (measured) / fast"] = full["seconds"] / ff["seconds"]
    if fn and ff:
        res["sweep newton / fast"] = fn["seconds"] / ff["seconds"]
        res["per-step newton / fast"] = fn["ms_per_step"] / ff["ms_per_step"]
    sr, sp = by.get("test_iv1_default_sweep_start[rest]"), by.get("test_iv1_default_sweep_start[periodic]")
    if sr and sp:
        res["default sweep rest / periodic (cpu)"] = sr["seconds"] / sp["seconds"]
        res["default sweep rest / periodic (wall)"] = sr["wall_seconds"] / sp["wall_seconds"]
        for name, e in (("rest", sr), ("periodic", sp)):
            print(f"start {name:9s}: max |K/K_ss - 1| {e['max_rel_error_vs_steady_state']:.2e}, median "
                  f"{e['median_rel_error_vs_steady_state']:.2e}, loss angle {e['max_loss_angle_error_deg']:.3f} deg, "
                  f"periods max {e['periods_max']}, mean {e['periods_mean']:.1f}", file=out)
    iin, iif = by.get("test_ii_default_sweep[newton]"), by.get("test_ii_default_sweep[fast]")
    if iin and iif:
        res["II sweep newton / fast"] = iin["seconds"] / iif["seconds"]
    for k, v in res.items():
        print(f"{k:45s} {v:10.2f}", file=out)
    return res


if __name__ == "__main__":
    summarize(sys.argv[1] if len(sys.argv) > 1 else "benchmarks/results/rk4gl.json")

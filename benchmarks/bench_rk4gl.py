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

(``-m slow`` adds the full 200-point baseline.) The ``--benchmark-timer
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

from conftest import AMPLITUDES

N_H = 256
SUBSET_AMPS = (1e-3,)
SUBSET_FREQS = (1.0, 12.0, 25.0, 37.0, 50.0)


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
def test_iv1_subset(benchmark, batch, shared_results, variant):
    benchmark.group = f"IV-1 subset 1 x 5 points, N_h={N_H}"
    asm, prep, f, a = batch("IV-1", SUBSET_AMPS, SUBSET_FREQS)
    st = RK4GLSettings(points_per_period=N_H, algebraic="newton" if variant == "newton" else "block")
    fn = solve_reference if variant == "baseline" else solve_rk4gl
    r = _run(benchmark, fn, asm, prep, f, a, st)
    assert r.converged.all()
    shared_results[("subset", variant)] = r
    ref = shared_results.get(("subset", "baseline"))
    if ref is not None and variant != "baseline":
        err = float(np.max(np.abs(r.K / ref.K - 1)))
        benchmark.extra_info["max_rel_diff_K_vs_baseline"] = err
        assert err < 1e-9


# ---------------------------------------------------------------------------
# the default sweep
# ---------------------------------------------------------------------------

@pytest.mark.parametrize("variant", ["newton", "fast"])
def test_iv1_default_sweep(benchmark, batch, shared_results, variant):
    benchmark.group = f"IV-1 default sweep 4 x 50 points, N_h={N_H}"
    asm, prep, f, a = batch("IV-1")
    st = RK4GLSettings(points_per_period=N_H, algebraic="newton" if variant == "newton" else "block")
    r = _run(benchmark, solve_rk4gl, asm, prep, f, a, st)
    assert r.converged.all()
    shared_results[("sweep", variant)] = r
    other = shared_results.get(("sweep", "newton"))
    if other is not None and variant == "fast":
        err = float(np.max(np.abs(r.K / other.K - 1)))
        benchmark.extra_info["max_rel_diff_K_vs_newton"] = err
        assert err < 1e-9


@pytest.mark.slow
def test_iv1_default_sweep_baseline(benchmark, batch):
    benchmark.group = f"IV-1 default sweep 4 x 50 points, N_h={N_H}"
    asm, prep, f, a = batch("IV-1")
    r = _run(benchmark, solve_reference, asm, prep, f, a, RK4GLSettings(points_per_period=N_H))
    assert r.converged.all()


# ---------------------------------------------------------------------------
# the periodic start against the start from rest, default settings (N_h = 512)
# ---------------------------------------------------------------------------

@pytest.fixture(scope="session")
def iv1_rk4gl_reference(batch):
    """The RK4/GL steady state of the default IV-1 sweep at N_h = 512 to tolerance 1e-7 (the same
    discretisation; rows marched until two periods agree to 1e-7), from the periodic start."""
    asm, prep, f, a = batch("IV-1")
    r = solve_rk4gl(asm, prep, f, a, RK4GLSettings(tolerance=1e-7, max_periods=1000))
    assert r.converged.all()
    return r


@pytest.mark.parametrize("start", ["rest", "periodic"])
def test_iv1_default_sweep_start(benchmark, batch, shared_results, iv1_rk4gl_reference, start):
    """The default sweep with the default settings (N_h = 512, tolerance 1e-3), from rest and periodic."""
    benchmark.group = "IV-1 default sweep 4 x 50 points, default settings (N_h = 512): start"
    asm, prep, f, a = batch("IV-1")
    r = _run(benchmark, solve_rk4gl, asm, prep, f, a, RK4GLSettings(start=start))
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


# ---------------------------------------------------------------------------
# growth with N_h and with the number of frequencies (fast solver)
# ---------------------------------------------------------------------------

@pytest.mark.parametrize("n_h", [128, 256, 512])
def test_iv1_growth_points_per_period(benchmark, batch, n_h):
    benchmark.group = "IV-1 4 x 50 points, fast, growth with N_h"
    asm, prep, f, a = batch("IV-1")
    r = _run(benchmark, solve_rk4gl, asm, prep, f, a, RK4GLSettings(points_per_period=n_h))
    assert r.converged.all()


@pytest.mark.parametrize("n_freq", [10, 25, 50])
def test_iv1_growth_frequencies(benchmark, batch, n_freq):
    benchmark.group = f"IV-1 4 amplitudes x n frequencies, fast, N_h={N_H}"
    freqs = tuple(float(x) for x in np.round(np.linspace(1, 50, n_freq)))
    asm, prep, f, a = batch("IV-1", AMPLITUDES, freqs)
    r = _run(benchmark, solve_rk4gl, asm, prep, f, a, RK4GLSettings(points_per_period=N_H))
    assert r.converged.all()


@pytest.mark.parametrize("variant", ["newton", "fast"])
def test_ii_default_sweep(benchmark, batch, variant):
    """Model II (linear network, no cubic spring): the solver's own overhead."""
    benchmark.group = f"II default sweep 4 x 50 points, N_h={N_H}"
    asm, prep, f, a = batch("II")
    st = RK4GLSettings(points_per_period=N_H, algebraic="newton" if variant == "newton" else "block")
    r = _run(benchmark, solve_rk4gl, asm, prep, f, a, st)
    assert r.converged.all()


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

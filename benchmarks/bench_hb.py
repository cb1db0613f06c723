"""Benchmarks of the harmonic-balance solver (pytest-benchmark).

The target case is model IV-1 (cubic chamber springs, tanh friction with
``sigma = 1000 s/m``, turbulent track) over the default sweep, 4 amplitudes
(0.1, 0.5, 1, 2 mm) x 50 frequencies (1..50 Hz).

* ``test_iv1_against_the_yardstick``: the generic solver as the CLI calls it
  (``bushframe.sweep.run(..., method="hb")`` with the default settings, so
  with every diagnostic the CLI reports: minimum pressure, harmonic ratios
  and the friction element's ``diagnose``) against the plain-numpy HB written
  for IV-1 alone (``hb_numpy_iv1.py``: exact Jacobian, ``H = 11``,
  ``M = 128``, no adaptivity), both with one BLAS thread (the generic
  solver's default, ``HBSettings.blas_threads``) and the yardstick also with
  the library's default threads. ``extra_info`` holds the largest relative
  difference of ``K`` from a converged reference (the yardstick at
  ``H = 128``, ``M = 4096``, which agrees with the generic solver at
  ``k_tol = 1e-7``; both checked in the session fixture).
* ``test_iv1_growth_rows``: 10, 100, 1,000 and 10,000 rows (the default grid
  repeated with the friction level ``mu_c`` spread by +-20 %), default settings.
* ``test_iv1_growth_harmonics``: one Newton solve at fixed ``H`` (``M = 8 H``)
  from the linear response for the 200 rows: dense LU up to ``dense_max``
  unknowns, GMRES above.
* tolerances 1e-5 / 1e-4 (the fitter's) / 1e-3 (default), the linear model II,
  warm-started Jacobian rows and batches in parts, as before.

Checks, each against a reference computed in the same test (session fixtures): K of every
HB result against the yardstick resolved to convergence (``H = 128``, ``M = 4096``; quick mode
``H = 48``, ``M = 768``, 1.0e-6 from the former) within ``K_TOL_FACTOR`` times the requested ``k_tol``
(``k_tol`` bounds the change of K between the last two levels, an estimate of the error: measured
3.8e-4 at 1e-3, 1.17e-4 at 1e-4, 5.7e-6 at 1e-5); the yardstick at ``H = 11`` within 5e-4 (as the
generic solver at its default); the growth rows and the parts against the converged yardstick of the
same (perturbed) rows, sampled to at most ``REF_ROWS`` rows; one Newton solve at fixed ``(H, M)``
against the yardstick at the same ``(H, M)`` (the same discretised equations, within
``SAME_HM_RTOL``); the warm-started Jacobian rows against the cold, fully refined solution of
the same rows within ``k_tol``. Quick mode (benchmarks/README.md): 8 rows (0.1, 2 mm x 1, 10, 25,
50 Hz), 10 and 40 rows, ``H`` 5 and 10, 2 parameter sets in parts of 8 and 4 rows.

Run::

    python -m pytest benchmarks/bench_hb.py --benchmark-enable -q
    python -m pytest benchmarks/bench_hb.py --benchmark-enable -q --benchmark-timer time.process_time

The second form reports CPU time of the benchmark process (less sensitive
to other load on a shared machine); ``extra_info`` holds both CPU
(``seconds``) and wall-clock (``wall_seconds``) time of every round, the
harmonic counts and instants the rows needed, and the Newton iterations.
``python benchmarks/bench_hb.py RESULT.json`` prints the ratios of a run.
"""
from __future__ import annotations

import json
import sys
import time

import numpy as np
import pytest

from bushframe.solvers.hb import HBSettings, solve_hb
from bushframe.solvers.hb.linalg import _blas_threads

from conftest import MODEL_DEFS, full_or_quick, sweep_grid
from hb_numpy_iv1 import iv1_parameters, solve_iv1

__all__ = ["run_hb", "summarize", "yardstick_K"]

#: harmonics and instants of the converged yardstick (quick mode: 1.0e-6 from H = 128, M = 4096)
REF_H, REF_M = full_or_quick((128, 4096), (48, 768))
#: K's error against the converged reference, relative to k_tol, that the default-sweep checks allow: k_tol
#: bounds the change between the last two levels, which estimates the error (the largest measured, 1.17 k_tol,
#: is the row 0.1 mm, 17 Hz at k_tol = 1e-4: a change of 9.9e-5 from H = 5 to 10, an error of 1.17e-4)
K_TOL_FACTOR = 1.5

#: generic HB at k_tol = 1e-7 against that yardstick, on the rows it resolves
REF_AGREE = full_or_quick(1e-6, 3e-6)
#: rows of a large batch checked against the converged yardstick (evenly spread)
REF_ROWS = full_or_quick(20, 6)
#: the generic solver and the yardstick at the same (H, M) solve the same equations: Newton tolerance level
SAME_HM_RTOL = 1e-8


def yardstick_K(values: dict, freq, amp, rows=None, H=None, M=None):
    """K [N/m] of the plain-numpy yardstick (converged unless ``H``, ``M`` given) for the model's parameter
    ``values`` (from ``parameters.evaluate``, scalars or per-row arrays) at ``freq``, ``amp``, on ``rows``."""
    freq, amp = np.asarray(freq, dtype=float), np.asarray(amp, dtype=float)
    rows = np.arange(freq.size) if rows is None else np.asarray(rows)
    par = {k: (np.asarray(v, dtype=float) * np.ones(freq.size))[rows] for k, v in values.items()}
    r = solve_iv1(par, freq[rows], amp[rows], H=REF_H if H is None else H, M=REF_M if M is None else M)
    assert r.converged.all()
    return r.K


def _spread(n: int) -> np.ndarray:
    """At most REF_ROWS row indices spread over ``n`` rows."""
    return np.unique(np.linspace(0, n - 1, min(n, REF_ROWS)).round().astype(int))


def _check(benchmark, K, ref, bound, what):
    """Record and assert ``max |K / ref - 1| < bound``."""
    assert np.all(np.isfinite(K)), f"non-finite K ({what})"
    err = float(np.max(np.abs(K / ref - 1)))
    benchmark.extra_info[f"max_rel_error_vs_{what}"] = err
    assert err < bound, f"max |K / K_{what} - 1| = {err:.3e}, above {bound:.3e}"
    return err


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


def _timed(benchmark, fn, rounds):
    """Benchmark ``fn()`` over ``rounds`` rounds (one warm-up); the last result, the best CPU and wall times."""
    out = {"cpu": [], "wall": []}

    def once():
        t0, c0 = time.perf_counter(), time.process_time()
        out["r"] = fn()
        out["wall"].append(time.perf_counter() - t0)
        out["cpu"].append(time.process_time() - c0)

    benchmark.pedantic(once, rounds=rounds, iterations=1, warmup_rounds=1)
    return out["r"], min(out["cpu"]), min(out["wall"])


@pytest.fixture(scope="session")
def iv1_reference():
    """Converged K of the default IV-1 sweep: the yardstick at H = 128, M = 4096, checked against the
    generic solver at k_tol = 1e-7 (the rows it resolves within max_harmonics)."""
    from bushframe.model import load_model  # noqa: PLC0415
    from bushframe.sweep import run  # noqa: PLC0415

    amps, freqs = sweep_grid()
    amp = np.repeat(amps, len(freqs))
    freq = np.tile(freqs, len(amps))
    par = iv1_parameters(MODEL_DEFS / "IV-1.yaml", amp)
    ref = solve_iv1(par, freq, amp, H=REF_H, M=REF_M)
    assert ref.converged.all()
    tight = run(load_model(MODEL_DEFS / "IV-1.yaml"), amps, freqs, "hb", HBSettings(k_tol=1e-7))
    ok = tight.converged
    agree = float(np.max(np.abs(tight.K[ok] / ref.K[ok] - 1)))
    assert ok.sum() >= 0.4 * len(ok) and agree < REF_AGREE
    return {"K": ref.K, "generic_tight_vs_yardstick": agree, "generic_tight_rows": int(ok.sum())}


@pytest.mark.parametrize("variant", ["generic-cli", "yardstick-1thread", "yardstick-default-threads"])
def test_iv1_against_the_yardstick(benchmark, shared_results, iv1_reference, variant):
    """The default IV-1 sweep: generic HB with all diagnostics vs the plain-numpy yardstick (same run)."""
    from bushframe.model import load_model  # noqa: PLC0415
    from bushframe.sweep import default_settings, run  # noqa: PLC0415

    benchmark.group = "HB, IV-1 default sweep 4 x 50: generic vs plain-numpy yardstick"
    amps, freqs = sweep_grid()
    amp = np.repeat(amps, len(freqs))
    freq = np.tile(freqs, len(amps))
    if variant == "generic-cli":
        model = load_model(MODEL_DEFS / "IV-1.yaml")
        st = default_settings(model, "hb")
        r, cpu, wall = _timed(benchmark, lambda: run(model, amps, freqs, "hb", st), rounds=7)
        K = r.K
        diag = r.diagnostics
        sigma_v = diag["friction_max_sigma_v"]          # per friction element: largest |sigma v| of each row
        assert sigma_v and all(v.shape == (len(amp),) and np.all(np.isfinite(v)) for v in sigma_v.values())
        assert np.all(np.isfinite(diag["min_pressure_pa"])) and np.all(np.isfinite(diag["harmonic_ratio_2_5"]))
        benchmark.extra_info.update(harmonics=_hist(diag["harmonics"]), samples=_hist(diag["samples"]),
                                    newton_iterations_total=int(np.sum(diag["iterations"])))
    else:
        par = iv1_parameters(MODEL_DEFS / "IV-1.yaml", amp)
        if variant == "yardstick-1thread":
            def fn():
                with _blas_threads(1):
                    return solve_iv1(par, freq, amp)
        else:
            def fn():
                return solve_iv1(par, freq, amp)
        r, cpu, wall = _timed(benchmark, fn, rounds=7)
        K = r.K
        benchmark.extra_info.update(newton_iterations_max=int(r.iterations.max()))
    assert np.all(np.isfinite(K))
    err = np.abs(K / iv1_reference["K"] - 1)
    benchmark.extra_info.update(seconds=cpu, wall_seconds=wall, rows=int(len(K)),
                                max_rel_error_vs_converged=float(err.max()),
                                median_rel_error_vs_converged=float(np.median(err)),
                                generic_tight_vs_yardstick=iv1_reference["generic_tight_vs_yardstick"])
    shared_results[("yardstick", variant)] = (cpu, wall)
    # the generic solver at its default k_tol = 1e-3 (documented 5.4e-4) and the yardstick at H = 11, M = 128
    assert err.max() < 5e-4, f"{variant}: max |K / K_converged - 1| = {err.max():.3e}"


def _hist(v):
    u, c = np.unique(v, return_counts=True)
    return {int(k): int(n) for k, n in zip(u, c)}


@pytest.mark.parametrize("rows", full_or_quick([10, 100, 1000, 10000], [10, 40]))
def test_iv1_growth_rows(benchmark, rows):
    """Default settings; the 200-point grid repeated (mu_c spread by +-20 %) or cut to ``rows``."""
    from bushframe.model import load_model  # noqa: PLC0415

    benchmark.group = "HB, IV-1, growth with the number of rows"
    m = load_model(MODEL_DEFS / "IV-1.yaml")
    asm = m.assembly()
    rng = np.random.default_rng(0)
    amps, freqs = sweep_grid()
    amp = np.resize(np.repeat(amps, len(freqs)), rows)
    freq = np.resize(np.tile(freqs, len(amps)), rows)
    vals = m.parameters.evaluate(amp)
    vals["mu_c"] = vals["mu_c"] * (1 + 0.2 * rng.uniform(-1, 1, rows))
    prep = asm.prepare(vals, rows)
    r, cpu, wall = _timed(benchmark, lambda: solve_hb(asm, prep, freq, amp, HBSettings()),
                          rounds=3 if rows <= 1000 else 1)
    assert r.converged.all()
    benchmark.extra_info.update(rows=rows, seconds=cpu, wall_seconds=wall, ms_per_row=1e3 * cpu / rows,
                                harmonics=_hist(r.diagnostics["harmonics"]))
    check = _spread(rows)
    _check(benchmark, r.K[check], yardstick_K(vals, freq, amp, check), HBSettings().k_tol, "converged")


@pytest.mark.parametrize("H", full_or_quick([5, 10, 20, 40, 80], [5, 10]))
def test_iv1_growth_harmonics(benchmark, batch, H):
    """One Newton solve at fixed (H, M = 8 H) from the linear response, the 200 rows of the default sweep."""
    from bushframe.solvers.hb.machinery import _HB  # noqa: PLC0415
    from bushframe.solvers.hb.structure import _Rows  # noqa: PLC0415

    benchmark.group = "HB, IV-1 200 rows, growth with H (one Newton solve, M = 8 H)"
    asm, prep, f, a = batch("IV-1")
    st = HBSettings()
    M = 8 * H

    def solve():
        hb = _HB(asm, st)
        hb.use_block_plan(prep)
        rows = _Rows(hb.structure, prep, 2 * np.pi * f, a, asm.rest_state(prep), asm.rest_unknowns(prep))
        Z, Y = hb.linear_start(rows, H, M)
        with _blas_threads(st.blas_threads), np.errstate(all="ignore"):
            return hb.newton(rows, Z, Y, H, st.max_iterations)

    out, cpu, wall = _timed(benchmark, solve, rounds=3 if H <= 20 else 1)
    ok, its = out[2], out[3]
    n = asm.layout.n_states * (2 * H + 1)
    benchmark.extra_info.update(H=H, M=M, unknowns=n, dense=n <= st.dense_max, seconds=cpu, wall_seconds=wall,
                                converged=int(ok.sum()), iterations_max=int(its.max()))
    assert ok.all()
    FT = out[6]                                       # transmitted force at the M instants [N]
    K = np.fft.rfft(FT, axis=1)[:, 1] / (-0.25j * a * M)   # first harmonic over that of x = (a/2) sin(w t)
    vals = iv1_parameters(MODEL_DEFS / "IV-1.yaml", a)
    check = _spread(len(f))
    _check(benchmark, K[check], yardstick_K(vals, f, a, check, H=H, M=M), SAME_HM_RTOL, "yardstick_same_H_M")


@pytest.mark.parametrize("k_tol", [1e-5, 1e-4, 1e-3], ids=["1e-5", "1e-4", "default-1e-3"])
def test_iv1_default_sweep(benchmark, batch, iv1_reference, k_tol):
    benchmark.group = "HB, IV-1, 4 x 50 points"
    asm, prep, f, a = batch("IV-1")
    r = run_hb(benchmark, asm, prep, f, a, HBSettings(k_tol=k_tol), rounds=3)
    assert r.converged.all()
    assert np.all(r.diagnostics["k_change"] < k_tol)
    _check(benchmark, r.K, iv1_reference["K"], K_TOL_FACTOR * k_tol, "converged")


def test_linear_ii_default_sweep(benchmark, batch):
    benchmark.group = "HB, II (linear), 4 x 50 points"
    asm, prep, f, a = batch("II")
    r = run_hb(benchmark, asm, prep, f, a, HBSettings())
    assert r.converged.all()
    K_tf = asm.stiffness(prep, 2j * np.pi * f)
    err = float(np.max(np.abs(r.K - K_tf) / np.abs(K_tf)))
    benchmark.extra_info["max_rel_error_vs_tf"] = err
    assert err < 1e-9


#: the parameters perturbed in test_iv1_warm_start (each 0.2 % up, as in a forward-difference Jacobian)
WARM_KEYS = ("k_r", "eta_c", "mu_c", "xi_R")


def jacobian_batch(name="IV-1", keys=WARM_KEYS, rel=2e-3, amplitudes=(1e-4, 2e-3), freqs=None, values=False):
    """(asm, base prep, perturbed prep, f, a, tiled f, tiled a) of one forward-difference Jacobian's rows
    (default frequencies: those of :func:`sweep_grid`), and the perturbed parameter values if ``values``."""
    freqs = sweep_grid()[1] if freqs is None else freqs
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
    out = (asm, asm.prepare(base, len(amp)), asm.prepare(stacked, n * len(amp)), f, amp,
           np.tile(f, n), np.tile(amp, n))
    return out + (stacked,) if values else out


@pytest.mark.parametrize("mode", ["cold", "warm"])
def test_iv1_warm_start(benchmark, mode):
    benchmark.group = "HB, IV-1 Jacobian rows, 4 sets x 100 points"
    asm, pb, pp, f, a, ft, at, stacked = jacobian_batch(values=True)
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
    check = _spread(len(ft))
    _check(benchmark, r.K[check], yardstick_K(stacked, ft, at, check), st.k_tol, "converged")
    benchmark.extra_info.update(mode=mode, rows=int(pp.B),
                                newton_iterations_total=int(r.diagnostics["iterations"].sum()))


PARTS = full_or_quick([None, 400, 200, 50], [None, 8, 4])


@pytest.mark.parametrize("batch_rows", PARTS, ids=["all-at-once"] + [str(n) for n in PARTS[1:]])
def test_iv1_parts(benchmark, batch, batch_rows):
    """2600 rows (13 parameter sets x 200 points, three parameters perturbed by 1 % per row), k_tol 1e-4,
    solved in parts of ``batch_rows`` rows (``HBSettings.batch_rows``)."""
    benchmark.group = "HB, IV-1, 2600 rows in parts"
    asm, prep, f, a = batch("IV-1")
    reps = full_or_quick(13, 2)
    f, a = np.tile(f, reps), np.tile(a, reps)
    from bushframe.model import load_model  # noqa: PLC0415

    from conftest import MODEL_DEFS  # noqa: PLC0415
    m = load_model(MODEL_DEFS / "IV-1.yaml")
    vals = m.parameters.evaluate(a)
    rng = np.random.default_rng(0)
    for k in ("eta_c", "mu_c", "k_r"):
        vals[k] = vals[k] * (1 + 0.01 * rng.standard_normal(a.size))
    prep = m.assembly().prepare(vals, a.size)
    st = HBSettings(k_tol=1e-4, batch_rows=batch_rows)
    r = run_hb(benchmark, m.assembly(), prep, f, a, st, rounds=1)
    assert r.converged.all()
    check = _spread(a.size)
    _check(benchmark, r.K[check], yardstick_K(vals, f, a, check), st.k_tol, "converged")


# ---------------------------------------------------------------------------
# summary of a --benchmark-json file
# ---------------------------------------------------------------------------

def summarize(path: str, out=sys.stdout) -> dict:
    """Print the yardstick comparison, the growth tables and the ratios of one benchmark run."""
    data = json.load(open(path))
    by = {b["name"]: b["extra_info"] for b in data["benchmarks"]}
    res = {}
    g = by.get("test_iv1_against_the_yardstick[generic-cli]")
    for v in ("generic-cli", "yardstick-1thread", "yardstick-default-threads"):
        e = by.get(f"test_iv1_against_the_yardstick[{v}]")
        if e:
            print(f"{v:28s} cpu {e['seconds']:.3f} s  wall {e['wall_seconds']:.3f} s  max err "
                  f"{e['max_rel_error_vs_converged']:.2e}  median {e['median_rel_error_vs_converged']:.2e}", file=out)
            if g and v != "generic-cli":
                res[f"generic / {v} (cpu)"] = g["seconds"] / e["seconds"]
                res[f"generic / {v} (wall)"] = g["wall_seconds"] / e["wall_seconds"]
    for rows in (10, 100, 1000, 10000):
        e = by.get(f"test_iv1_growth_rows[{rows}]")
        if e:
            print(f"rows {rows:6d}: cpu {e['seconds']:8.3f} s  wall {e['wall_seconds']:8.3f} s  "
                  f"{e['ms_per_row']:.3f} ms/row", file=out)
    for H in (5, 10, 20, 40, 80):
        e = by.get(f"test_iv1_growth_harmonics[{H}]")
        if e:
            print(f"H {H:3d} (M {e['M']:4d}, {e['unknowns']:4d} unknowns, {'dense' if e['dense'] else 'GMRES'}): "
                  f"cpu {e['seconds']:8.3f} s  wall {e['wall_seconds']:8.3f} s  iterations {e['iterations_max']}",
                  file=out)
    for k, v in res.items():
        print(f"{k:45s} {v:8.2f}", file=out)
    return res


if __name__ == "__main__":
    summarize(sys.argv[1] if len(sys.argv) > 1 else "benchmarks/results/hb.json")

"""Shared set-up of the benchmarks: quick mode, collection of ``bench_*.py``, model batches of the default sweep.

Quick mode (see README.md): ``BUSHFRAME_BENCH_QUICK=1`` forces it, ``=0`` forces the full sizes; unset, it is
on exactly when pytest-benchmark is disabled (``--benchmark-disable``, the project's default ``addopts``) and
off with ``--benchmark-enable``. The benchmark modules read :func:`quick` when they are imported (after
``pytest_configure``), so parametrisations shrink with it.
"""
from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
MODEL_DEFS = ROOT / "model_defs"
sys.path.insert(0, str(Path(__file__).resolve().parent))

#: default sweep of the benchmarks: peak-to-peak amplitudes [m] x frequencies [Hz]
AMPLITUDES = (1e-4, 5e-4, 1e-3, 2e-3)
FREQUENCIES = tuple(float(f) for f in range(1, 51))
#: the sweep of quick mode: smallest and largest amplitude [m] x 4 frequencies [Hz] (8 rows)
QUICK_AMPLITUDES = (1e-4, 2e-3)
QUICK_FREQUENCIES = (1.0, 10.0, 25.0, 50.0)

#: environment variable selecting quick mode ("1") or the full sizes ("0"); unset: quick when benchmarks are off
QUICK_ENV = "BUSHFRAME_BENCH_QUICK"
_ON, _OFF = {"1", "true", "yes", "on"}, {"0", "false", "no", "off"}


def pytest_configure(config):
    """Resolve quick mode once per session and store it in ``BUSHFRAME_BENCH_QUICK`` ("1" or "0")."""
    given = os.environ.get(QUICK_ENV, "").strip().lower()
    if given in _ON | _OFF:
        os.environ[QUICK_ENV] = "1" if given in _ON else "0"
        return
    if given:
        raise pytest.UsageError(f"{QUICK_ENV}={os.environ[QUICK_ENV]!r}: use 1 (quick mode) or 0 (full sizes), "
                                "or leave it unset (quick exactly when --benchmark-disable is in effect)")
    disabled = bool(config.getoption("benchmark_disable", False)) and not config.getoption("benchmark_enable", False)
    os.environ[QUICK_ENV] = "1" if disabled else "0"


def pytest_report_header(config):
    return (f"bushframe benchmarks: {'QUICK mode (small sizes, checks only)' if quick() else 'full sizes'} "
            f"({QUICK_ENV}={os.environ.get(QUICK_ENV)})")


def pytest_collect_file(file_path, parent):
    """Collect ``bench_*.py`` when a folder is given (``pytest benchmarks``); named files pytest collects itself."""
    if file_path.suffix == ".py" and file_path.name.startswith("bench_") and not parent.session.isinitpath(file_path):
        return pytest.Module.from_parent(parent, path=file_path)
    return None


def quick() -> bool:
    """True in quick mode (small sizes; the benchmarks' correctness checks run, their timings mean little)."""
    value = os.environ.get(QUICK_ENV, "").strip().lower()
    return value in _ON


def full_or_quick(full, small):
    """``full`` in full mode, ``small`` in quick mode (for sizes, grids and parametrisations)."""
    return small if quick() else full


def slow_in_full_mode():
    """Marks of a case that is slow at full size and runs (shrunk) in quick mode: ``slow`` only in full mode."""
    return () if quick() else (pytest.mark.slow,)


def slow_unless_quick(fn):
    """Decorator: ``@pytest.mark.slow`` in full mode only (the case runs, shrunk, in quick mode)."""
    for mark in slow_in_full_mode():
        fn = mark(fn)
    return fn


def sweep_grid():
    """(amplitudes [m], frequencies [Hz]) of the benchmarks' default sweep in the current mode."""
    return full_or_quick((AMPLITUDES, FREQUENCIES), (QUICK_AMPLITUDES, QUICK_FREQUENCIES))


def make_batch(name: str, amplitudes, freqs):
    """(assembly, prepared batch, frequency (B,), amplitude (B,)) of a model over a grid."""
    from bushframe.model import load_model
    from bushframe.sweep import batch_grid

    m = load_model(MODEL_DEFS / f"{name}.yaml")
    asm = m.assembly()
    amp, f = batch_grid(amplitudes, freqs)
    return asm, asm.prepare(m.parameters.evaluate(amp), len(amp)), f, amp


@pytest.fixture(scope="session")
def batch():
    """``batch(name, amplitudes, freqs)``, cached per grid (default: :func:`sweep_grid`)."""
    cache = {}

    def get(name, amplitudes=None, freqs=None):
        amps0, freqs0 = sweep_grid()
        amplitudes = amps0 if amplitudes is None else amplitudes
        freqs = freqs0 if freqs is None else freqs
        key = (name, tuple(amplitudes), tuple(freqs))
        if key not in cache:
            cache[key] = make_batch(name, amplitudes, freqs)
        return cache[key]
    return get


@pytest.fixture(scope="session")
def shared_results():
    """Timings shared between benchmarks of one session (for ratios measured in the same run)."""
    return {}


@pytest.fixture(scope="session")
def hb_converged(batch):
    """``hb_converged(name, amplitudes=None, freqs=None)``: K [N/m] of harmonic balance at ``k_tol = 1e-5``
    (6e-6 from a converged solution, benchmarks/README.md), the independent solver the RK4/GL benchmarks
    are checked against; cached per grid."""
    from bushframe.solvers.hb import HBSettings, solve_hb

    cache = {}

    def get(name, amplitudes=None, freqs=None):
        asm, prep, f, a = batch(name, amplitudes, freqs)
        key = (name, id(prep))
        if key not in cache:
            r = solve_hb(asm, prep, f, a, HBSettings(k_tol=1e-5))
            assert r.converged.all()
            cache[key] = r.K
        return cache[key]
    return get

"""Benchmarks of design studies (pytest-benchmark): variants per second of IV-1 with HB on each backend.

The study is the shipped ``examples/sweeps/tolerance-IV-1.yaml`` (96 Saltelli
variants of IV-1 x 4 amplitudes x 26 frequencies, HB with ``k_tol = 1e-3``,
16 variants = 1664 rows per task, 6 tasks). Backends: the local process
backend with 1 and 2 worker processes, and a local Dask cluster of 2 worker
processes (started before the clock runs; its start-up is reported
separately). Every round runs the whole study, outputs included. Run::

    python -m pytest benchmarks/bench_design.py --benchmark-enable -q -s

``extra_info`` of each benchmark holds ``variants_per_s`` (wall clock),
``worker_s_per_variant`` (the sum of the tasks' wall times in the workers
divided by the variants), ``cpu_s_per_variant`` (the same with the CPU time
of the solving thread: the cost of a variant on one free core, less
sensitive to other load on a shared machine) and, for Dask,
``cluster_start_s`` (start-up and the workers' first imports). The last test prints the table, the scaling (ratios of
the same run) and the extrapolation to a 10,000-variant study on 64 cores.

Checks: every variant ``ok``, and K (variants x amplitudes x frequencies) and every figure of merit of
each backend equal to those of the serial backend (``SerialBackend``, in-process) on the same study,
computed in the same session (the same tasks, so the same numbers: ``SAME_RTOL``). Quick mode
(benchmarks/README.md): the study reduced to 2 Saltelli base samples (12 variants), 0.1 and 2 mm x
10, 20, 30, 40 Hz, 4 variants per task (3 tasks).
"""
from __future__ import annotations

import shutil
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest

from conftest import ROOT, quick

STUDY = ROOT / "examples" / "sweeps" / "tolerance-IV-1.yaml"
CASES = ("processes-1", "processes-2", "dask-local-2")
#: the backends run the same tasks as the serial backend: the same numbers to rounding
SAME_RTOL = 1e-12


def study_file(tmp_dir: Path) -> Path:
    """The benchmark's study file: the shipped one, or in quick mode a copy reduced to 12 variants x 8 points."""
    if not quick():
        return STUDY
    import yaml  # noqa: PLC0415

    spec = yaml.safe_load(STUDY.read_text())
    spec["model"] = str((STUDY.parent / spec["model"]).resolve())
    spec["merit"]["data"] = str((STUDY.parent / spec["merit"]["data"]).resolve())
    spec["sampling"]["samples"] = 2
    spec["amplitudes"] = ["0.1 mm", "2 mm"]
    spec["frequencies"] = {"start": "10 Hz", "stop": "40 Hz", "step": "10 Hz"}
    spec["execution"] = {"variants_per_task": 4}
    path = tmp_dir / "tolerance-IV-1-quick.yaml"
    path.write_text(yaml.safe_dump(spec, sort_keys=False))
    return path


@pytest.fixture(scope="session")
def study_path(tmp_path_factory):
    return study_file(tmp_path_factory.mktemp("study"))


@pytest.fixture(scope="session")
def serial_reference(study_path, tmp_path_factory):
    """The study run by the serial backend (in this process, untimed): the numbers every backend must give."""
    from bushframe.design import SerialBackend, load_study, run_study

    study, model = load_study(study_path)
    res = run_study(study, model, tmp_path_factory.mktemp("serial"), backend=SerialBackend())
    assert (res.status == "ok").all()
    return res


def _check_against_serial(res, ref) -> float:
    """Largest relative difference of K and the figures of merit from the serial backend's; asserts."""
    assert res.K.shape == ref.K.shape and res.n_variants == ref.n_variants
    np.testing.assert_array_equal(res.values, ref.values)
    assert np.all(np.isfinite(res.K)) and res.converged.all()
    worst = float(np.max(np.abs(res.K - ref.K) / np.abs(ref.K)))
    assert worst < SAME_RTOL, f"K differs from the serial backend's by {worst:.2e} (relative)"
    assert set(res.merits) == set(ref.merits)
    for name, value in res.merits.items():
        np.testing.assert_allclose(value, ref.merits[name], rtol=SAME_RTOL, atol=0, err_msg=name)
    return worst


def _backend(case: str):
    from bushframe.design import DaskBackend, ProcessBackend

    if case.startswith("processes"):
        return ProcessBackend(int(case[-1])), 0.0
    b = DaskBackend("local", jobs=2)
    t0 = time.perf_counter()
    b.start().run(_warm_up)   # spawned workers import bushframe once (forked process workers inherit it)
    return b, time.perf_counter() - t0


def _warm_up():
    import bushframe.design.tasks  # noqa: F401
    import bushframe.solvers.hb  # noqa: F401
    from bushframe.registry import registry, solvers

    registry.load_all()
    solvers.load_all()


@pytest.mark.parametrize("case", CASES)
def test_study_throughput(benchmark, shared_results, study_path, serial_reference, case):
    from bushframe.design import load_study, run_study

    study, model = load_study(study_path)
    info: dict = {"task_s": []}

    def setup():
        backend, start_s = _backend(case)
        info["start_s"] = start_s
        info["out"] = tempfile.mkdtemp(prefix="bench-design-")
        info["task_s"], info["task_cpu"] = [], []
        return (backend,), {}

    def once(backend):
        t0 = time.perf_counter()
        res = run_study(study, model, info["out"], backend=backend,
                        on_task=lambda r, b: (info["task_s"].append(r["elapsed_s"]),
                                              info["task_cpu"].append(r["cpu_s"])))
        info["wall"] = time.perf_counter() - t0
        info["res"] = res

    benchmark.pedantic(once, setup=setup, rounds=1, iterations=1)
    shutil.rmtree(info["out"], ignore_errors=True)
    res = info["res"]
    n = res.n_variants
    assert (res.status == "ok").all()
    benchmark.extra_info["max_rel_diff_K_vs_serial"] = _check_against_serial(res, serial_reference)
    row = {"variants": n, "wall_s": round(info["wall"], 2), "variants_per_s": round(n / info["wall"], 3),
           "worker_s_per_variant": round(sum(info["task_s"]) / n, 4),
           "cpu_s_per_variant": round(sum(info["task_cpu"]) / n, 4), "tasks": len(info["task_s"]),
           "cluster_start_s": round(info["start_s"], 2)}
    benchmark.extra_info.update(row)
    shared_results[case] = row


def test_scaling_summary(shared_results):
    """The table, the scaling within this run, and the 64-core extrapolation (printed with -s)."""
    if not all(c in shared_results for c in CASES):
        pytest.skip("run the three throughput benchmarks in the same session first")
    r = {c: shared_results[c] for c in CASES}
    print("\ncase            variants  wall [s]  variants/s  worker-s/variant  cpu-s/variant  tasks  start [s]")
    for c, x in r.items():
        print(f"{c:15s} {x['variants']:8d} {x['wall_s']:9.2f} {x['variants_per_s']:11.3f} "
              f"{x['worker_s_per_variant']:17.4f} {x['cpu_s_per_variant']:14.4f} {x['tasks']:6d} "
              f"{x['cluster_start_s']:10.2f}")
    one = r["processes-1"]["variants_per_s"]
    for c in CASES[1:]:
        print(f"speed-up {c} / processes-1: {r[c]['variants_per_s'] / one:.2f} "
              f"(parallel efficiency {r[c]['variants_per_s'] / one / 2:.0%})")
    for basis in ("cpu_s_per_variant", "worker_s_per_variant"):
        cost = r["dask-local-2"][basis]
        minutes = 10_000 * cost / 64 / 60
        print(f"10,000 variants on 64 Dask workers from {basis} of dask-local-2: 10,000 x {cost:.3f} s / 64 = "
              f"{minutes:.1f} min (+ {r['dask-local-2']['cluster_start_s']:.0f} s cluster start; 625 tasks of 16 "
              f"variants, about 10 per worker)")

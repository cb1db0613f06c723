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
"""
from __future__ import annotations

import shutil
import tempfile
import time

import pytest

from conftest import ROOT

STUDY = ROOT / "examples" / "sweeps" / "tolerance-IV-1.yaml"
CASES = ("processes-1", "processes-2", "dask-local-2")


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
def test_study_throughput(benchmark, shared_results, case):
    from bushframe.design import load_study, run_study

    study, model = load_study(STUDY)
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

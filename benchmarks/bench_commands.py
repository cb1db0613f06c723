"""Whole commands, timed as a user runs them (pytest-benchmark, one subprocess per round).

Each benchmark starts ``bushframe`` (the executable next to this Python) in
a fresh process and waits for it, so the figures include the interpreter's
start-up and every import. ``extra_info`` holds the best and the median
wall time and, from the child's resource usage, its CPU time (user + system),
which is less sensitive to other load on a shared machine.

* ``--help``;
* ``run model_defs/IV-1.yaml --method hb`` (harmonic balance, the plot
  included), and the same with ``--no-plot`` (the plot's share is the
  difference);
* the README's main job, ``run model_defs/IV-1.yaml --data
  examples/data/measured_dynamic_stiffness.csv`` (RK4/GL, ``N_h = 512``,
  from the periodic start), and the same started from rest (``--solver-setting
  start=rest``, the previous behaviour) for the ratio;
* the plot's worker process alone, its request waiting when it starts (the
  floor of a ``run`` that draws);
* writing the outputs of a finished sweep in-process (stiffness.csv, run.json;
  with and without the plot).

Checks: every command exits 0; ``--help`` prints the usage of ``run``; every run's stiffness.csv has one
row per point of the grid (amplitude-major), all converged, no NaN, and K equal, to the CSV's 8
digits (``CSV_RTOL``), to ``bushframe.sweep.run`` of the same model, grid and solver settings computed
in the same test; run.json says complete with every point; the in-process writer's stiffness.csv is
read back against the result it wrote. Quick mode (benchmarks/README.md): the commands run on
``--amplitudes 0.1,2 --freqs 20,50`` (4 points), the in-process writer on the 8-row quick sweep.

Run::

    python -m pytest benchmarks/bench_commands.py --benchmark-enable -q
    python benchmarks/bench_commands.py RESULT.json      # the table

``python -X importtime -m bushframe ...`` shows where the imports of a command go.
"""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from conftest import AMPLITUDES, FREQUENCIES, ROOT, full_or_quick, sweep_grid

__all__ = ["run_command", "check_stiffness_csv", "summarize"]

BUSHFRAME = str(Path(sys.executable).with_name("bushframe"))
DATA = str(ROOT / "examples" / "data" / "measured_dynamic_stiffness.csv")
IV1 = str(ROOT / "model_defs" / "IV-1.yaml")
#: the grid of the run commands: (amplitudes [mm], frequencies [Hz], extra arguments)
GRID_MM, GRID_HZ, GRID_ARGS = full_or_quick(
    (tuple(a * 1e3 for a in AMPLITUDES), FREQUENCIES, []),
    ((0.1, 2.0), (20.0, 50.0), ["--amplitudes", "0.1,2", "--freqs", "20,50"]))
#: stiffness.csv writes K with 8 significant digits
CSV_RTOL = 1e-6


def run_command(args: list[str], out: list | None = None) -> tuple[float, float]:
    """Run ``bushframe args`` in a fresh process; its wall time [s] and CPU time (user + system) [s].
    Asserts exit code 0; ``out`` (a list, optional) receives the standard output."""
    t0 = time.perf_counter()
    before = os.times()
    proc = subprocess.run([BUSHFRAME, *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    wall = time.perf_counter() - t0
    after = os.times()
    assert proc.returncode == 0, proc.stderr
    if out is not None:
        out.append(proc.stdout)
    cpu = (after.children_user - before.children_user) + (after.children_system - before.children_system)
    return wall, cpu


def _reference_K(method: str, amps_mm, freqs_hz, **changes) -> np.ndarray:
    """K [N/m] of ``bushframe.sweep.run`` in-process: IV-1, the grid, the model file's settings of
    ``method`` with ``changes`` (as ``--solver-setting`` gives them), rows amplitude-major."""
    from bushframe.model import load_model  # noqa: PLC0415
    from bushframe.sweep import default_settings, run  # noqa: PLC0415

    model = load_model(IV1)
    st = default_settings(model, method).replace(**changes).validate()
    res = run(model, np.asarray(amps_mm) * 1e-3, np.asarray(freqs_hz), method, st)
    assert res.converged.all()
    return res.K


def check_stiffness_csv(path: Path, K_ref, amps_mm, freqs_hz) -> None:
    """stiffness.csv at ``path``: one converged row per grid point (amplitude-major), no NaN, K as ``K_ref``."""
    import csv  # noqa: PLC0415

    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == len(amps_mm) * len(freqs_hz), f"{path}: {len(rows)} rows"
    amp = np.array([float(r["amplitude_pp_mm"]) for r in rows])
    freq = np.array([float(r["frequency_hz"]) for r in rows])
    np.testing.assert_allclose(amp, np.repeat(amps_mm, len(freqs_hz)), rtol=1e-9)
    np.testing.assert_allclose(freq, np.tile(freqs_hz, len(amps_mm)), rtol=1e-9)
    assert all(r["converged"] == "true" for r in rows), f"{path}: not every point converged"
    K = np.array([float(r["k_real_n_per_m"]) + 1j * float(r["k_imag_n_per_m"]) for r in rows])
    mag = np.array([float(r["stiffness_magnitude_n_per_mm"]) for r in rows])
    assert np.all(np.isfinite(K)) and np.all(np.isfinite(mag)), f"{path}: NaN in the results"
    err = float(np.max(np.abs(K - K_ref) / np.abs(K_ref)))
    assert err < CSV_RTOL, f"{path}: K differs from the in-process sweep by {err:.2e} (relative)"
    np.testing.assert_allclose(mag, np.abs(K_ref) / 1e3, rtol=CSV_RTOL)


def _check_run(out_dir: Path, K_ref, plot: bool) -> None:
    """The files of one ``bushframe run``: stiffness.csv against ``K_ref``, run.json complete, the plot."""
    check_stiffness_csv(out_dir / "stiffness.csv", K_ref, GRID_MM, GRID_HZ)
    record = json.loads((out_dir / "run.json").read_text())
    assert record["complete"] is True and record["n_points"] == len(K_ref) == record["n_converged"]
    assert (out_dir / "stiffness.png").is_file() == plot
    if plot:
        assert (out_dir / "stiffness.png").stat().st_size > 0


def _bench(benchmark, args, rounds, out=None):
    walls, cpus = [], []

    def once():
        w, c = run_command(args, out)
        walls.append(w)
        cpus.append(c)

    benchmark.pedantic(once, rounds=rounds, iterations=1, warmup_rounds=1)
    walls, cpus = walls[1:] if len(walls) > rounds else walls, cpus[1:] if len(cpus) > rounds else cpus
    benchmark.extra_info.update(command="bushframe " + " ".join(args), wall_best=min(walls),
                                wall_median=sorted(walls)[len(walls) // 2], cpu_best=min(cpus),
                                cpu_median=sorted(cpus)[len(cpus) // 2])


@pytest.fixture
def out_dir(tmp_path):
    yield tmp_path / "out"
    shutil.rmtree(tmp_path / "out", ignore_errors=True)


def test_help(benchmark):
    benchmark.group = "whole commands"
    printed = []
    _bench(benchmark, ["--help"], rounds=9, out=printed)
    assert printed and all("Usage:" in p and " run " in p for p in printed)


@pytest.mark.parametrize("plot", [True, False], ids=["with-plot", "no-plot"])
def test_run_hb(benchmark, out_dir, plot):
    benchmark.group = "whole commands"
    _bench(benchmark, ["run", IV1, "--method", "hb", "--out", str(out_dir), "-q"] + GRID_ARGS
           + ([] if plot else ["--no-plot"]), rounds=7)
    _check_run(out_dir, _reference_K("hb", GRID_MM, GRID_HZ), plot)


@pytest.mark.parametrize("start", ["periodic", "rest"])
def test_readme_main_job(benchmark, out_dir, start):
    """``bushframe run model_defs/IV-1.yaml --out out --data examples/data/measured_dynamic_stiffness.csv``."""
    benchmark.group = "whole commands"
    extra = [] if start == "periodic" else ["--solver-setting", "start=rest"]
    _bench(benchmark, ["run", IV1, "--out", str(out_dir), "--data", DATA, "-q"] + GRID_ARGS + extra,
           rounds=3 if start == "periodic" else 1)
    _check_run(out_dir, _reference_K("rk4gl", GRID_MM, GRID_HZ, **({} if start == "periodic" else {"start": "rest"})),
               plot=True)


def test_plot_worker_alone(benchmark, finished_sweep):
    """The plot's worker process with its request waiting when it starts: spawn, imports, drawing, the PNG
    back. With the plot, ``run`` takes at least this long (the worker's path runs beside the command's)."""
    import pickle  # noqa: PLC0415

    from bushframe.plot_worker import plot_request  # noqa: PLC0415
    from bushframe.plotting import stiffness_figure_png  # noqa: PLC0415

    benchmark.group = "whole commands"
    model, res, data, amps, freqs = finished_sweep
    request = pickle.dumps(plot_request(res))
    walls, pngs = [], []

    def once():
        t0 = time.perf_counter()
        proc = subprocess.run([sys.executable, "-m", "bushframe.plot_worker"], input=request, capture_output=True)
        walls.append(time.perf_counter() - t0)
        assert proc.returncode == 0, proc.stderr
        pngs.append(proc.stdout)

    benchmark.pedantic(once, rounds=5, iterations=1, warmup_rounds=1)
    benchmark.extra_info.update(command="python -m bushframe.plot_worker (request waiting)", wall_best=min(walls),
                                wall_median=sorted(walls)[len(walls) // 2])
    assert all(p[:2] == b"OK" for p in pngs)
    assert pngs[-1][2:] == stiffness_figure_png(res)          # the in-process figure, byte for byte


@pytest.fixture(scope="module")
def finished_sweep():
    from bushframe.data import load_measured  # noqa: PLC0415
    from bushframe.model import load_model  # noqa: PLC0415
    from bushframe.sweep import run  # noqa: PLC0415

    model = load_model(IV1)
    amps, freqs = sweep_grid()
    return model, run(model, amps, freqs, "hb"), load_measured(DATA), amps, freqs


@pytest.mark.parametrize("plot", [False, True], ids=["csv-json", "csv-json-png"])
def test_write_outputs(benchmark, finished_sweep, tmp_path, plot):
    """In-process: stiffness.csv and run.json (and the plot) of the 200-point IV-1 sweep, atomically."""
    from bushframe.output import write_results  # noqa: PLC0415

    benchmark.group = "writing the outputs (in-process)"
    model, res, data, amps, freqs = finished_sweep
    times = []

    def once():
        t0 = time.perf_counter()
        write_results(res, model, tmp_path / "w", data=data, plot=plot)
        times.append(time.perf_counter() - t0)

    benchmark.pedantic(once, rounds=5, iterations=1, warmup_rounds=1)
    benchmark.extra_info.update(wall_best=min(times), wall_median=sorted(times)[len(times) // 2])
    assert res.converged.all()
    check_stiffness_csv(tmp_path / "w" / "stiffness.csv", res.K, np.asarray(amps) * 1e3, freqs)
    assert json.loads((tmp_path / "w" / "run.json").read_text())["n_points"] == len(res.K)
    assert (tmp_path / "w" / "stiffness.png").is_file() == plot


def summarize(path: str, out=sys.stdout) -> None:
    """Print the commands' best and median wall and CPU times of one run."""
    data = json.load(open(path))
    for b in data["benchmarks"]:
        e = b["extra_info"]
        if "wall_best" not in e:
            continue
        what = e.get("command", b["name"])
        cpu = f"  cpu best {e['cpu_best']:.3f} s  median {e['cpu_median']:.3f} s" if "cpu_best" in e else ""
        print(f"{what:110s} wall best {e['wall_best']:.3f} s  median {e['wall_median']:.3f} s{cpu}", file=out)


if __name__ == "__main__":
    summarize(sys.argv[1] if len(sys.argv) > 1 else "benchmarks/results/commands.json")

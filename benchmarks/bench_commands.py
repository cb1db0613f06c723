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
* writing the outputs of a finished sweep in-process (stiffness.csv, run.json;
  with and without the plot).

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

import pytest

from conftest import ROOT

__all__ = ["run_command", "summarize"]

BUSHFRAME = str(Path(sys.executable).with_name("bushframe"))
DATA = str(ROOT / "examples" / "data" / "measured_dynamic_stiffness.csv")
IV1 = str(ROOT / "model_defs" / "IV-1.yaml")


def run_command(args: list[str]) -> tuple[float, float]:
    """Run ``bushframe args`` in a fresh process; its wall time [s] and CPU time (user + system) [s]."""
    t0 = time.perf_counter()
    before = os.times()
    proc = subprocess.run([BUSHFRAME, *args], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    wall = time.perf_counter() - t0
    after = os.times()
    assert proc.returncode == 0, proc.stderr
    cpu = (after.children_user - before.children_user) + (after.children_system - before.children_system)
    return wall, cpu


def _bench(benchmark, args, rounds):
    walls, cpus = [], []

    def once():
        w, c = run_command(args)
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
    _bench(benchmark, ["--help"], rounds=9)


@pytest.mark.parametrize("plot", [True, False], ids=["with-plot", "no-plot"])
def test_run_hb(benchmark, out_dir, plot):
    benchmark.group = "whole commands"
    _bench(benchmark, ["run", IV1, "--method", "hb", "--out", str(out_dir), "-q"] + ([] if plot else ["--no-plot"]),
           rounds=7)


@pytest.mark.parametrize("start", ["periodic", "rest"])
def test_readme_main_job(benchmark, out_dir, start):
    """``bushframe run model_defs/IV-1.yaml --out out --data examples/data/measured_dynamic_stiffness.csv``."""
    benchmark.group = "whole commands"
    extra = [] if start == "periodic" else ["--solver-setting", "start=rest"]
    _bench(benchmark, ["run", IV1, "--out", str(out_dir), "--data", DATA, "-q"] + extra,
           rounds=3 if start == "periodic" else 1)


@pytest.fixture(scope="module")
def finished_sweep():
    from bushframe.data import load_measured  # noqa: PLC0415
    from bushframe.model import load_model  # noqa: PLC0415
    from bushframe.sweep import run  # noqa: PLC0415

    from conftest import AMPLITUDES, FREQUENCIES  # noqa: PLC0415
    model = load_model(IV1)
    return model, run(model, AMPLITUDES, FREQUENCIES, "hb"), load_measured(DATA)


@pytest.mark.parametrize("plot", [False, True], ids=["csv-json", "csv-json-png"])
def test_write_outputs(benchmark, finished_sweep, tmp_path, plot):
    """In-process: stiffness.csv and run.json (and the plot) of the 200-point IV-1 sweep, atomically."""
    from bushframe.output import write_results  # noqa: PLC0415

    benchmark.group = "writing the outputs (in-process)"
    model, res, data = finished_sweep
    times = []

    def once():
        t0 = time.perf_counter()
        write_results(res, model, tmp_path / "w", data=data, plot=plot)
        times.append(time.perf_counter() - t0)

    benchmark.pedantic(once, rounds=5, iterations=1, warmup_rounds=1)
    benchmark.extra_info.update(wall_best=min(times), wall_median=sorted(times)[len(times) // 2])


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

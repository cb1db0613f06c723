"""`run --jobs`: a worker process that dies costs only its chunk, which a fresh worker solves again.

Before issue 13, killing one worker of `bushframe run --jobs 2` ended the run
with exit 2 ("out of memory?") and no output. Checked here: the Python API
(a worker SIGKILLed while solving its chunk), a chunk that kills its worker
every time (given up after three attempts, its points reported with the
reason, the others computed) and the CLI (exit 0, the uninterrupted run's
stiffness.csv, a warning naming the dead worker, run.json records it).
"""
from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import psutil
import pytest

import bushframe.sweep.pool as pool_mod
from bushframe.model import load_model
from bushframe.solvers.hb import HBSettings
from bushframe.sweep import run
from bushframe.sweep.workers import WorkerPool

from conftest import MODEL_DEFS

pytestmark = pytest.mark.skipif(sys.platform == "win32", reason="POSIX signals")

AMPS = [1e-4, 2e-3]
FREQS = np.arange(1.0, 41.0)
HB = HBSettings(k_tol=1e-4)


@pytest.fixture(scope="module")
def iv1():
    return load_model(MODEL_DEFS / "IV-1.yaml")


@pytest.fixture(scope="module")
def reference(iv1):
    return run(iv1, AMPS, FREQS, "hb", HB, chunk_rows=10)   # the chunks of the runs below, in this process


def _kill_one_busy_worker(state, log):
    """A progress callback (runs in the parent): SIGKILL, once, the worker that started a chunk last.

    The workers write their pid to ``log`` when they start a chunk and then sleep 1 s before solving it, so
    the one that wrote last is busy.
    """
    def progress(done, total):
        if state.get("killed") is None and log.exists():
            pids = log.read_text().split()
            if pids:
                os.kill(int(pids[-1]), signal.SIGKILL)
                state["killed"] = int(pids[-1])
    return progress


def test_killed_worker_reruns_its_chunk_and_the_sweep_completes(iv1, reference, monkeypatch, tmp_path):
    real = pool_mod.timed
    log = tmp_path / "starts.log"

    def slow(*a, **k):   # inherited by the forked workers: note the pid, then take at least 1 s
        with open(log, "a") as fh:
            fh.write(f"{os.getpid()}\n")
        time.sleep(1.0)
        return real(*a, **k)

    monkeypatch.setattr(pool_mod, "timed", slow)
    state: dict = {}
    res = run(iv1, AMPS, FREQS, "hb", HB, jobs=2, chunk_rows=10, progress=_kill_one_busy_worker(state, log))
    assert state.get("killed"), "no worker was killed"
    assert res.complete and res.converged.all()
    np.testing.assert_array_equal(res.K, reference.K)   # the same numbers as the uninterrupted sweep
    losses = res.settings["worker_losses"]
    assert len(losses) == 1 and losses[0]["pid"] == state["killed"]
    assert losses[0]["exitcode"] == -signal.SIGKILL and losses[0]["outcome"].startswith("rerun")


def test_a_chunk_that_always_kills_its_worker_is_given_up_alone(iv1, reference, monkeypatch):
    real = pool_mod.timed
    poison = float(FREQS[7])

    def deadly(model, solver, amp, freq, progress=None):   # inherited by the forked workers
        if np.any(freq == poison):
            os._exit(9)
        return real(model, solver, amp, freq, progress)

    monkeypatch.setattr(pool_mod, "timed", deadly)
    res = run(iv1, AMPS, FREQS, "hb", HB, jobs=2, chunk_rows=10)
    losses = res.settings["worker_losses"]
    assert [x["outcome"] for x in losses] == ["rerun in a fresh worker process"] * 2 + ["given up"]
    assert len({x["chunk"] for x in losses}) == 1 and all(x["exitcode"] == 9 for x in losses)
    lost = ~res.converged
    assert lost.sum() == 10   # 80 rows in 8 strided chunks of 10: only the poisoned chunk is missing
    assert np.any(res.frequency_hz[lost] == poison)
    assert all("died 3 times" in r for r in res.diagnostics["reason"][lost])
    np.testing.assert_array_equal(res.K[~lost], reference.K[~lost])


def test_pool_replaces_a_dead_worker_and_keeps_the_others():
    """WorkerPool itself: the surviving worker's task is not lost when another worker dies."""
    pool = WorkerPool(2, b"\x80\x04N.")   # payload: pickled None
    try:
        pool.submit(0, _sleep_then_return, 1.5)
        pool.submit(1, _sleep_then_return, 1.5)
        t0 = time.monotonic()
        while pool.busy < 2 and time.monotonic() - t0 < 10:
            pool.poll(0.05)
        victim = next(pid for pid, key in pool.pids().items() if key == 0)
        os.kill(victim, signal.SIGKILL)
        seen = []
        while pool.pending and time.monotonic() - t0 < 60:
            seen += [(e.kind, e.key) for e in pool.poll(0.1)]
        assert ("lost", 0) in seen and ("done", 0) in seen and ("done", 1) in seen
        assert seen.count(("done", 1)) == 1 and ("lost", 1) not in seen   # the other worker went on
        assert victim not in pool.pids()
    finally:
        pool.close()


def _sleep_then_return(key, seconds):
    time.sleep(seconds)
    return key


def _rows(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def _run_and_kill_one_worker(cmd, out):
    """Start ``cmd --out out``, SIGKILL one of its two forked workers after 1.5 s; (killed pid, stderr, rc)."""
    proc = subprocess.Popen(cmd + ["--out", str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    parent = psutil.Process(proc.pid)
    killed = None
    t0 = time.monotonic()
    while killed is None and time.monotonic() - t0 < 120 and proc.poll() is None:
        kids = [k for k in parent.children() if k.cmdline() == parent.cmdline()]   # the forked workers
        if len(kids) >= 2 and time.monotonic() - t0 > 1.5:   # both workers started and solving (1,964 rows)
            killed = kids[0].pid
            os.kill(killed, signal.SIGKILL)
        time.sleep(0.05)
    _, stderr = proc.communicate(timeout=600)
    return killed, stderr, proc.returncode


@pytest.mark.slow
def test_cli_run_jobs_survives_a_killed_worker(tmp_path):
    """`bushframe run --jobs 2`: SIGKILL to one worker mid-run -> exit 0, every point, the same stiffness.csv.

    A kill that lands between two chunks (the worker idle) loses nothing and is not reported; the run is then
    checked as complete and tried again, up to four times, until a kill lands on a chunk being solved.
    """
    cmd = [sys.executable, "-m", "bushframe.cli", "run", str(MODEL_DEFS / "IV-1.yaml"), "--method", "hb",
           "--freqs", "1:50:0.1", "--jobs", "2", "--chunk-rows", "8", "--no-plot", "--solver-setting", "k_tol=1.0e-5"]
    full = subprocess.run(cmd + ["--out", str(tmp_path / "full")], capture_output=True, text=True, timeout=600)
    assert full.returncode == 0, full.stderr
    reported = False
    for attempt in range(4):
        out = tmp_path / f"killed{attempt}"
        killed, stderr, rc = _run_and_kill_one_worker(cmd, out)
        assert killed is not None, "the run ended before a worker could be killed"
        assert rc == 0, stderr
        assert _rows(out / "stiffness.csv") == _rows(tmp_path / "full" / "stiffness.csv")
        losses = json.loads((out / "run.json").read_text())["solver"].get("worker_losses") or []
        if f"worker process {killed} died" in stderr:
            assert [x["pid"] for x in losses] == [killed]
            reported = True
            break
        assert losses == []                        # killed while idle: nothing lost, nothing to report
    assert reported, "four kills in a row landed on an idle worker"

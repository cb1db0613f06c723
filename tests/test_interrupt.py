"""Ctrl-C inside a solver keeps the points already finished (issue 6).

The solvers raise :class:`~bushframe.errors.SolverInterrupted` with the rows
they had finished; the sweep turns it into
:class:`~bushframe.sweep.SweepInterrupted` and the CLI writes those rows to
``stiffness.partial.csv``. Checked here: in-process (interrupt raised from the
progress callback, which runs inside the solver's period loop), through the
CLI, through worker processes, and with a real SIGINT to a running
``bushframe run``.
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
import pytest
from typer.testing import CliRunner

import bushframe.solvers.rk4gl.solver as rk4gl_solver
import bushframe.sweep as sweep_mod
import bushframe.sweep.execution as sweep_execution
import bushframe.sweep.orchestration as sweep_orchestration
from bushframe.cli import app
from bushframe.errors import SolverInterrupted
from bushframe.model import load_model
from bushframe.solvers.hb import HBSettings, solve_hb
from bushframe.solvers.rk4gl import RK4GLSettings, solve_rk4gl
from bushframe.sweep import ChunkInterrupted, SweepInterrupted, run

from conftest import MODEL_DEFS, interrupt_after

RUNNER = CliRunner()
AMPS = [0.1e-3, 2e-3]
FREQS = np.arange(1.0, 31.0)
RK = RK4GLSettings(points_per_period=64, tolerance=1e-5)


def _csv_rows(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


@pytest.fixture(scope="module")
def iv1():
    return load_model(MODEL_DEFS / "IV-1.yaml")


@pytest.fixture(scope="module")
def full_rk(iv1):
    return run(iv1, AMPS, FREQS, "rk4gl", RK)


def test_solver_hands_back_finished_rows(iv1):
    """solve_rk4gl itself: SolverInterrupted with a partial SteadyState and the finished rows."""
    asm = iv1.assembly()
    amp, freq = sweep_mod.batch_grid(AMPS, FREQS)
    prep = asm.prepare(iv1.parameters.evaluate(amp), len(amp))
    full = solve_rk4gl(asm, prep, freq, amp, RK)
    progress = interrupt_after(10)
    with pytest.raises(SolverInterrupted) as exc:
        solve_rk4gl(asm, prep, freq, amp, RK, progress=progress)
    done, part = exc.value.done, exc.value.partial
    assert 10 <= done.sum() < len(amp)
    np.testing.assert_allclose(part.K[done], full.K[done], rtol=1e-12)
    assert np.array_equal(part.converged[done], full.converged[done])
    assert np.array_equal(part.diagnostics["periods"][done], full.diagnostics["periods"][done])
    assert not part.converged[~done].any() and np.isnan(part.K[~done]).all()
    assert all(part.message[i] == "interrupted before this point finished" for i in np.flatnonzero(~done))


def test_one_chunk_sweep_keeps_finished_points(iv1, full_rk):
    """The gap left open before: one chunk, one job, Ctrl-C mid-solve keeps the finished rows."""
    n = len(full_rk.K)
    progress = interrupt_after(12)
    with pytest.raises(SweepInterrupted) as exc:
        run(iv1, AMPS, FREQS, "rk4gl", RK, progress=progress)
    p = exc.value.partial
    assert p.settings["chunks"] == 1
    k = len(p.done_rows)
    assert 12 <= k < n
    d = p.done
    np.testing.assert_allclose(p.K[d], full_rk.K[d], rtol=1e-12)
    assert np.array_equal(p.converged[d], full_rk.converged[d])
    assert not p.converged[~d].any() and np.isnan(p.K[~d]).all()
    # the per-point warnings of finished rows are those of the complete run
    for i in p.done_rows:
        assert list(p.diagnostics["warnings"][i]) == list(full_rk.diagnostics["warnings"][i])


def test_one_chunk_hb_sweep_keeps_finished_points(iv1):
    st = HBSettings(k_tol=1e-5)
    full = run(iv1, AMPS, FREQS, "hb", st)
    progress = interrupt_after(1)
    with pytest.raises(SweepInterrupted) as exc:
        run(iv1, AMPS, FREQS, "hb", st, progress=progress)
    p = exc.value.partial
    k = len(p.done_rows)
    assert 1 <= k < len(full.K)
    np.testing.assert_allclose(p.K[p.done], full.K[p.done], rtol=1e-12)
    assert not p.converged[~p.done].any()


def test_solve_hb_raises_solver_interrupted(iv1):
    asm = iv1.assembly()
    amp, freq = sweep_mod.batch_grid(AMPS, FREQS)
    prep = asm.prepare(iv1.parameters.evaluate(amp), len(amp))
    progress = interrupt_after(1)
    with pytest.raises(SolverInterrupted) as exc:
        solve_hb(asm, prep, freq, amp, HBSettings(k_tol=1e-5), progress=progress)
    done, part = exc.value.done, exc.value.partial
    assert done.any() and not done.all()
    assert np.all(np.isfinite(part.K[done & part.converged])) and np.isnan(part.K[~done]).all()
    assert set(part.message[~done]) == {"interrupted before this point finished"}


def test_interrupt_during_bisection_keeps_the_finished_half(iv1, monkeypatch):
    """A chunk split after a solver error (bisection) keeps its finished half when interrupted in the other."""
    real = sweep_execution.solve_chunk
    calls = []

    def chunk(model, solver, amp, freq, progress=None):
        calls.append(len(amp))
        if len(calls) == 1:
            raise RuntimeError("injected solver failure")
        if len(calls) == 3:   # the second half: interrupted with its first two rows finished
            part = real(model, solver, amp, freq)
            done = np.zeros(len(amp), dtype=bool)
            done[:2] = True
            raise ChunkInterrupted(part, done)
        return real(model, solver, amp, freq, progress)

    monkeypatch.setattr(sweep_execution, "solve_chunk", chunk)
    with pytest.raises(SweepInterrupted) as exc:
        run(iv1, [1e-3], np.arange(2.0, 10.0), "rk4gl", RK4GLSettings(points_per_period=32))
    p = exc.value.partial
    assert calls == [8, 4, 4]
    assert list(p.done_rows) == [0, 1, 2, 3, 4, 5]
    assert p.converged[p.done].all()


def test_cli_interrupt_inside_the_only_chunk_writes_partial(tmp_path, monkeypatch):
    """`bushframe run` (default: one chunk, one job) interrupted mid-solve writes the finished points."""
    out = tmp_path / "o"
    args = ["run", str(MODEL_DEFS / "IV-1.yaml"), "--method", "rk4gl", "--points-per-period", "64",
            "--tolerance", "1e-5", "--freqs", "1:30:1", "--amplitudes", "0.1,2", "--out", str(out), "--no-plot"]
    full = RUNNER.invoke(app, args)
    assert full.exit_code == 0, full.output
    complete = {(r["amplitude_pp_mm"], r["frequency_hz"]): r for r in _csv_rows(out / "stiffness.csv")}
    before = {p.name: p.read_bytes() for p in out.iterdir()}

    real = rk4gl_solver.solve_rk4gl

    def interrupted(asm, prep, freq, amp, settings=None, progress=None):
        return real(asm, prep, freq, amp, settings, progress=interrupt_after(15))

    monkeypatch.setattr(rk4gl_solver, "solve_rk4gl", interrupted)
    res = RUNNER.invoke(app, args)
    assert res.exit_code == 130, res.output
    assert "Traceback" not in res.output
    rows = _csv_rows(out / "stiffness.partial.csv")
    assert 15 <= len(rows) < 60
    assert f"interrupted: {len(rows)} of 60 points had finished" in " ".join(res.output.split())
    for r in rows:   # identical to the uninterrupted run, row by row
        assert r == complete[(r["amplitude_pp_mm"], r["frequency_hz"])]
    rec = json.loads((out / "run.partial.json").read_text())
    assert rec["complete"] is False and rec["n_points"] == len(rows) and rec["n_points_requested"] == 60
    for name, data in before.items():   # the complete results are untouched
        assert (out / name).read_bytes() == data


def test_worker_processes_hand_back_rows_in_flight(iv1, full_rk, monkeypatch):
    """--jobs 2 with one chunk per worker: the parent's interrupt collects the workers' finished rows."""
    real = sweep_orchestration.run_pool
    n = len(full_rk.K)

    def pool(model, solver, amp, freq, plan, progress, absorb, done, n_, after_chunk, **kw):
        t0 = time.monotonic()

        def prog(d, t):   # the parent interrupts itself once the workers report progress (as SIGINT would)
            if d >= 12 or time.monotonic() - t0 > 60:
                raise KeyboardInterrupt
        return real(model, solver, amp, freq, plan, prog, absorb, done, n_, after_chunk, **kw)

    monkeypatch.setattr(sweep_orchestration, "run_pool", pool)
    with pytest.raises(SweepInterrupted) as exc:
        run(iv1, AMPS, FREQS, "rk4gl", RK, progress=lambda d, t: None, jobs=2)
    p = exc.value.partial
    assert p.settings["chunks"] == 2
    k = len(p.done_rows)
    assert 0 < k < n
    np.testing.assert_allclose(p.K[p.done], full_rk.K[p.done], rtol=1e-12)
    assert not p.converged[~p.done].any()


def _cmd(out, extra):
    return [sys.executable, "-m", "bushframe.cli", "run", str(MODEL_DEFS / "IV-1.yaml"), "--points-per-period", "128",
            "--tolerance", "1e-6", "--freqs", "1:40:1", "--amplitudes", "0.1,2", "--out", str(out), "--no-plot",
            *extra]


def _sigint_run(out, extra, delay, how):
    # SIGINT back to its default in the child: a test run started in the background (`pytest &`)
    # inherits SIGINT ignored, and Python then installs no KeyboardInterrupt handler
    proc = subprocess.Popen(_cmd(out, extra), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    time.sleep(delay)
    if how == "sigint-group":      # Ctrl-C in a terminal: every process of the group gets SIGINT
        os.killpg(proc.pid, signal.SIGINT)
    else:                          # a batch scheduler: SIGTERM to the main process only
        proc.send_signal(signal.SIGTERM)
    _, stderr = proc.communicate(timeout=120)
    return proc.returncode, stderr


#: Rounds of (measure the run, bisect the signal time) before a real-signal test gives up and skips.
SIGNAL_ROUNDS = 3
#: Signal times tried per round.
SIGNAL_TRIES_PER_ROUND = 5


def _run_window(tmp_path, extra, round_):
    """(start-up time, duration of the whole run, start-up included) of `bushframe run` now [s], and the
    complete run's rows."""
    t0 = time.monotonic()   # start-up (imports, model file): a signal before the CLI runs is not the subject
    subprocess.run([sys.executable, "-m", "bushframe.cli", "validate", str(MODEL_DEFS / "IV-1.yaml")],
                   capture_output=True, timeout=300)
    t1 = time.monotonic()
    full = tmp_path / f"full{round_}"
    done = subprocess.run(_cmd(full, extra), capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    complete = {(r["amplitude_pp_mm"], r["frequency_hz"]): r for r in _csv_rows(full / "stiffness.csv")}
    return t1 - t0, time.monotonic() - t1, complete


def _check_partial(out, stderr, complete):
    rows = _csv_rows(out / "stiffness.partial.csv")
    assert 0 < len(rows) < 80
    assert f"interrupted: {len(rows)} of 80 points had finished" in " ".join(stderr.split())
    assert all(r["converged"] in ("true", "false") and r["k_real_n_per_m"] != "nan" for r in rows)
    for r in rows:   # the same numbers as the uninterrupted run
        assert r == complete[(r["amplitude_pp_mm"], r["frequency_hz"])]
    rec = json.loads((out / "run.partial.json").read_text())
    assert rec["complete"] is False and rec["n_points"] == len(rows)
    assert not (out / "stiffness.csv").exists()


@pytest.mark.skipif(sys.platform == "win32", reason="POSIX signals")
@pytest.mark.parametrize("extra, how", [([], "sigint-group"), (["--jobs", "2"], "sigint-group"),
                                        (["--jobs", "2"], "sigterm-parent")],
                         ids=["one-job", "two-jobs", "two-jobs-sigterm"])
def test_real_sigint_mid_chunk_keeps_finished_points(tmp_path, extra, how, record_property):
    """SIGINT to the process group (or SIGTERM to the main process) of a running `bushframe run`
    whose chunks are still solving.

    When the signal must come is not known in advance (machine load): an
    uninterrupted run gives the whole duration, then the signal time is
    bisected between "nothing had finished" (at first: the start-up time,
    imports and model file; a signal that kills the process before the
    command has installed its handler also counts as too early) and "the run
    had completed" until it lands while
    some but not all points have finished (SIGNAL_TRIES_PER_ROUND tries). A
    round that misses is retried with a fresh measurement (the load may have
    changed), SIGNAL_ROUNDS rounds in all, before the test skips; the skip
    message and the ``signal_tries`` property count the tries.
    """
    tries = []
    for round_ in range(SIGNAL_ROUNDS):
        lo, hi, complete = _run_window(tmp_path, extra, round_)
        delay = lo + 0.75 * (hi - lo)
        for attempt in range(SIGNAL_TRIES_PER_ROUND):
            out = tmp_path / f"o{round_}-{attempt}"
            rc, stderr = _sigint_run(out, extra, delay, how)
            tries.append(f"{delay:.2f} s: rc {rc}")
            if rc == 0:
                hi = delay
            elif rc < 0 and "interrupted" not in stderr:
                # killed by the signal's default action: it came before the command installed its handler
                # (start-up on a loaded machine took longer than the measured one), too early like "before
                # any point"
                assert rc in (-signal.SIGINT, -signal.SIGTERM), stderr
                lo = delay
            else:
                assert rc == 130, stderr
                assert "Traceback" not in stderr and "Warning" not in stderr, stderr
                if "before any point" in stderr:
                    lo = delay
                else:
                    _check_partial(out, stderr, complete)
                    record_property("signal_tries", len(tries))
                    return
            delay = 0.5 * (lo + hi)
    record_property("signal_tries", len(tries))
    pytest.skip(f"the interrupt never landed while points were in flight in {len(tries)} tries "
                f"({SIGNAL_ROUNDS} rounds; last window {lo:.2f}-{hi:.2f} s; {'; '.join(tries)}; "
                f"SIGINT handler of this process: {signal.getsignal(signal.SIGINT)})")


# --- property: wherever the interrupt lands, the kept rows are the rows of the complete run ---------------

from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

_II_FREQS = np.arange(2.0, 26.0, 2.0)
_II_AMPS = [1e-4, 1e-3]
_II_ST = RK4GLSettings(points_per_period=32, tolerance=1e-6)


@pytest.fixture(scope="module")
def ii_full():
    m = load_model(MODEL_DEFS / "II.yaml")
    return m, run(m, _II_AMPS, _II_FREQS, "rk4gl", _II_ST)


@settings(max_examples=25, deadline=None, derandomize=True, database=None,
          suppress_health_check=list(HealthCheck))
@given(k=st.integers(1, 24), chunk=st.sampled_from([None, 1, 5, 7, 24]), method=st.sampled_from(["rk4gl", "hb"]))
def test_interrupt_anywhere_keeps_exactly_the_finished_rows(ii_full, k, chunk, method):
    """Interrupt after ``k`` of 24 rows (any chunking, both solvers): at least ``k`` rows kept, each equal
    to the uninterrupted run's row, the others not converged and NaN."""
    m, full = ii_full
    if method == "hb":
        full = run(m, _II_AMPS, _II_FREQS, "hb", HBSettings(k_tol=1e-5))
    progress = interrupt_after(k)
    stt = _II_ST if method == "rk4gl" else HBSettings(k_tol=1e-5)
    try:
        res = run(m, _II_AMPS, _II_FREQS, method, stt, progress=progress, chunk_rows=chunk)
    except SweepInterrupted as exc:
        res = exc.partial
    d = res.done
    assert d.sum() >= k
    np.testing.assert_allclose(res.K[d], full.K[d], rtol=1e-12)
    assert np.array_equal(res.converged[d], full.converged[d])
    assert not res.converged[~d].any() and np.isnan(res.K[~d]).all()


def test_interrupt_while_writing_results_keeps_the_set_consistent(tmp_path, monkeypatch):
    """Ctrl-C while the output files are written waits for all of them: stiffness.csv and run.json agree."""
    import hashlib

    import bushframe.output as output_mod

    real = output_mod.write_results

    def write_with_sigint(*a, **k):
        os.kill(os.getpid(), signal.SIGINT)     # arrives while the files are being written
        return real(*a, **k)

    monkeypatch.setattr(output_mod, "write_results", write_with_sigint)
    out = tmp_path / "o"
    res = RUNNER.invoke(app, ["run", str(MODEL_DEFS / "II.yaml"), "--freqs", "1:20:1", "--out", str(out),
                              "--no-plot"])
    assert res.exit_code == 130, res.output
    assert "complete results were written" in " ".join(res.output.split())
    rec = json.loads((out / "run.json").read_text())
    assert rec["complete"] is True
    assert rec["outputs"]["stiffness.csv"] == hashlib.sha256((out / "stiffness.csv").read_bytes()).hexdigest()
    assert len(_csv_rows(out / "stiffness.csv")) == 80

"""The plot's worker process (bushframe.plot_worker): same PNG as in-process drawing, started early only for `run`."""
from __future__ import annotations

import numpy as np
import pytest

from bushframe import plot_worker
from bushframe.plot_worker import PlotWorker, draw_request, prepared_figure, start_early
from bushframe.plotting import stiffness_figure_png

AMPS = np.repeat([1e-4, 5e-4, 1e-3, 2e-3], 50)
FREQS = np.tile(np.linspace(1.0, 50.0, 50), 4)


def _request(thd: bool, data: bool) -> dict:
    K = (1.2e6 + 1.5e5j) * (1 + 0.4 * np.sin(FREQS / 7.0)) * (1 + 80 * AMPS)
    req = {"model": "IV-1", "method": "hb", "title": None, "amplitude_pp_m": AMPS, "frequency_hz": FREQS, "K": K,
           "done": np.arange(AMPS.size) % 17 != 3,
           "thd_percent": 2.0 + np.cos(FREQS / 5.0) + 1e3 * AMPS if thd else None}
    if data:
        req["data"] = {"amplitude_pp_m": np.repeat([1e-4, 2e-3], 5), "frequency_hz": np.tile([1.0, 5, 10, 20, 40], 2),
                       "K": np.linspace(1.1e6, 1.9e6, 10) + 2e5j}
    return req


def _fresh(req: dict) -> bytes:
    data = plot_worker._Data(req["data"]) if req.get("data") else None
    return stiffness_figure_png(plot_worker._Curves(req), data=data, title=req["title"])


@pytest.mark.parametrize("thd,data", [(True, True), (True, False), (False, True)])
def test_prepared_figure_gives_the_png_of_a_new_figure(thd, data):
    """The worker draws into a figure it drew once with stand-in curves: byte for byte the in-process PNG."""
    req = _request(thd, data)
    png = draw_request(req, prepared_figure())
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    assert png == _fresh(req)
    assert png != _fresh(_request(thd, not data))         # the comparison sees what is drawn


class _FakeProc:
    started: list = []

    def __init__(self, argv, **kwargs):
        _FakeProc.started.append(argv)
        self.returncode = None

    def poll(self):
        return self.returncode

    def kill(self):
        self.returncode = -9

    def wait(self, timeout=None):
        return self.returncode


@pytest.mark.parametrize("argv,starts", [(["run", "IV-1"], True), (["run", "IV-1", "--no-plot"], False),
                                         (["run", "--help"], False), (["fit", "IV-1"], False), ([], False)])
def test_start_early_only_for_a_run_that_draws(monkeypatch, argv, starts):
    monkeypatch.setattr(plot_worker.subprocess, "Popen", _FakeProc)
    monkeypatch.setattr(plot_worker, "_cpus", lambda: 2)
    monkeypatch.setattr(plot_worker, "_early", None)
    monkeypatch.delenv("BUSHFRAME_PLOT_WORKER", raising=False)
    _FakeProc.started = []
    start_early(argv)
    assert len(_FakeProc.started) == int(starts)
    early = plot_worker._early
    taken = PlotWorker.take()
    assert (taken is early) == starts                     # run takes the early worker ...
    assert plot_worker._early is None
    again = PlotWorker.take()                             # ... once: then a new one
    assert again is not taken and len(_FakeProc.started) == 2
    taken.close()
    again.close()


def test_no_worker_on_one_cpu(monkeypatch):
    """Restricted to one CPU the figure is drawn in-process (a worker would only add its start-up)."""
    monkeypatch.setattr(plot_worker.subprocess, "Popen", _FakeProc)
    monkeypatch.setattr(plot_worker, "_cpus", lambda: 1)
    monkeypatch.delenv("BUSHFRAME_PLOT_WORKER", raising=False)
    _FakeProc.started = []
    assert PlotWorker().proc is None and _FakeProc.started == []
    monkeypatch.setattr(plot_worker, "_cpus", lambda: 2)
    assert PlotWorker().proc is not None and len(_FakeProc.started) == 1


def test_a_dead_early_worker_is_replaced(monkeypatch):
    monkeypatch.setattr(plot_worker.subprocess, "Popen", _FakeProc)
    monkeypatch.setattr(plot_worker, "_cpus", lambda: 2)
    monkeypatch.setattr(plot_worker, "_early", None)
    monkeypatch.delenv("BUSHFRAME_PLOT_WORKER", raising=False)
    start_early(["run", "IV-1"])
    plot_worker._early.proc.kill()
    assert PlotWorker.take().proc.poll() is None


def test_the_worker_process_draws_the_in_process_png():
    """A real worker (matplotlib imported there): the PNG the command writes equals the in-process drawing."""
    if plot_worker._cpus() < 2:
        pytest.skip("one CPU: bushframe draws in-process, no worker starts")
    req = _request(True, True)
    with PlotWorker() as worker:
        assert worker.proc is not None
        worker.proc.stdin.write(plot_worker.pickle.dumps(req))
        worker.proc.stdin.close()
        out = worker.proc.stdout.read()
        worker.proc.wait(timeout=60)
    assert out[:2] == b"OK", out[:200]
    assert out[2:] == _fresh(req)


def test_ready_sees_a_request_or_the_end_of_the_pipe_and_waits_no_longer_than_told():
    # the worker draws into a new figure when the request is there (or the parent closed the pipe), and
    # prepares a figure only when nothing came within the wait
    import os
    import time

    r, w = os.pipe()
    with os.fdopen(r, "rb") as reader, os.fdopen(w, "wb") as writer:
        t0 = time.perf_counter()
        assert not plot_worker._ready(reader, 0.05)
        assert time.perf_counter() - t0 >= 0.04
        writer.write(b"x")
        writer.flush()
        assert plot_worker._ready(reader, 0.0)
        assert reader.read(1) == b"x"
        writer.close()
        assert plot_worker._ready(reader, 0.0)           # end of the pipe: read() returns at once
    assert not plot_worker._ready(object(), 0.0)         # not a file: cannot be known

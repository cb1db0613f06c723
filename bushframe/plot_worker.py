"""The stiffness plot drawn by a worker process started with the command (:class:`PlotWorker`).

Importing matplotlib takes longer than a harmonic-balance sweep of a
bushing model. ``bushframe run`` therefore starts a worker process first:
it imports matplotlib (and nothing of the solvers) while the command loads
the model and solves, then receives the curves, draws the PNG exactly as
:func:`bushframe.plotting.stiffness_figure_png` does in-process and hands
the bytes back; the command writes the file (atomically, with the other
outputs). Whatever goes wrong with the worker (it cannot start, dies, or
answers garbage), the figure is drawn in the command's own process instead.

Protocol: the parent writes one pickled request to the worker's stdin and
closes it (:meth:`PlotWorker.submit`, as soon as the sweep has finished, so
that the drawing overlaps with writing the other outputs); the worker writes
``b"OK"`` plus the PNG bytes (or ``b"ER"`` plus a message) to stdout and
exits. While it waits, the worker draws the figure once with stand-in
curves (:func:`prepared_figure`: fonts, ticks and text caches), then draws
the request's curves into it; a request already there when matplotlib has
loaded (within ``WAIT_BEFORE_PREPARING``) is drawn into a new figure at once
(the same PNG). A worker whose parent disappears sees its stdin close and exits.
``BUSHFRAME_PLOT_WORKER=0`` disables the worker, and so does a process
restricted to one CPU (nothing would run in parallel).

The console script starts the worker before it even imports the command line
(:func:`start_early`, from :mod:`bushframe.launch`, for a ``run`` that will
draw): the worker's matplotlib import then overlaps with the command's own
imports too, and ``run`` takes that worker (:meth:`PlotWorker.take`).
"""
from __future__ import annotations

import os
import pickle
import subprocess
import sys

__all__ = ["PlotWorker", "plot_request", "start_early"]

#: the worker started by :func:`start_early`, until ``run`` takes it
_early = None


def plot_request(res, data=None, title=None) -> dict:
    """What the worker needs to draw the figure of ``res`` (a sweep result or curves): plain arrays."""
    import numpy as np  # noqa: PLC0415

    req = {"model": res.model, "method": getattr(res, "method", ""), "title": title,
           "amplitude_pp_m": np.asarray(res.amplitude_pp_m), "frequency_hz": np.asarray(res.frequency_hz),
           "K": np.asarray(res.K), "done": None if getattr(res, "done", None) is None else np.asarray(res.done)}
    from .plotting import thd_of  # noqa: PLC0415 - plotting imports matplotlib only when drawing

    req["thd_percent"] = thd_of(res)
    if data is not None:
        req["data"] = {"amplitude_pp_m": np.asarray(data.amplitude_pp_m),
                       "frequency_hz": np.asarray(data.frequency_hz), "K": np.asarray(data.K)}
    return req


class PlotWorker:
    """A worker process that draws one stiffness figure (see the module docstring)."""

    def __init__(self):
        self.proc = None
        self._request = None
        if os.environ.get("BUSHFRAME_PLOT_WORKER", "1") == "0" or _cpus() < 2:
            return                         # one CPU: a second process only adds its start-up to the command
        try:
            self.proc = subprocess.Popen([sys.executable, "-m", "bushframe.plot_worker"], stdin=subprocess.PIPE,
                                         stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                                         start_new_session=False)
        except OSError:
            self.proc = None

    @classmethod
    def take(cls) -> "PlotWorker":
        """The worker :func:`start_early` started (once), else a new one."""
        global _early
        worker, _early = _early, None
        return worker if worker is not None and worker.proc is not None and worker.proc.poll() is None else cls()

    def submit(self, res, data=None, title=None) -> None:
        """Hand the worker the curves to draw (it starts drawing at once); :meth:`png` collects the figure."""
        self._request = (res, data, title)
        if self.proc is None:
            return
        try:
            self.proc.stdin.write(pickle.dumps(plot_request(res, data, title)))
            self.proc.stdin.close()
        except (OSError, ValueError, pickle.PicklingError):
            self.close()

    def png(self, res=None, data=None, title=None) -> bytes:
        """The PNG of the stiffness figure (of the submitted curves, or of ``res``), from the worker or,
        failing that, drawn here."""
        if res is not None and getattr(self, "_request", None) is None:
            self.submit(res, data, title)
        res, data, title = self._request
        if self.proc is not None:
            try:
                out = self.proc.stdout.read()
                self.proc.wait(timeout=120)
                if self.proc.returncode == 0 and out[:2] == b"OK" and out[2:10] == b"\x89PNG\r\n\x1a\n":
                    return out[2:]
            except (OSError, ValueError, subprocess.SubprocessError):
                pass
            finally:
                self.close()
        from .plotting import stiffness_figure_png  # noqa: PLC0415

        return stiffness_figure_png(res, data=data, title=title)

    def close(self) -> None:
        """Stop the worker (if it still runs)."""
        proc, self.proc = self.proc, None
        if proc is None:
            return
        try:
            if proc.poll() is None:
                proc.kill()
            proc.wait(timeout=5)
        except (OSError, subprocess.SubprocessError):
            pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False


def _cpus() -> int:
    """CPUs this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def start_early(argv: list[str]) -> None:
    """Start the plot's worker now if ``argv`` (the arguments after ``bushframe``) is a ``run`` that draws.

    Any other command, ``--no-plot`` or ``--help`` starts nothing. A worker
    nobody takes sees its stdin close when this process exits, and exits.
    """
    global _early
    if _early is None and argv[:1] == ["run"] and not {"--no-plot", "--help", "-h"} & set(argv[1:]):
        _early = PlotWorker()


class _Curves:
    """The curves of a request, with the attributes :func:`~bushframe.plotting.stiffness_figure` reads."""

    def __init__(self, req: dict):
        self.model, self.method = req["model"], req["method"]
        self.amplitude_pp_m, self.frequency_hz, self.K = req["amplitude_pp_m"], req["frequency_hz"], req["K"]
        self.done = req["done"]
        self.thd_percent = req.get("thd_percent")

    def at_amplitude(self, a_m: float):
        import numpy as np  # noqa: PLC0415

        return np.isclose(self.amplitude_pp_m, a_m, rtol=1e-9, atol=0)


class _Data:
    def __init__(self, d: dict):
        self.amplitude_pp_m, self.frequency_hz, self.K = d["amplitude_pp_m"], d["frequency_hz"], d["K"]


def prepared_figure():
    """The empty figure of a plot with a THD panel, drawn once with stand-in curves, then emptied.

    Drawing it makes the tick objects, fonts and text caches; the request's
    curves are drawn into it (:func:`~bushframe.plotting.fill_stiffness_figure`),
    which gives the same PNG as a new figure in half the time.
    """
    from .plotting import figure_png, stiffness_axes  # noqa: PLC0415

    fig = stiffness_axes(True)
    for ax in fig.axes:
        ax.plot([1.0, 50.0], [0.0, 1.0], label="x")
    fig.axes[0].legend(fontsize=8)
    figure_png(fig)
    for ax in fig.axes:
        for line in list(ax.lines):
            line.remove()
    fig.axes[0].get_legend().remove()
    return fig


def draw_request(req: dict, fig=None) -> bytes:
    """The PNG of a request (:func:`plot_request`), into ``fig`` (:func:`prepared_figure`) when it fits."""
    import numpy as np  # noqa: PLC0415

    from .plotting import figure_png, fill_stiffness_figure, stiffness_figure_png  # noqa: PLC0415

    data = _Data(req["data"]) if req.get("data") is not None else None
    curves = _Curves(req)
    thd = curves.thd_percent
    if fig is None or thd is None:
        return stiffness_figure_png(curves, data=data, title=req.get("title"))
    return figure_png(fill_stiffness_figure(fig, curves, np.asarray(thd, dtype=float), data, req.get("title")))


#: how long [s] the worker waits for the request after its imports before it prepares a figure instead
WAIT_BEFORE_PREPARING = 0.1


def _ready(stream, timeout: float) -> bool:
    """Whether ``stream`` has data (or its end) within ``timeout`` [s] (False where that cannot be known)."""
    try:
        import select  # noqa: PLC0415

        return bool(select.select([stream], [], [], timeout)[0])
    except (OSError, ValueError, TypeError, AttributeError):
        return False


def _main() -> int:  # pragma: no cover - runs in the worker process (covered by the CLI tests)
    import signal  # noqa: PLC0415

    for sig in (signal.SIGINT, getattr(signal, "SIGTERM", None)):
        if sig is not None:
            signal.signal(sig, signal.SIG_DFL if sig != signal.SIGINT else signal.SIG_IGN)
    try:
        import importlib  # noqa: PLC0415

        for name in ("matplotlib.figure", "matplotlib.backends.backend_agg"):   # the point: while the parent solves
            importlib.import_module(name)
        # a request that is (about to be) there is drawn into a new figure at once; otherwise the wait is used
        # to prepare one (a stand-in drawing: longer than a new figure, but the request then fills it faster)
        fig = None if _ready(sys.stdin, WAIT_BEFORE_PREPARING) else prepared_figure()
        raw = sys.stdin.buffer.read()
        if not raw:
            return 0                       # the parent went away, or drew the figure itself
        sys.stdout.buffer.write(b"OK" + draw_request(pickle.loads(raw), fig))
    except Exception as exc:  # noqa: BLE001 - reported to the parent, which then draws itself
        sys.stdout.buffer.write(b"ER" + str(exc).encode("utf-8", "replace"))
        return 1
    sys.stdout.buffer.flush()
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(_main())

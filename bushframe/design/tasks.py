"""One task of a study: a block of variants x the grid in one batched solver call, failures contained.

:func:`solve_task` is what every backend runs (in this process, in a worker
process, on a Dask worker): it stacks the rows of its variants (variant x
amplitude x frequency, amplitude-major within a variant) into one
:meth:`Assembly.prepare <bushframe.assembler.Assembly.prepare>` and one
``solver.solve`` through the solver contract, then computes the figures of
merit. Its result depends only on its variants and the study, never on where
it ran. A variant whose parameters an element refuses, or whose rows make the
solver raise, fails alone with its reason; the others are computed.
"""
from __future__ import annotations

import copy as _copy
import os
import pickle
import time
from dataclasses import dataclass, field

import numpy as np

from ..errors import BushframeError, NetworkError
from ..parameters import Parameters
from ..solvers import Reason, Solver, SteadyState
from .merit import MeritContext, compute_merits, static_stiffness

__all__ = ["TaskContext", "solve_task", "task_from_payload", "STATUS_OK", "STATUS_NOT_CONVERGED",
           "STATUS_INADMISSIBLE", "STATUS_ERROR", "STATUS_LOST"]

STATUS_OK = "ok"
STATUS_NOT_CONVERGED = "not_converged"
STATUS_INADMISSIBLE = "inadmissible"
STATUS_ERROR = "error"
STATUS_LOST = "lost"


@dataclass
class TaskContext:
    """Everything a task needs besides its variants (pickled once, sent to every worker).

    Attributes
    ----------
    model : Model
    solver : Solver
    keys : list of str
        Varied parameters (names or table entries ``A_x@0.1mm``).
    amplitudes_m, frequencies_hz : ndarray
        The grid [m], [Hz].
    merit : MeritContext
    task_log : str, optional
        A file to which every task appends ``task pid time`` when it starts
        (an audit of what was computed where; tests count recomputations with it).
    """

    model: object
    solver: Solver
    keys: list
    amplitudes_m: np.ndarray
    frequencies_hz: np.ndarray
    merit: MeritContext
    task_log: str | None = None
    _base: dict = field(default_factory=dict, repr=False)

    @property
    def grid_rows(self) -> int:
        """Rows of one variant (amplitudes x frequencies)."""
        return len(self.amplitudes_m) * len(self.frequencies_hz)

    def rows(self) -> tuple[np.ndarray, np.ndarray]:
        """Amplitude and frequency of the rows of one variant (amplitude-major)."""
        A, F = len(self.amplitudes_m), len(self.frequencies_hz)
        return np.repeat(self.amplitudes_m, F), np.tile(self.frequencies_hz, A)

    def variant_values(self, values: np.ndarray, amp: np.ndarray) -> dict[str, np.ndarray]:
        """Parameter arrays of one variant at the amplitudes ``amp``: the base model with the varied values."""
        params = self.model.parameters
        key = ("base", len(amp), float(amp[0]) if len(amp) else 0.0, float(amp[-1]) if len(amp) else 0.0)
        if key not in self._base:
            self._base[key] = params.evaluate(amp)
        out = dict(self._base[key])
        tables: dict = {}
        for k, v in zip(self.keys, values):
            name, _, entry = k.partition("@")
            if not entry:
                out[name] = np.full(len(amp), float(v))
                continue
            p = tables.setdefault(name, _copy.deepcopy(params[name]))
            Parameters({name: p}).set_entry(k, float(v))
        for name, p in tables.items():
            out[name] = p.evaluate(amp)
        return out


def task_from_payload(payload: bytes, cache: dict) -> TaskContext:
    """The context of a pickled payload (unpickled once per process)."""
    import hashlib  # noqa: PLC0415

    digest = hashlib.sha256(payload).hexdigest()
    if digest not in cache:
        cache.clear()
        cache[digest] = pickle.loads(payload)
    return cache[digest]


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


def _stacked(ctx: TaskContext, values: np.ndarray, amp: np.ndarray):
    """Parameter arrays of all rows of ``values`` (variants), and the variants an element refuses."""
    asm = ctx.model.assembly()
    per = [ctx.variant_values(v, amp) for v in values]
    bad: dict[int, str] = {}
    good = list(range(len(values)))

    def stack(ix):
        return {k: np.concatenate([per[i][k] for i in ix]) for k in per[0]} if ix else {}
    try:
        prep = asm.prepare(stack(good), len(good) * len(amp)) if good else None
    except BushframeError:
        for i in list(good):
            try:
                asm.prepare(per[i], len(amp))
            except BushframeError as exc:
                bad[i] = f"inadmissible parameters: {_first_line(exc)}"
        good = [i for i in good if i not in bad]
        prep = asm.prepare(stack(good), len(good) * len(amp)) if good else None
    return prep, good, bad


def _solve_rows(ctx: TaskContext, prep, n_var: int, amp: np.ndarray, freq: np.ndarray) -> SteadyState:
    """One batched solve of ``n_var`` variants; if the solver raises, each variant alone (failures contained)."""
    asm, solver = ctx.model.assembly(), ctx.solver
    A = np.tile(amp, n_var)
    Fq = np.tile(freq, n_var)
    try:
        return solver.solve(asm, prep, Fq, A)
    except (KeyboardInterrupt, MemoryError):
        raise
    except Exception as exc:  # noqa: BLE001 - the task boundary: a solver failure fails its variants only
        if n_var == 1:
            why = f"solver error: {type(exc).__name__}: {_first_line(exc)}"[:300]
            code = Reason.INADMISSIBLE if isinstance(exc, NetworkError) else Reason.SOLVER_ERROR
            G = len(amp)
            return SteadyState(solver.name, np.full(G, np.nan + 0j), np.zeros(G, bool), np.full(G, int(code)),
                               [why] * G)
    G = len(amp)
    parts = [_solve_rows(ctx, prep.take(np.arange(i * G, (i + 1) * G)), 1, amp, freq) for i in range(n_var)]
    return SteadyState.concatenate(parts)


def _log_start(ctx: TaskContext, task: int) -> None:
    if ctx.task_log:
        with open(ctx.task_log, "a", encoding="utf-8") as fh:
            fh.write(f"{task} {os.getpid()} {time.time():.6f}\n")


def solve_task(ctx: TaskContext, task: int, variant_ids: np.ndarray, values: np.ndarray) -> dict:
    """Solve the variants ``variant_ids`` (parameter values ``values``, (n, D) SI) on the grid.

    Returns
    -------
    dict
        ``task``, ``variant`` (n,), ``K`` (n, A, F) complex [N/m] (NaN where
        not converged), ``converged``, ``reason_code``, ``reason`` (per point),
        ``p_min_pa`` (n, A, F), ``K_static`` (n, A) [N/m], ``status`` and
        ``status_reason`` (n,), ``merits`` (name -> (n, A) or (n, A, N)),
        ``pid``, ``elapsed_s`` (wall) and ``cpu_s`` (CPU time of the thread that solved it).
    """
    _log_start(ctx, task)
    t0, c0 = time.perf_counter(), time.thread_time()
    values = np.atleast_2d(np.asarray(values, dtype=float))
    n, A, F = len(values), len(ctx.amplitudes_m), len(ctx.frequencies_hz)
    amp, freq = ctx.rows()
    G = len(amp)
    K = np.full((n, G), np.nan + 0j)
    conv = np.zeros((n, G), dtype=bool)
    code = np.full((n, G), int(Reason.NOT_EVALUATED), dtype=np.int16)
    reason = np.full((n, G), "", dtype=object)
    pmin = np.full((n, G), np.nan)
    prep, good, bad = _stacked(ctx, values, amp)
    for i, why in bad.items():
        code[i], reason[i] = int(Reason.INADMISSIBLE), why
    if good:
        res = _solve_rows(ctx, prep, len(good), amp, freq)
        finite = np.isfinite(res.K)
        res.fail(res.converged & ~finite, Reason.NON_FINITE, "non-finite stiffness")
        p = np.asarray(res.diagnostics.get("min_pressure_pa", np.full(len(res), np.nan)), dtype=float)
        for j, i in enumerate(good):
            sl = slice(j * G, (j + 1) * G)
            K[i] = np.where(res.converged[sl], res.K[sl], np.nan)
            conv[i], code[i], reason[i], pmin[i] = res.converged[sl], res.reason[sl], res.message[sl], p[sl]
        bad_msg = ~conv & (reason == "") & (code != int(Reason.NOT_EVALUATED))
        reason[bad_msg] = f"{ctx.solver.name} did not converge"
    reason[conv] = ""
    K_static = np.full((n, A), np.nan)
    for i in good:
        K_static[i] = static_stiffness(ctx.model.assembly(), ctx.variant_values(values[i], ctx.amplitudes_m), A)
    merits = compute_merits(K.reshape(n, A, F), conv.reshape(n, A, F), pmin.reshape(n, A, F), K_static, ctx.merit)
    status, status_reason = _status(conv, code, reason, bad, amp, freq)
    return {"task": int(task), "variant": np.asarray(variant_ids, dtype=np.int64), "K": K.reshape(n, A, F),
            "converged": conv.reshape(n, A, F), "reason_code": code.reshape(n, A, F),
            "reason": reason.reshape(n, A, F), "p_min_pa": pmin.reshape(n, A, F), "K_static": K_static,
            "status": status, "status_reason": status_reason, "merits": merits, "pid": os.getpid(),
            "elapsed_s": time.perf_counter() - t0, "cpu_s": time.thread_time() - c0}


def _status(conv, code, reason, bad: dict, amp, freq) -> tuple[np.ndarray, np.ndarray]:
    """Status and reason of each variant: ok, inadmissible, error (solver raised) or not_converged."""
    n, G = conv.shape
    status = np.full(n, STATUS_OK, dtype=object)
    why = np.full(n, "", dtype=object)
    for i in range(n):
        if i in bad:
            status[i], why[i] = STATUS_INADMISSIBLE, bad[i]
            continue
        miss = np.flatnonzero(~conv[i])
        if not miss.size:
            continue
        j = miss[0]
        errs = code[i, miss] == int(Reason.SOLVER_ERROR)
        status[i] = STATUS_ERROR if errs.all() else STATUS_NOT_CONVERGED
        why[i] = (f"{miss.size} of {G} points without a result; first at {amp[j] * 1e3:g} mm, {freq[j]:g} Hz: "
                  f"{reason[i, j]}")[:400]
    return status, why

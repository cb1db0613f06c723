"""Frequency x amplitude sweeps of a model with any solver.

:func:`run` is the one entry point (the ``bushframe run`` command is a thin
layer over it). It

* checks the grid and the solver settings (one :class:`~bushframe.errors.InputError`
  naming the setting, the value and what is allowed),
* estimates the memory the sweep needs and splits the rows into **chunks**
  that fit (:func:`plan_chunks`); a sweep whose single point does not fit is
  refused before anything runs, with the estimate,
* solves the chunks one after the other, or in ``jobs`` worker processes;
  every chunk is one batched solver call, so the per-step Python overhead
  stays amortised over many rows,
* turns solver failures into per-point results: a point that does not
  converge, diverges or whose solver raised has ``converged = False``, an
  empty value and a ``reason``; the rest of the sweep completes,
* flags physically suspect points in the per-point ``warnings`` (absolute
  chamber pressure below the vapour pressure, friction that never slides, a
  steady state that needed the maximum number of periods),
* on Ctrl-C raises :class:`SweepInterrupted` carrying the rows that had
  finished (whole chunks), after calling ``on_chunk`` once per finished chunk
  so that a caller can keep a partial file up to date.
"""
from __future__ import annotations

import math
import os
import pickle
import signal
import time
import warnings
from dataclasses import dataclass, field, replace

import numpy as np

from .schema import SolverModel
from .errors import BushframeError, InputError, SolverInterrupted
from .model import Model
from .solvers.rk4gl import RK4GLSettings, solve_rk4gl

__all__ = ["rk4_refusal", "SweepResult", "SweepInterrupted", "SweepMemoryError", "ChunkPlan", "run", "batch_grid",
           "METHODS", "estimate_memory", "plan_chunks", "check_settings", "default_settings",
           "VAPOUR_PRESSURE_PA", "MAX_ROWS", "available_memory", "rk4_stability", "RK4_STABILITY_LIMIT",
           "RK4_REFUSE_AMPLIFICATION", "RK4_ACCURACY_LIMIT"]

METHODS = ("tf", "rk4gl", "hb")

#: Vapour pressure of the working fluid used for the cavitation warning [Pa]
#: (water-glycol at room temperature, about 2.3 kPa).
VAPOUR_PRESSURE_PA = 2.3e3

#: Largest number of grid rows (amplitudes x frequencies) a sweep accepts.
MAX_ROWS = 1_000_000

#: Default largest chunk [rows]: big enough to amortise the per-step overhead
#: of the batched solvers, small enough that an interrupt keeps most work.
DEFAULT_CHUNK_ROWS = 1024

#: Memory ceiling of one GL history engine (bushframe.gl.DEFAULT_MAX_BYTES) [bytes].
_ENGINE_MAX_BYTES = 4 * 2**30

#: Seconds the sweep waits, after Ctrl-C, for worker processes to hand back their finished rows.
_INTERRUPT_GRACE_S = 10.0

#: |sigma v| below which tanh friction is in its viscous (pre-sliding) range.
_SLIDE_THRESHOLD = 1.0


class SweepMemoryError(InputError):
    """A sweep would need more memory than allowed; raised before it starts."""


class SweepInterrupted(KeyboardInterrupt):
    """Ctrl-C during :func:`run`; ``partial`` holds the rows that had finished.

    A subclass of :class:`KeyboardInterrupt`, so code that does not handle it
    stops as on any Ctrl-C.
    """

    def __init__(self, partial: "SweepResult"):
        super().__init__("sweep interrupted")
        self.partial = partial


class ChunkInterrupted(KeyboardInterrupt):
    """Ctrl-C inside one chunk's solve: ``part`` is the chunk's outcome, ``done`` its finished rows."""

    def __init__(self, part: tuple, done: np.ndarray):
        super().__init__("chunk interrupted")
        self.part = part
        self.done = np.asarray(done, dtype=bool)


@dataclass
class SweepResult:
    """Dynamic stiffness over a grid of amplitudes and frequencies (row order: amplitude-major).

    Attributes
    ----------
    model : str
    method : str
    amplitude_pp_m, frequency_hz : ndarray (B,)
        Peak-to-peak amplitude [m] and frequency [Hz] of each row.
    K : complex ndarray (B,)
        Dynamic stiffness [N/m]; NaN where ``converged`` is False.
    converged : bool ndarray (B,)
    diagnostics : dict of str to ndarray
        Per-row solver diagnostics (periods, change, min_pressure_pa, reason,
        warnings, friction_max_sigma_v, ...).
    settings : dict
        Every setting the sweep used (solver, chunks, jobs, memory estimate).
    elapsed_s : float
    traces : dict, optional
        Time traces of the last period (only when the settings asked for them).
    done : bool ndarray (B,), optional
        Rows that were computed; all True for a complete sweep, only the
        finished chunks for :attr:`SweepInterrupted.partial`.
    """

    model: str
    method: str
    amplitude_pp_m: np.ndarray
    frequency_hz: np.ndarray
    K: np.ndarray
    converged: np.ndarray
    diagnostics: dict = field(default_factory=dict)
    settings: dict = field(default_factory=dict)
    elapsed_s: float = 0.0
    traces: dict | None = None
    done: np.ndarray | None = None

    @property
    def magnitude_n_per_mm(self) -> np.ndarray:
        """``|K|`` [N/mm] per row (NaN where not converged)."""
        return np.abs(self.K) / 1e3

    @property
    def loss_angle_deg(self) -> np.ndarray:
        """Loss angle ``arg K`` [deg] per row (NaN where not converged)."""
        return np.degrees(np.angle(self.K))

    @property
    def complete(self) -> bool:
        """Whether every row was computed (False for an interrupted sweep's partial result)."""
        return self.done is None or bool(np.all(self.done))

    @property
    def done_rows(self) -> np.ndarray:
        """Indices of the rows that were computed."""
        return np.arange(len(self.K)) if self.done is None else np.flatnonzero(self.done)

    def at_amplitude(self, a_m: float) -> np.ndarray:
        """Boolean row mask of one amplitude [m]."""
        return np.isclose(self.amplitude_pp_m, a_m, rtol=1e-9, atol=0)

    def reasons(self) -> list[str]:
        """Distinct reasons of the computed rows that did not converge."""
        r = self.diagnostics.get("reason")
        if r is None:
            return []
        rows = self.done_rows
        return sorted({str(r[i]) for i in rows if not self.converged[i] and r[i]})

    def warning_summary(self) -> list[tuple[str, int, str]]:
        """``(kind, count, first message)`` of the per-point warnings of the computed rows."""
        w = self.diagnostics.get("warnings")
        if w is None:
            return []
        out: dict[str, list] = {}
        for i in self.done_rows:
            kinds = set()
            for msg in w[i] or ():
                kind = msg.split(":", 1)[0]
                ent = out.setdefault(kind, [0, msg])
                if kind not in kinds:
                    ent[0] += 1
                    kinds.add(kind)
        return [(k, n, m) for k, (n, m) in out.items()]


def batch_grid(amplitudes_m, freqs_hz) -> tuple[np.ndarray, np.ndarray]:
    """Amplitude-major grid rows: (amplitude (B,), frequency (B,))."""
    a = np.asarray(amplitudes_m, dtype=float).ravel()
    f = np.asarray(freqs_hz, dtype=float).ravel()
    return np.repeat(a, len(f)), np.tile(f, len(a))


# ---------------------------------------------------------------------------
# settings and memory
# ---------------------------------------------------------------------------

def default_settings(model: Model, method: str):
    """Solver settings from the model file's ``solver:`` section (RK4GLSettings or HBSettings)."""
    opts = model.solver_options
    if method == "hb":
        from .solvers.hb import HBSettings  # noqa: PLC0415
        return HBSettings()
    return RK4GLSettings(points_per_period=opts.get("points_per_period", SolverModel.model_fields["points_per_period"].default),
                         max_periods=opts.get("max_periods", 400),
                         tolerance=opts.get("tolerance", 1e-3), history=opts.get("history"))


#: name -> (low, high, low inclusive, what it is) for RK4GLSettings fields; same ranges as the model file.
_RK4GL_RANGES = {
    "points_per_period": (16, 1 << 16, True, "--points-per-period (RK4/GL steps per period N_h)"),
    "max_periods": (2, 100000, True, "--max-periods (RK4/GL periods at most)"),
    "tolerance": (0.0, 1.0, False, "--tolerance (steady state: RMS change / peak-to-peak F_T)"),
    "history": (1, None, True, "--history (GL history length N_j in steps)"),
}


def check_settings(method: str, settings) -> None:
    """Refuse solver settings outside their admissible ranges (InputError naming value and range)."""
    if method != "rk4gl" or settings is None:
        return
    for name, (lo, hi, lo_incl, what) in _RK4GL_RANGES.items():
        v = getattr(settings, name, None)
        if v is None:
            if name == "history":
                continue
            raise InputError(f"{what} is not set", file="command line")
        integer = isinstance(lo, int)
        if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)) \
                or not math.isfinite(float(v)) or (integer and float(v) != int(v)):
            raise InputError(f"{what} = {v!r} is not {'an integer' if integer else 'a number'}",
                             file="command line")
        too_low = v < lo if lo_incl else v <= lo
        too_high = hi is not None and (v > hi if integer else v >= hi)
        if too_low or too_high:
            rng = (f"{lo} <= value" if lo_incl else f"{lo} < value") + \
                  ("" if hi is None else (f" <= {hi}" if integer else f" < {hi}"))
            raise InputError(f"{what} = {v!r} is out of range", file="command line",
                             hint=f"allowed: {rng}")
    if getattr(settings, "engine", "auto") not in ("auto", "fast", "direct"):
        raise InputError(f"RK4/GL engine {settings.engine!r} is unknown", file="command line",
                         hint="choose auto, fast or direct")


def available_memory() -> float:
    """Memory a sweep may use by default [bytes]: 70 % of MemAvailable (8 GiB if unknown)."""
    try:
        with open("/proc/meminfo", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return 0.7 * float(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return 8.0 * 2**30


def _fmt_bytes(b: float) -> str:
    for unit, f in (("TiB", 2**40), ("GiB", 2**30), ("MiB", 2**20)):
        if b >= f:
            return f"{b / f:.3g} {unit}"
    return f"{b / 2**10:.3g} KiB"


def _n_frac(model: Model) -> int:
    return len(model.assembly().frac)


def _row_bytes(model: Model, method: str, settings) -> tuple[float, float]:
    """(bytes per row, bytes per row of one GL history engine) of a method."""
    asm = model.assembly()
    if method == "rk4gl":
        st = settings or RK4GLSettings()
        n_max = int(st.max_periods) * int(st.points_per_period) + 2
        per_engine = 16.0 * n_max          # samples + pending far sums, 8 bytes each
        n_tr = max(1, len(asm.network.elements) + asm.nh_all + asm.n_states + 3)
        trace = 8.0 * st.points_per_period * (n_tr * 3 + 8)   # traces and per-period work arrays
        return per_engine * _n_frac(model) + trace, per_engine
    if method == "hb":
        hmax = int(getattr(settings, "max_harmonics", 128) or 128)
        spm = int(getattr(settings, "samples_per_harmonic", 4) or 4)
        n = max(1, asm.n_states) * (2 * hmax + 1)
        M = spm * hmax
        return 8.0 * (4 * n * n + 6 * M * (asm.m + 1) ** 2), 0.0
    n = len(asm.mech_free) + len(asm.hyd_free) + len(asm.br) + 1
    return 16.0 * (3 * n * n + 4 * n), 0.0


def estimate_memory(model: Model, n_rows: int, settings: RK4GLSettings | None = None,
                    method: str = "rk4gl") -> float:
    """Bytes a sweep of ``n_rows`` rows needs in one batch (worst case).

    For RK4/GL this is the Grünwald-Letnikov history: ``rows x steps x
    fractional elements x 16`` bytes with ``steps = max_periods x N_h``, plus
    the per-period work arrays. The history engines grow their buffers as
    samples arrive (:mod:`bushframe.gl`), so a sweep whose rows settle early
    uses far less (the default IV-1 sweep: 34 of 400 periods, about 0.2 GB
    peak instead of this bound of about 1.9 GB); the bound is what a batch needs if
    its slowest row runs to ``max_periods``, and is what chunking and the
    refusal of too-large sweeps use.
    """
    return _row_bytes(model, method, settings)[0] * n_rows


@dataclass
class ChunkPlan:
    """How :func:`run` splits a sweep.

    Attributes
    ----------
    chunks : list of ndarray
        Row indices of each chunk (strided: chunk ``k`` holds rows ``k, k + n, ...``,
        so every chunk spans all amplitudes and frequencies and the chunks take
        about equally long).
    jobs : int
        Worker processes used (1: in this process).
    row_bytes : float
        Memory estimate of one row [bytes].
    peak_bytes : float
        Memory estimate of the chunks running at the same time [bytes].
    limit_bytes : float
        Memory the sweep may use [bytes].
    reason : str
        Why the sweep was split as it was.
    """

    chunks: list
    jobs: int
    row_bytes: float
    peak_bytes: float
    limit_bytes: float
    reason: str = ""

    def as_dict(self) -> dict:
        """The plan as plain data for run.json."""
        return {"chunks": len(self.chunks), "chunk_rows": [int(len(c)) for c in self.chunks],
                "jobs": self.jobs, "memory_estimate_bytes": float(self.peak_bytes),
                "memory_limit_bytes": float(self.limit_bytes), "chunking": self.reason}


def plan_chunks(model: Model, n_rows: int, method: str, settings=None, *, jobs: int = 1,
                chunk_rows: int | None = None, memory_limit: float | None = None) -> ChunkPlan:
    """Split ``n_rows`` rows into chunks that fit in memory; refuse a sweep that cannot.

    Raises
    ------
    SweepMemoryError
        When a single row would need more than ``memory_limit`` bytes, with
        the estimate and what to change.
    """
    if isinstance(jobs, bool) or int(jobs) != jobs or jobs < 1:
        raise InputError(f"--jobs {jobs!r}: must be a positive integer", file="command line",
                         hint=f"e.g. --jobs {os.cpu_count() or 2} to use every core")
    if chunk_rows is not None and (isinstance(chunk_rows, bool) or int(chunk_rows) != chunk_rows
                                   or chunk_rows < 1):
        raise InputError(f"--chunk-rows {chunk_rows!r}: must be a positive integer", file="command line")
    limit = float(memory_limit) if memory_limit is not None else available_memory()
    if not (limit > 0):
        raise InputError(f"--max-memory {memory_limit!r}: must be positive", file="command line")
    row_bytes, engine_bytes = _row_bytes(model, method, settings)
    jobs = int(min(jobs, max(1, n_rows)))
    if method == "tf":
        jobs = 1  # microseconds per row: processes would only add overhead
    what = {"rk4gl": "RK4/GL (Grünwald-Letnikov history of "
                     f"{_n_frac(model)} fractional element(s))",
            "hb": "harmonic balance (dense Jacobians)", "tf": "the transfer function"}[method]
    if row_bytes > limit or (engine_bytes and engine_bytes > _ENGINE_MAX_BYTES):
        if method == "rk4gl":
            st = settings
            detail = (f"{int(st.max_periods)} periods x {int(st.points_per_period)} points = "
                      f"{int(st.max_periods) * int(st.points_per_period):,} steps x {_n_frac(model)} "
                      "fractional element(s) x 16 bytes")
            hint = ("reduce --points-per-period or --max-periods (the GL history keeps every step "
                    "of the run; --history does not shrink it)")
        else:
            detail, hint = what, "reduce the harmonics (max_harmonics)" if method == "hb" else None
        cap = min(limit, _ENGINE_MAX_BYTES if engine_bytes else limit)
        raise SweepMemoryError(f"one sweep point alone would need about {_fmt_bytes(row_bytes)} "
                               f"({detail}), more than the {_fmt_bytes(cap)} allowed; nothing was run",
                               file="command line", hint=hint)
    per_job = limit / jobs
    cap_rows = max(1, int(per_job // row_bytes))
    if engine_bytes:
        cap_rows = min(cap_rows, max(1, int(0.95 * _ENGINE_MAX_BYTES // engine_bytes)))
    if chunk_rows is not None:
        size = int(chunk_rows)
        reason = f"--chunk-rows {size}"
    elif method == "tf":
        size = 100_000
        reason = "one batch (transfer function)"
    else:
        size = min(DEFAULT_CHUNK_ROWS, math.ceil(n_rows / jobs))
        reason = f"{jobs} job(s)" + (f", at most {DEFAULT_CHUNK_ROWS} rows per chunk"
                                     if n_rows > DEFAULT_CHUNK_ROWS * jobs else "")
    if size > cap_rows:
        size = cap_rows
        reason += (f"; memory: at most {cap_rows} rows of {_fmt_bytes(row_bytes)} per chunk "
                   f"within {_fmt_bytes(limit)}")
    n_chunks = max(1, math.ceil(n_rows / size))
    rows = np.arange(n_rows)
    chunks = [rows[k::n_chunks] for k in range(n_chunks)] if n_rows else []
    peak = row_bytes * sum(sorted((len(c) for c in chunks), reverse=True)[:jobs])
    return ChunkPlan(chunks, jobs, row_bytes, peak, limit, reason)


# ---------------------------------------------------------------------------
# solving one chunk
# ---------------------------------------------------------------------------

def _check_grid(amplitudes_m, freqs_hz):
    a = np.asarray(amplitudes_m, dtype=float)
    f = np.asarray(freqs_hz, dtype=float)
    if a.size == 0 or f.size == 0:
        raise InputError("empty sweep: give at least one amplitude and one frequency", file="command line")
    if not np.all(np.isfinite(a)) or np.any(a <= 0):
        raise InputError(f"amplitudes must be positive and finite, got {a.tolist()[:10]}", file="command line",
                         hint="peak-to-peak amplitudes in mm, e.g. --amplitudes 0.1,0.5,1.0,2.0")
    if not np.all(np.isfinite(f)) or np.any(f <= 0):
        raise InputError(f"frequencies must be positive and finite, got {f.tolist()[:10]}", file="command line",
                         hint="frequencies in Hz, e.g. --freqs 1:50:1")
    if a.size * f.size > MAX_ROWS:
        raise InputError(f"the sweep has {a.size} amplitudes x {f.size} frequencies = {a.size * f.size:,} points, "
                         f"more than the {MAX_ROWS:,} bushframe runs at once", file="command line",
                         hint="split the sweep into several runs")


def _friction_elements(model: Model) -> list[tuple[int, str]]:
    """(element index, name) of the tanh_friction elements."""
    return [(i, e.name) for i, e in enumerate(model.network.elements) if e.type_name == "tanh_friction"]


def _friction_stats(model: Model, prep, traces: dict | None, B: int) -> dict[str, np.ndarray]:
    """max |sigma v| over the traced period of every tanh friction element, from its force trace.

    ``F = mu tanh(sigma v)``, so ``|sigma v| = artanh(|F| / mu)``; NaN where
    there is no trace or ``mu = 0`` (no friction to slide).
    """
    out = {}
    for i, name in _friction_elements(model):
        val = np.full(B, np.nan)
        tr = None if traces is None else traces.get(f"force[{name}]")
        if tr is not None and np.shape(tr)[0] == B:
            mu = np.asarray(prep.eparams[i]["mu"], dtype=float)
            with np.errstate(all="ignore"), warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN rows: not traced (interrupted)
                ratio = np.nanmax(np.abs(np.asarray(tr, dtype=float)), axis=1) / mu
                val = np.where(mu > 0, np.arctanh(np.clip(ratio, 0.0, 1.0 - 1e-16)), np.nan)
        out[name] = val
    return out


#: |lambda h| where classical RK4 stops being stable on the negative real axis.
RK4_STABILITY_LIMIT = 2.78

#: Per-step amplification |R(lambda h)| of the linearised network above which a point is refused:
#: a solution that still "converges" then owes its bound to a nonlinearity, not to the physics.
RK4_REFUSE_AMPLIFICATION = 10.0


#: |lambda h| above which RK4 resolves the fastest mode too coarsely for 1e-3 accuracy (error ~ (lambda h)^5 / 120).
RK4_ACCURACY_LIMIT = 1.5


def _rk4_amplification(z: np.ndarray) -> np.ndarray:
    """|R(z)| of classical RK4, ``R(z) = 1 + z + z^2/2 + z^3/6 + z^4/24``."""
    return np.abs(1 + z * (1 + z * (0.5 + z * (1 / 6 + z / 24))))


def _rk4_stability(asm, prep, h: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per row: largest ``|lambda| h`` and largest RK4 amplification ``|R(lambda h)|``.

    ``lambda`` are the eigenvalues of the state equations linearised at rest.

    The algebraic unknowns are eliminated by the assembler's own solve; a
    fractional element contributes its instantaneous GL term ``h^-alpha u``
    (the ``j = 0`` weight), which is what makes it stiff. Finite differences,
    ``n_states + 1`` batched solves. NaN where it cannot be evaluated.
    """
    B, n = prep.B, asm.n_states
    if n == 0:
        return np.zeros(B), np.ones(B)
    z0 = asm.rest_state(prep)
    y0 = asm.rest_unknowns(prep)
    zero = np.zeros(B)
    els = asm.network.elements
    alphas = {i: np.asarray(prep.eparams[i][type(els[i].element).fractional], dtype=float) for i in asm.frac}
    fpos = {i: asm.frac_pos[i] for i in asm.frac}
    u0 = asm.element_displacements(z0, zero)

    def f(z):
        u = asm.element_displacements(z, zero)
        d = {i: h ** (-alphas[i]) * (u[:, k] - u0[:, k]) for i, k in fpos.items()}
        y, ok, _ = asm.solve(prep, z, zero, zero, d, y0, tol=1e-12)
        return asm.derivatives(prep, z, y, zero, zero, d)
    f0 = f(z0)
    J = np.empty((B, n, n))
    for k in range(n):
        e = np.maximum(np.abs(z0[:, k]) * 1e-7, 1e-9)
        zp = z0.copy()
        zp[:, k] += e
        J[:, :, k] = (f(zp) - f0) / e[:, None]
    ok = np.all(np.isfinite(J.reshape(B, -1)), axis=1)
    lam_h = np.full(B, np.nan)
    amp = np.full(B, np.nan)
    if np.any(ok):
        z = np.linalg.eigvals(J[ok]) * h[ok, None]
        lam_h[ok] = np.max(np.abs(z), axis=1)
        amp[ok] = np.max(_rk4_amplification(z), axis=1)
    return lam_h, amp


def _refuse_reason(settings, lh: float, am: float) -> str:
    return (f"time step beyond the RK4 stability limit: the fastest mode of the linearised network grows "
            f"{am:.3g}x per step (|lambda h| = {lh:.3g}); use --points-per-period "
            f"{_n_h_needed(settings, lh)} or more")


def rk4_refusal(asm, prep, freq_hz, settings: RK4GLSettings) -> tuple[np.ndarray, np.ndarray]:
    """Rows of a prepared batch whose RK4 step is far beyond the stability limit.

    RK4/GL results of such rows are not to be trusted even when they settle
    (a nonlinearity such as friction can bound a numerically unstable
    solution); :func:`run` refuses them, and so does the fitter.

    Parameters
    ----------
    asm : Assembly
    prep : Prepared
        Batch of ``B`` rows.
    freq_hz : array_like (B,)
        Excitation frequency [Hz].
    settings : RK4GLSettings

    Returns
    -------
    refuse : bool ndarray (B,)
        Rows whose linearised fastest mode grows more than
        :data:`RK4_REFUSE_AMPLIFICATION` times per step.
    reason : object ndarray (B,)
        Why, with the ``--points-per-period`` that would do ('' elsewhere).
    """
    reason = np.full(prep.B, "", dtype=object)
    lh, am = _stability(asm, prep, freq_hz, settings)
    refuse = np.asarray(am, dtype=float) > RK4_REFUSE_AMPLIFICATION   # False where the estimate is NaN
    for r in np.flatnonzero(refuse):
        reason[r] = _refuse_reason(settings, lh[r], am[r])
    return refuse, reason


def rk4_stability(model: Model, amplitudes_m, freqs_hz, settings: RK4GLSettings) -> np.ndarray:
    """RK4 amplification ``|R(lambda h)|`` of every grid row (amplitude-major), linearised at rest.

    Above 1 the step is beyond the stability limit of the linearised network
    (the point gets a warning); above :data:`RK4_REFUSE_AMPLIFICATION` it will
    be reported as not converged.
    """
    amp, freq = batch_grid(amplitudes_m, freqs_hz)
    asm = model.assembly()
    prep = asm.prepare(model.parameters.evaluate(amp), len(amp))
    with np.errstate(all="ignore"):
        return _rk4_stability(asm, prep, 1.0 / (freq * int(settings.points_per_period)))[1]


def _tf_chunk(asm, prep, freq):
    B = len(freq)
    try:
        K = np.asarray(asm.stiffness(prep, 2j * np.pi * freq), dtype=complex)
    except np.linalg.LinAlgError:  # an exactly singular row fails the whole batched solve: find it
        K = np.full(B, np.nan + 0j)
        for r in range(B):
            try:
                K[r] = asm.stiffness(prep.take(np.array([r])), 2j * np.pi * freq[r:r + 1])[0]
            except np.linalg.LinAlgError:
                pass
    finite = np.isfinite(K)
    reason = np.array(["" if c else "singular linear system (non-finite K)" for c in finite], dtype=object)
    # numerically singular (but finite) solves would be silent wrong numbers: check the conditioning
    try:
        M, *_ = asm.transfer_matrix(prep, 2j * np.pi * freq)
        if M.shape[1]:
            A = np.abs(M)
            Ms = M / np.maximum(A.max(axis=2, keepdims=True), 1e-300)
            Ms = Ms / np.maximum(np.abs(Ms).max(axis=1, keepdims=True), 1e-300)
            cond = np.linalg.cond(Ms)
            ill = finite & ~(cond < 1e15)
            for r in np.flatnonzero(ill):
                reason[r] = f"ill-conditioned linear system (condition number {cond[r]:.2g})"
            finite &= ~ill
    except (np.linalg.LinAlgError, ValueError):  # pragma: no cover - conditioning is advisory
        pass
    diag = {"reason": reason}
    return np.where(finite, K, np.nan + 0j), finite, diag, {}, None, np.zeros(B, dtype=int)


def _call_solver(solve, st, settings):
    """``(solve(st), None)``, or ``(partial result, finished rows)`` when the solver was interrupted.

    ``st`` is ``settings`` with the internal traces switched on for the
    friction check; a solver failure with them is retried without them.
    """
    try:
        try:
            return solve(st), None
        except (BushframeError, KeyboardInterrupt, MemoryError):
            raise
        except Exception:  # noqa: BLE001 - traces are only for the friction check: retry without
            if st is settings:
                raise
            return solve(settings), None
    except SolverInterrupted as stop:
        return stop.partial, stop.done


def _stability(asm, prep, freq_hz, settings) -> tuple[np.ndarray, np.ndarray]:
    """``(|lambda h|, |R(lambda h)|)`` of the RK4 step per row (:func:`_rk4_stability`); NaN if the
    estimate fails (it is advisory)."""
    f = np.asarray(freq_hz, dtype=float) * np.ones(prep.B)
    try:
        with np.errstate(all="ignore"):
            return _rk4_stability(asm, prep, 1.0 / (f * int(settings.points_per_period)))
    except (BushframeError, KeyboardInterrupt, MemoryError):
        raise
    except Exception:  # noqa: BLE001 - the estimate is advisory
        return np.full(prep.B, np.nan), np.full(prep.B, np.nan)


def _solve_chunk(model: Model, method: str, settings, amp, freq, progress=None):
    """One batched solver call: (K, converged, diagnostics, info, traces, periods)."""
    asm = model.assembly()
    prep = asm.prepare(model.parameters.evaluate(amp), len(amp))
    B = len(amp)
    friction = _friction_elements(model) if method in ("rk4gl", "hb") else []
    user_traces = bool(getattr(settings, "traces", False))
    st = settings
    if friction and not user_traces and hasattr(settings, "traces"):
        st = replace(settings, traces=True)
    with np.errstate(all="ignore"):
        if method == "tf":
            return _tf_chunk(asm, prep, freq)
        if method == "rk4gl":
            stab, ampl = _stability(asm, prep, freq, settings)
            res, cut = _call_solver(lambda s_: solve_rk4gl(asm, prep, freq, amp, s_, progress=progress), st, settings)
            diag = {"periods": np.asarray(res.periods), "change": np.asarray(res.change), "rk4_lambda_h": stab,
                    "rk4_amplification": ampl,
                    "min_pressure_pa": np.asarray(res.min_pressure),
                    "reason": np.array(res.reason, dtype=object)}
            if res.harmonics is not None:
                diag["harmonic_ratio_2_5"] = np.asarray(res.harmonics)
            te = getattr(res, "truncation_error", None)
            if te is not None:
                diag["history_truncation_error"] = np.asarray(te)
            info = {"steps": int(res.steps)}
            for key, label in (("row_steps", "row_steps"), ("engine", "history_engine")):
                v = getattr(res, key, None)
                if v not in (None, "", 0):
                    info[label] = v
            K, conv, traces, periods = np.asarray(res.K), np.asarray(res.converged), res.traces, res.periods
        else:
            from .solvers.hb import solve_hb  # noqa: PLC0415  (loaded on demand)
            res, cut = _call_solver(lambda s_: solve_hb(asm, prep, freq, amp, settings=s_, progress=progress),
                                    st, settings)
            K, conv = np.asarray(res.K), np.asarray(res.converged)
            diag = {k: (np.asarray(v) if not isinstance(v, np.ndarray) else v)
                    for k, v in res.diagnostics.items()}
            if "reason" in diag:
                diag["reason"] = np.array([str(r) if r is not None else "" for r in diag["reason"]],
                                          dtype=object)
            info = {k: v for k, v in res.settings.items()}
            traces, periods = res.traces, None
        if friction:
            diag["friction_max_sigma_v"] = _friction_stats(model, prep, traces, B)
        if not user_traces:
            traces = None
    if cut is not None:
        raise ChunkInterrupted((K, conv, diag, info, traces, periods), cut)
    return K, conv, diag, info, traces, periods


def _failed_chunk(n: int, why: str):
    return (np.full(n, np.nan + 0j), np.zeros(n, dtype=bool),
            {"reason": np.array([why] * n, dtype=object)}, {}, None, None)


def _timed(model: Model, method: str, settings, amp, freq, progress=None):
    """:func:`_solve_robust` recording the chunk's CPU and wall time in its info."""
    c0, w0 = time.process_time(), time.perf_counter()
    part = _solve_robust(model, method, settings, amp, freq, progress)
    info = dict(part[3])
    info["chunk_cpu_s"] = [round(time.process_time() - c0, 3)]
    info["chunk_wall_s"] = [round(time.perf_counter() - w0, 3)]
    return part[:3] + (info,) + part[4:]


def _solve_robust(model: Model, method: str, settings, amp, freq, progress=None, budget=None):
    """:func:`_solve_chunk`, turning a solver exception into failed points (bisecting to find them).

    Errors the user caused (BushframeError), interrupts and MemoryError pass
    through. Any other exception of a solver is a bug or a numerical breakdown
    of some rows: the chunk is split in halves and retried (at most ``budget``
    extra solves) so that the other rows still get their results; rows that
    fail alone are reported with the exception as reason.
    """
    budget = [16] if budget is None else budget
    try:
        return _solve_chunk(model, method, settings, amp, freq, progress)
    except (BushframeError, KeyboardInterrupt, MemoryError):
        raise
    except Exception as exc:  # noqa: BLE001 - the sweep boundary: contain solver failures per point
        why = f"solver error: {type(exc).__name__}: {exc}"[:300]
        n = len(amp)
        if n == 1 or budget[0] <= 0:
            return _failed_chunk(n, why)
        budget[0] -= 2
        mid = n // 2
        halves = [np.arange(mid), np.arange(mid, n)]
        parts: list = []
        for ix in halves:
            try:
                parts.append(_solve_robust(model, method, settings, amp[ix], freq[ix], None, budget))
            except KeyboardInterrupt as stop:  # keep the half (and the rows of this half) already finished
                done = np.zeros(n, dtype=bool)
                for j in range(len(parts)):
                    done[halves[j]] = True
                if isinstance(stop, ChunkInterrupted):
                    parts.append(stop.part)
                    done[ix] = stop.done
                elif not parts:
                    raise
                raise ChunkInterrupted(_merge_parts(parts, halves[:len(parts)], n), done) from None
        return _merge_parts(parts, halves, n)


def _blank(v: np.ndarray, n: int) -> np.ndarray:
    v = np.asarray(v)
    shape = (n,) + v.shape[1:]
    if v.dtype.kind == "c":
        return np.full(shape, np.nan + 0j)
    if v.dtype.kind == "f":
        return np.full(shape, np.nan)
    if v.dtype.kind in "iu":
        return np.zeros(shape, dtype=v.dtype)
    if v.dtype.kind == "b":
        return np.zeros(shape, dtype=bool)
    out = np.empty(shape, dtype=object)
    out[...] = None
    return out


def _put(dst: dict, src: dict, idx: np.ndarray, n: int) -> None:
    """Scatter per-row arrays (possibly nested one level in dicts) of ``src`` into ``dst``."""
    for k, v in src.items():
        if isinstance(v, dict):
            sub = dst.setdefault(k, {})
            if isinstance(sub, dict):
                _put(sub, v, idx, n)
            continue
        v = np.asarray(v) if not isinstance(v, np.ndarray) else v
        if v.ndim == 0 or v.shape[0] != len(idx):
            dst.setdefault(k, v)
            continue
        if k not in dst or not isinstance(dst[k], np.ndarray) or dst[k].shape[1:] != v.shape[1:]:
            if k in dst and isinstance(dst[k], np.ndarray) and dst[k].shape[1:] != v.shape[1:]:
                old = dst[k]
                new = np.empty((n,), dtype=object)
                new[...] = None
                for i in range(n):
                    new[i] = old[i]
                dst[k] = new
            else:
                dst[k] = _blank(v, n)
        target = dst[k]
        if target.dtype != v.dtype and target.dtype.kind != "O":
            try:
                target[idx] = v
                continue
            except (TypeError, ValueError):
                target = dst[k] = target.astype(object)
        if target.dtype.kind == "O" and v.ndim > 1:
            for j, i in enumerate(idx):
                target[i] = v[j]
        else:
            target[idx] = v


def _merge_parts(parts, idxs, n):
    K = np.full(n, np.nan + 0j)
    conv = np.zeros(n, dtype=bool)
    diag: dict = {}
    info: dict = {}
    traces = None
    periods = None
    for (k, c, d, inf, tr, per), idx in zip(parts, idxs):
        K[idx] = k
        conv[idx] = c
        _put(diag, d, idx, n)
        for key, v in inf.items():
            if isinstance(v, (int, float)) and not isinstance(v, bool) and key in ("steps", "row_steps"):
                info[key] = info.get(key, 0) + v
            else:
                info.setdefault(key, v)
        if tr is not None:
            traces = {} if traces is None else traces
            _put(traces, tr, idx, n)
        if per is not None:
            if periods is None:
                periods = np.zeros(n, dtype=int)
            periods[idx] = per
    return K, conv, diag, info, traces, periods


# ---------------------------------------------------------------------------
# worker processes
# ---------------------------------------------------------------------------

_WORKER: dict = {}


def _worker_init(payload: bytes, queue) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent handles Ctrl-C and stops the workers
    if hasattr(signal, "SIGTERM"):  # the parent stops workers with SIGTERM: die quietly, whatever it installed
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
    _WORKER["args"] = pickle.loads(payload)
    _WORKER["queue"] = queue


def _worker_chunk(k: int, amp, freq):
    """Solve one chunk in a worker: ``(part, None)``, or ``(part, done)`` when interrupted.

    SIGINT is ignored while the worker waits for work and raises
    KeyboardInterrupt while it solves, so that an interrupt (Ctrl-C in the
    terminal, or the parent's :func:`_interrupt_workers`) returns the rows the
    chunk had finished instead of losing them.
    """
    model, method, settings = _WORKER["args"]
    queue = _WORKER["queue"]

    def progress(done, total):
        try:
            queue.put_nowait((k, int(done), int(total)))
        except Exception:  # noqa: BLE001 - progress is best effort
            pass

    n = len(amp)
    try:
        signal.signal(signal.SIGINT, signal.default_int_handler)
        try:
            return _timed(model, method, settings, amp, freq, progress), None
        finally:
            signal.signal(signal.SIGINT, signal.SIG_IGN)
    except ChunkInterrupted as stop:
        return stop.part, stop.done
    except KeyboardInterrupt:  # before the solver started, or after it had finished everything
        return _failed_chunk(n, "interrupted before this point finished"), np.zeros(n, dtype=bool)


def _interrupt_workers(ex) -> None:
    """Send SIGINT to the worker processes (those solving a chunk hand back its finished rows)."""
    for p in list(getattr(ex, "_processes", {}).values()):  # no public API before Python 3.14
        try:
            os.kill(p.pid, signal.SIGINT)
        except Exception:  # noqa: BLE001 - already gone
            pass


def _stop_pool(ex) -> None:
    """Terminate the worker processes of a ProcessPoolExecutor now (their chunks are abandoned)."""
    procs = list(getattr(ex, "_processes", {}).values())  # no public API before Python 3.14
    ex.shutdown(wait=False, cancel_futures=True)
    for p in procs:
        try:
            p.terminate()
        except Exception:  # noqa: BLE001
            pass
    for p in procs:
        try:
            p.join(5)
        except Exception:  # noqa: BLE001
            pass


# ---------------------------------------------------------------------------
# the sweep
# ---------------------------------------------------------------------------

def _n_h_needed(settings, lam_h: float) -> int:
    """Steps per period that bring |lambda h| to 90 % of :data:`RK4_ACCURACY_LIMIT` (stable and resolved)."""
    return int(np.ceil(int(settings.points_per_period) * lam_h / (0.9 * RK4_ACCURACY_LIMIT)))


def _postprocess(model: Model, method: str, settings, K, conv, diag, periods, vapour_pa: float):
    """Consistency of K/converged and the per-point physical warnings."""
    n = len(K)
    reason = diag.get("reason")
    if reason is None:
        reason = diag["reason"] = np.array([""] * n, dtype=object)
    bad = conv & ~np.isfinite(K)
    for r in np.flatnonzero(bad):
        reason[r] = reason[r] or "non-finite stiffness"
    conv = conv & ~bad
    lh = diag.get("rk4_lambda_h")
    am = diag.get("rk4_amplification")
    refuse = np.zeros(n, dtype=bool)
    if method == "rk4gl" and lh is not None and am is not None:
        lh, am = np.asarray(lh, dtype=float), np.asarray(am, dtype=float)
        refuse = am > RK4_REFUSE_AMPLIFICATION
        for r in np.flatnonzero(refuse):
            why = _refuse_reason(settings, lh[r], am[r])
            reason[r] = why + (f" ({reason[r]})" if reason[r] else "")
        conv = conv & ~refuse
    K = np.where(conv, K, np.nan + 0j)
    warns = np.empty(n, dtype=object)
    for i in range(n):
        warns[i] = []
    if model.pressure_datum == "absolute" and "min_pressure_pa" in diag:
        pmin = np.asarray(diag["min_pressure_pa"], dtype=float)
        for i in np.flatnonzero(conv & (pmin < vapour_pa)):
            warns[i].append(f"cavitation: chamber absolute pressure falls to {pmin[i] / 1e3:.3g} kPa, below the "
                            f"vapour pressure {vapour_pa / 1e3:.3g} kPa (cavitation is not modelled)")
    fr = diag.get("friction_max_sigma_v")
    if isinstance(fr, dict):
        for name, val in fr.items():
            val = fr[name] = np.where(conv, np.asarray(val, dtype=float), np.nan)
            for i in np.flatnonzero(conv & (val < _SLIDE_THRESHOLD)):
                warns[i].append(f"friction never slides: element {name!r} keeps |sigma v| <= {val[i]:.3g} < 1 "
                                "over the period (it acts as a viscous damper mu*sigma)")
    if method == "rk4gl" and am is not None:
        coarse = conv & ((np.asarray(am, dtype=float) > 1 + 1e-6) | (np.asarray(lh, dtype=float) > RK4_ACCURACY_LIMIT))
        for i in np.flatnonzero(coarse):
            where = ("beyond the RK4 stability limit" if am[i] > 1 + 1e-6 else
                     f"not resolved by the step (|lambda h| > {RK4_ACCURACY_LIMIT})")
            warns[i].append(f"coarse time step: the fastest mode of the linearised network is {where} "
                            f"(|lambda h| = {lh[i]:.3g}, |R(lambda h)| = {am[i]:.3g}); the result may be inaccurate "
                            f"by 1e-3 or more, check with --points-per-period {_n_h_needed(settings, lh[i])}")
    if method == "rk4gl" and periods is not None:
        maxp = int(settings.max_periods)
        for i in np.flatnonzero(conv & (np.asarray(periods) >= maxp)):
            warns[i].append(f"slow steady state: reached only at the last allowed period ({maxp}); "
                            "raise --max-periods to confirm it")
    diag["warnings"] = warns
    return K, conv


def run(model: Model, amplitudes_m, freqs_hz, method: str | None = None,
        settings=None, progress=None, *, jobs: int = 1, chunk_rows: int | None = None,
        memory_limit: float | None = None, on_chunk=None,
        vapour_pressure_pa: float = VAPOUR_PRESSURE_PA) -> SweepResult:
    """Dynamic stiffness of ``model`` over amplitudes [m, peak-to-peak] x frequencies [Hz].

    Parameters
    ----------
    model : Model
        From :func:`bushframe.model.load_model`.
    amplitudes_m, freqs_hz : array_like
        Peak-to-peak amplitudes [m] and frequencies [Hz]; rows are the grid,
        amplitude-major.
    method : {"tf", "rk4gl", "hb"}, optional
        ``tf`` linearised transfer function, ``rk4gl`` RK4 with Grünwald-Letnikov
        time marching, ``hb`` harmonic balance. Default: the model's (tf for
        linear networks, rk4gl otherwise).
    settings : RK4GLSettings or HBSettings, optional
        Solver settings; default from the model file's ``solver:`` section.
    progress : callable, optional
        ``progress(done_rows, total_rows)``, called as rows finish.
    jobs : int
        Worker processes (``concurrent.futures.ProcessPoolExecutor``); the rows
        are split into about ``jobs`` large chunks.
    chunk_rows : int, optional
        Largest chunk [rows] (default: the rows divided among the jobs, at
        most 1024, fewer when memory requires it).
    memory_limit : float, optional
        Memory the sweep may use [bytes] (default 70 % of the available memory).
    on_chunk : callable, optional
        ``on_chunk(partial)`` after each finished chunk, ``partial`` being a
        :class:`SweepResult` whose ``done`` marks the rows computed so far.
    vapour_pressure_pa : float
        Threshold of the cavitation warning for absolute-pressure models [Pa].

    Returns
    -------
    SweepResult
        ``K`` [N/m] per row (NaN where not converged), ``converged``, per-row
        ``diagnostics`` (``reason``, ``warnings``, solver statistics) and every
        setting used.

    Raises
    ------
    InputError
        Bad grid, method or settings; a sweep too large for the memory
        (:class:`SweepMemoryError`, before anything runs).
    SweepInterrupted
        On Ctrl-C, with the finished rows in ``partial``.
    """
    _check_grid(amplitudes_m, freqs_hz)
    method = method or model.default_method()
    if method not in METHODS:
        raise InputError(f"unknown method {method!r}", file="command line", hint=f"choose one of {', '.join(METHODS)}")
    if settings is None or (method == "hb" and isinstance(settings, RK4GLSettings)) or \
            (method == "rk4gl" and not isinstance(settings, RK4GLSettings)):
        settings = default_settings(model, method) if method != "tf" else None
    check_settings(method, settings)
    amp, freq = batch_grid(amplitudes_m, freqs_hz)
    n = len(amp)
    model.assembly()  # topology errors before anything runs
    model.check_rest(np.unique(amp))  # a model not at rest at x = 0 would drift away from its linearisation
    plan = plan_chunks(model, n, method, settings, jobs=jobs, chunk_rows=chunk_rows, memory_limit=memory_limit)

    sdict: dict = {"method": method}
    if method == "rk4gl":
        sdict.update(points_per_period=settings.points_per_period, max_periods=settings.max_periods,
                     tolerance=settings.tolerance, history=settings.history, engine=settings.engine)
    elif method == "hb":
        from dataclasses import asdict, is_dataclass  # noqa: PLC0415
        if is_dataclass(settings):
            sdict.update({k: v for k, v in asdict(settings).items()})
    sdict.update(plan.as_dict())
    sdict["vapour_pressure_pa"] = vapour_pressure_pa

    K = np.full(n, np.nan + 0j)
    conv = np.zeros(n, dtype=bool)
    done = np.zeros(n, dtype=bool)
    diag: dict = {}
    info: dict = {}
    traces = None
    periods = np.zeros(n, dtype=int)
    t0 = time.perf_counter()

    def absorb(idx, part):
        nonlocal traces
        k, c, d, inf, tr, per = part
        K[idx] = k
        conv[idx] = c
        _put(diag, d, idx, n)
        for key, v in inf.items():
            if key in ("steps", "row_steps") and isinstance(v, (int, np.integer)):
                info[key] = info.get(key, 0) + int(v)
            elif key in ("chunk_cpu_s", "chunk_wall_s"):
                info[key] = info.get(key, []) + list(v)
            else:
                info.setdefault(key, v)
        if tr is not None:
            traces = {} if traces is None else traces
            _put(traces, tr, idx, n)
        if per is not None:
            periods[idx] = per
        done[idx] = True

    def snapshot() -> SweepResult:
        d = {k: (v.copy() if isinstance(v, np.ndarray) else
                 ({kk: vv.copy() for kk, vv in v.items()} if isinstance(v, dict) else v))
             for k, v in diag.items()}
        Ks, cs = K.copy(), conv.copy()
        with np.errstate(all="ignore"):
            Ks, cs = _postprocess(model, method, settings, Ks, cs & done, d, periods, vapour_pressure_pa)
        s = dict(sdict, **info)
        return SweepResult(model.name, method, amp, freq, Ks, cs, d, s, time.perf_counter() - t0,
                           traces, done.copy())

    try:
        if plan.jobs <= 1 or len(plan.chunks) <= 1:
            for idx in plan.chunks:
                prog = None
                if progress is not None:
                    off = int(done.sum())
                    prog = (lambda d_, t_, off=off: progress(off + d_, n))
                try:
                    part = _timed(model, method, settings, amp[idx], freq[idx], prog)
                except ChunkInterrupted as stop:  # the rows this chunk had finished are kept
                    absorb(idx, stop.part)
                    done[idx[~stop.done]] = False
                    raise SweepInterrupted(snapshot()) from None
                absorb(idx, part)
                if progress is not None:
                    progress(int(done.sum()), n)
                if on_chunk is not None and not np.all(done):
                    on_chunk(snapshot())
        else:
            _run_pool(model, method, settings, amp, freq, plan, progress, absorb, done, n,
                      (lambda: on_chunk(snapshot())) if on_chunk is not None else None)
    except KeyboardInterrupt as exc:
        if isinstance(exc, SweepInterrupted):
            raise
        raise SweepInterrupted(snapshot()) from None
    with np.errstate(all="ignore"):
        K2, conv2 = _postprocess(model, method, settings, K, conv, diag, periods, vapour_pressure_pa)
    sdict.update(info)
    return SweepResult(model.name, method, amp, freq, K2, conv2, diag, sdict, time.perf_counter() - t0,
                       traces, done)


def _run_pool(model, method, settings, amp, freq, plan, progress, absorb, done, n, after_chunk):
    import concurrent.futures as cf  # noqa: PLC0415
    import multiprocessing as mp  # noqa: PLC0415
    import queue as _queue  # noqa: PLC0415

    ctx = mp.get_context("fork") if "fork" in mp.get_all_start_methods() else mp.get_context()
    q = ctx.Queue()
    payload = pickle.dumps((model, method, settings))
    ex = cf.ProcessPoolExecutor(max_workers=plan.jobs, mp_context=ctx, initializer=_worker_init,
                                initargs=(payload, q))
    def take(k: int, part, cut) -> None:
        """Absorb chunk ``k``; of an interrupted one (``cut``: its finished rows) only those count as done."""
        absorb(plan.chunks[k], part)
        if cut is not None:
            done[plan.chunks[k][~cut]] = False

    running: dict[int, int] = {}
    futs: dict = {}
    pending: set = set()  # futures whose result has not been absorbed yet
    try:
        for k, idx in enumerate(plan.chunks):
            fut = ex.submit(_worker_chunk, k, amp[idx], freq[idx])
            futs[fut] = k
            pending.add(fut)
        while pending:
            finished, _ = cf.wait(pending, timeout=0.25, return_when=cf.FIRST_COMPLETED)
            while True:
                try:
                    k, d_, _t = q.get_nowait()
                except (_queue.Empty, OSError, EOFError, ValueError):
                    break
                running[k] = d_
            for fut in finished:
                k = futs[fut]
                try:
                    part, cut = fut.result()
                except cf.process.BrokenProcessPool as exc:
                    raise MemoryError(f"a worker process died ({exc}); out of memory?") from None
                except (BushframeError, MemoryError, KeyboardInterrupt):
                    raise
                except Exception as exc:  # noqa: BLE001 - e.g. unpicklable result
                    part, cut = _failed_chunk(len(plan.chunks[k]), f"worker error: {type(exc).__name__}: {exc}"), None
                take(k, part, cut)
                pending.discard(fut)
                running.pop(k, None)
                if cut is not None:  # a worker got SIGINT (Ctrl-C reaches the whole process group)
                    raise KeyboardInterrupt
                if after_chunk is not None and not np.all(done):
                    after_chunk()
            if progress is not None:
                progress(int(done.sum()) + sum(running.values()), n)
    except KeyboardInterrupt:
        # collect the finished rows of the chunks in flight, then stop the workers
        try:
            for fut in pending:
                fut.cancel()  # chunks not handed to a worker yet
            inflight = {f for f in pending if not f.cancelled()}
            deadline = time.monotonic() + _INTERRUPT_GRACE_S
            while inflight and time.monotonic() < deadline:
                _interrupt_workers(ex)  # again each round: a worker may have taken up a queued chunk
                left, inflight = cf.wait(inflight, timeout=0.5, return_when=cf.FIRST_COMPLETED)
                for fut in left:
                    try:
                        part, cut = fut.result()
                    except Exception:  # noqa: BLE001 - a chunk that cannot be collected is dropped
                        continue
                    take(futs[fut], part, cut)
        except KeyboardInterrupt:  # a second Ctrl-C: stop now
            pass
        finally:
            _stop_pool(ex)
        raise
    except BaseException:
        _stop_pool(ex)
        raise
    else:
        ex.shutdown(wait=True)
    finally:
        try:
            q.close()
        except Exception:  # noqa: BLE001
            pass

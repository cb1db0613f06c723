"""Frequency x amplitude sweeps of a model with any solver."""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from .errors import InputError
from .model import Model
from .solvers.rk4gl import RK4GLSettings, solve_rk4gl

__all__ = ["SweepResult", "run", "batch_grid", "METHODS", "estimate_memory"]

METHODS = ("tf", "rk4gl", "hb")


@dataclass
class SweepResult:
    """Dynamic stiffness over a grid of amplitudes and frequencies (row order: amplitude-major).

    Attributes
    ----------
    model : str
    method : str
    amplitude_pp_m, frequency_hz : ndarray (B,)
    K : complex ndarray (B,)
        Dynamic stiffness [N/m]; NaN where ``converged`` is False.
    converged : bool ndarray (B,)
    diagnostics : dict of str to ndarray
        Per-row solver diagnostics (periods, change, min_pressure_pa, reason, ...).
    settings : dict
    elapsed_s : float
    traces : dict, optional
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

    @property
    def magnitude_n_per_mm(self) -> np.ndarray:
        return np.abs(self.K) / 1e3

    @property
    def loss_angle_deg(self) -> np.ndarray:
        return np.degrees(np.angle(self.K))

    def at_amplitude(self, a_m: float) -> np.ndarray:
        """Boolean row mask of one amplitude [m]."""
        return np.isclose(self.amplitude_pp_m, a_m, rtol=1e-9, atol=0)


def batch_grid(amplitudes_m, freqs_hz) -> tuple[np.ndarray, np.ndarray]:
    """Amplitude-major grid rows: (amplitude (B,), frequency (B,))."""
    a = np.asarray(amplitudes_m, dtype=float)
    f = np.asarray(freqs_hz, dtype=float)
    return np.repeat(a, len(f)), np.tile(f, len(a))


def estimate_memory(model: Model, n_rows: int, settings: RK4GLSettings) -> float:
    """Bytes the RK4/GL history of a sweep needs (full history, worst case)."""
    asm = model.assembly()
    n = settings.max_periods * settings.points_per_period
    if settings.history:
        n = min(n, settings.history)
    return 8.0 * n_rows * n * max(len(asm.frac), 0) * 2


def _check_grid(amplitudes_m, freqs_hz):
    a = np.asarray(amplitudes_m, dtype=float)
    f = np.asarray(freqs_hz, dtype=float)
    if a.size == 0 or f.size == 0:
        raise InputError("empty sweep: give at least one amplitude and one frequency", file="command line")
    if not np.all(np.isfinite(a)) or np.any(a <= 0):
        raise InputError(f"amplitudes must be positive and finite, got {a.tolist()}", file="command line",
                         hint="peak-to-peak amplitudes in mm, e.g. --amplitudes 0.1,0.5,1.0,2.0")
    if not np.all(np.isfinite(f)) or np.any(f <= 0):
        raise InputError(f"frequencies must be positive and finite, got {f.tolist()}", file="command line",
                         hint="frequencies in Hz, e.g. --freqs 1:50:1")


def run(model: Model, amplitudes_m, freqs_hz, method: str | None = None,
        settings: RK4GLSettings | None = None, progress=None) -> SweepResult:
    """Dynamic stiffness of ``model`` over amplitudes [m, peak-to-peak] x frequencies [Hz].

    Parameters
    ----------
    method : {"tf", "rk4gl", "hb"}, optional
        Default: the model's (tf for linear networks, rk4gl otherwise).
    settings : RK4GLSettings, optional
        Time-marching settings; default from the model file's ``solver:`` section.
    """
    _check_grid(amplitudes_m, freqs_hz)
    method = method or model.default_method()
    if method not in METHODS:
        raise InputError(f"unknown method {method!r}", file="command line", hint=f"choose one of {', '.join(METHODS)}")
    amp, freq = batch_grid(amplitudes_m, freqs_hz)
    asm = model.assembly()
    values = model.parameters.evaluate(amp)
    prep = asm.prepare(values, len(amp))
    t0 = time.perf_counter()
    diag: dict = {}
    traces = None
    opts = model.solver_options
    if settings is None:
        settings = RK4GLSettings(points_per_period=opts.get("points_per_period", 512),
                                 max_periods=opts.get("max_periods", 400),
                                 tolerance=opts.get("tolerance", 1e-3), history=opts.get("history"))
    sdict: dict = {"method": method}
    if method == "tf":
        K = asm.stiffness(prep, 2j * np.pi * freq)
        conv = np.isfinite(K)
        K = np.where(conv, K, np.nan)
        diag["reason"] = np.array(["" if c else "singular linear system" for c in conv], dtype=object)
    elif method == "rk4gl":
        res = solve_rk4gl(asm, prep, freq, amp, settings, progress=progress)
        K, conv = res.K, res.converged
        diag.update(periods=res.periods, change=res.change, min_pressure_pa=res.min_pressure,
                    reason=np.array(res.reason, dtype=object), harmonic_ratio_2_5=res.harmonics)
        traces = res.traces
        sdict.update(points_per_period=settings.points_per_period, max_periods=settings.max_periods,
                     tolerance=settings.tolerance, history=settings.history, engine=settings.engine,
                     steps=res.steps)
    else:
        from .solvers.hb import solve_hb  # noqa: PLC0415  (optional solver, loaded on demand)
        res = solve_hb(asm, prep, freq, amp, progress=progress)
        K, conv = res.K, res.converged
        diag.update(res.diagnostics)
        sdict.update(res.settings)
    elapsed = time.perf_counter() - t0
    return SweepResult(model.name, method, amp, freq, K, conv, diag, sdict, elapsed, traces)

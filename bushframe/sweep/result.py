"""What a sweep returns: :class:`SweepResult`, and the collection of chunk results into it."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..solvers.base import Reason, SteadyState, empty_warnings

__all__ = ["SweepResult", "SweepInterrupted", "ChunkInterrupted", "batch_grid", "Collector", "failed_part"]


class SweepInterrupted(KeyboardInterrupt):
    """Ctrl-C during :func:`run`; ``partial`` holds the rows that had finished.

    A subclass of :class:`KeyboardInterrupt`, so code that does not handle it
    stops as on any Ctrl-C.
    """

    def __init__(self, partial: "SweepResult"):
        super().__init__("sweep interrupted")
        self.partial = partial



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

    def to_xarray(self):
        """The sweep as an :class:`xarray.Dataset` over (amplitude_pp_m, frequency_hz).

        Data variables: ``K`` (complex, N/m; NaN where not converged),
        ``magnitude_n_per_mm``, ``loss_angle_deg``, ``converged``, and every
        numeric per-row diagnostic (``min_pressure_pa``, ...).

        Raises
        ------
        ValueError
            When the rows are not a full amplitude x frequency grid.
        """
        import xarray as xr  # noqa: PLC0415

        amps = np.unique(self.amplitude_pp_m)
        freqs = np.unique(self.frequency_hz)
        A, F = len(amps), len(freqs)
        if A * F != len(self.K):
            raise ValueError(f"the {len(self.K)} rows are not a grid of {A} amplitudes x {F} frequencies")
        ia = np.searchsorted(amps, self.amplitude_pp_m)
        jf = np.searchsorted(freqs, self.frequency_hz)

        def grid(v, fill):
            out = np.full((A, F) + np.shape(v)[1:], fill, dtype=np.asarray(v).dtype)
            out[ia, jf] = v
            return out

        dims = ("amplitude_pp_m", "frequency_hz")
        with np.errstate(all="ignore"):
            data = {"K": (dims, grid(self.K, np.nan + 0j), {"units": "N/m"}),
                    "magnitude_n_per_mm": (dims, grid(self.magnitude_n_per_mm, np.nan), {"units": "N/mm"}),
                    "loss_angle_deg": (dims, grid(self.loss_angle_deg, np.nan), {"units": "deg"}),
                    "converged": (dims, grid(self.converged, False))}
        for key, v in self.diagnostics.items():
            v = np.asarray(v) if not isinstance(v, dict) else None
            if v is not None and v.ndim == 1 and len(v) == len(self.K) and v.dtype.kind in "fiub":
                data[key] = (dims, grid(v.astype(float) if v.dtype.kind == "f" else v,
                                        np.nan if v.dtype.kind == "f" else 0))
        return xr.Dataset(data, coords={"amplitude_pp_m": amps, "frequency_hz": freqs},
                          attrs={"model": self.model, "method": self.method})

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




class ChunkInterrupted(KeyboardInterrupt):
    """Ctrl-C inside one chunk's solve: ``part`` is the chunk's :class:`SteadyState`, ``done`` its finished rows."""

    def __init__(self, part: SteadyState, done: np.ndarray):
        super().__init__("chunk interrupted")
        self.part = part
        self.done = np.asarray(done, dtype=bool)


def failed_part(method: str, n: int, why: str, code: Reason = Reason.SOLVER_ERROR) -> SteadyState:
    """A chunk result of ``n`` rows that all failed for one reason."""
    return SteadyState(method, np.full(n, np.nan + 0j), np.zeros(n, dtype=bool), np.full(n, int(code)), [why] * n)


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


def put_rows(dst: dict, src: dict, idx: np.ndarray, n: int) -> None:
    """Scatter per-row arrays (possibly nested one level in dicts) of ``src`` into ``dst`` (n rows)."""
    for k, v in src.items():
        if isinstance(v, dict):
            sub = dst.setdefault(k, {})
            if isinstance(sub, dict):
                put_rows(sub, v, idx, n)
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


#: Batch statistics that add up over chunks.
_SUMMED = ("steps", "row_steps")
#: Batch statistics collected as one list entry per chunk.
_LISTED = ("chunk_cpu_s", "chunk_wall_s")


class Collector:
    """The rows of a sweep as chunk results arrive (any order); :meth:`steady_state` gives them as one."""

    def __init__(self, method: str, n: int):
        self.method, self.n = method, n
        self.K = np.full(n, np.nan + 0j)
        self.converged = np.zeros(n, dtype=bool)
        self.reason = np.full(n, int(Reason.NOT_EVALUATED), dtype=np.int16)
        self.message = np.full(n, "", dtype=object)
        self.warnings = empty_warnings(n)
        self.diagnostics: dict = {}
        self.element_diagnostics: dict = {}
        self.traces: dict | None = None
        self.stats: dict = {}
        self.done = np.zeros(n, dtype=bool)

    def absorb(self, idx: np.ndarray, part: SteadyState) -> None:
        """Take the rows of ``part`` as rows ``idx`` of the sweep."""
        n = self.n
        self.K[idx] = part.K
        self.converged[idx] = part.converged
        self.reason[idx] = part.reason
        self.message[idx] = part.message
        for j, i in enumerate(idx):
            self.warnings[i] = list(part.warnings[j])
        put_rows(self.diagnostics, part.diagnostics, idx, n)
        put_rows(self.element_diagnostics, part.element_diagnostics, idx, n)
        for key, v in part.stats.items():
            if key in _SUMMED and isinstance(v, (int, np.integer)):
                self.stats[key] = self.stats.get(key, 0) + int(v)
            elif key in _LISTED:
                self.stats[key] = self.stats.get(key, []) + list(v)
            else:
                self.stats.setdefault(key, v)
        if part.traces is not None:
            self.traces = {} if self.traces is None else self.traces
            put_rows(self.traces, part.traces, idx, n)
        self.done[idx] = True

    def steady_state(self, rows=None) -> SteadyState:
        """The collected rows as one :class:`SteadyState` (copies; all rows by default)."""
        sel = np.arange(self.n) if rows is None else np.asarray(rows)

        def take(d):
            return {k: (take(v) if isinstance(v, dict) else (v[sel] if isinstance(v, np.ndarray)
                                                            and v.ndim and v.shape[0] == self.n else v))
                    for k, v in d.items()}

        warnings = empty_warnings(len(sel))
        for j, i in enumerate(sel):
            warnings[j] = list(self.warnings[i])
        return SteadyState(self.method, self.K[sel].copy(), self.converged[sel].copy(), self.reason[sel].copy(),
                           self.message[sel].copy(), diagnostics=take(self.diagnostics), warnings=warnings,
                           element_diagnostics=take(self.element_diagnostics),
                           traces=None if self.traces is None else take(self.traces), stats=dict(self.stats))

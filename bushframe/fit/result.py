"""Results of a fit: parameters, the fit record, error norms and the uncertainty analysis."""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from ..model import Model
from ..output import jsonable
from ..parameters import amplitude_key

if TYPE_CHECKING:
    from .problem import _Scaling

__all__ = ["FitParameter", "FitResult", "PerAmplitudeFit", "rms_error", "rms_by_amplitude", "static_stiffness"]


def rms_error(K_model, K_meas, K0: float) -> float:
    """RMS error of eq. (13): ``sqrt(mean |K_model - K_meas|^2) / K0`` [-].

    Parameters
    ----------
    K_model, K_meas : array_like of complex
        Model and measured dynamic stiffness at the same frequencies [N/m].
    K0 : float
        Static stiffness [N/m].
    """
    d = np.asarray(K_model, dtype=complex) - np.asarray(K_meas, dtype=complex)
    if d.size == 0:
        raise ValueError("rms_error needs at least one point")
    return float(np.sqrt(np.mean(np.abs(d) ** 2)) / K0)


def rms_by_amplitude(amplitude_m, K_model, K_meas, K0: float, ok=None) -> dict[float, float | None]:
    """Eq. (13) per amplitude: amplitude [m] -> RMS error [-] over the points that converged.

    An amplitude with no converged point maps to None.
    """
    a = np.asarray(amplitude_m, dtype=float)
    ok = np.ones(a.shape, dtype=bool) if ok is None else np.asarray(ok, dtype=bool)
    out: dict[float, float | None] = {}
    for amp in _distinct(a):
        sel = np.isclose(a, amp, rtol=1e-9, atol=0) & ok
        out[float(amp)] = rms_error(np.asarray(K_model)[sel], np.asarray(K_meas)[sel], K0) if sel.any() else None
    return out


def _distinct(a: np.ndarray) -> list[float]:
    out: list[float] = []
    for v in np.unique(a):
        if not out or v - out[-1] > 1e-9 * abs(v):
            out.append(float(v))
    return out


def static_stiffness(model: Model, data=None, K0: float | None = None) -> float:
    """``K0`` for error norms [N/m]: given, else the data set's, else the model's static stiffness ``K(0)``.

    ``K(0)`` is :func:`~bushframe.fit.static.static_stiffness_of` (the transfer function's limit at
    0 Hz, tables at their smallest amplitude); where that system is singular, ``|K|`` at 1 mHz.
    """
    from .static import static_stiffness_of  # noqa: PLC0415

    if K0 is not None:
        return float(K0)
    if data is not None and getattr(data, "K0", None):
        return float(data.K0)
    asm = model.assembly()
    prep = asm.prepare(model.parameters.evaluate(np.zeros(1)), 1)
    K = float(static_stiffness_of(asm, prep)[0])
    if np.isfinite(K) and K > 0:
        return K
    return float(abs(asm.stiffness(prep, np.array([2j * np.pi * 1e-3]))[0]))


@dataclass
class FitParameter:
    """One free parameter of a fit.

    Attributes
    ----------
    key : str
        Entry key (``eta_c``, ``A_x@0.1mm``).
    unit : str or None
        Unit of the model file (display only); values are SI.
    start, value : float
        Start and fitted value [SI].
    stderr : float or None
        Standard error [SI]; None when not identifiable or held on a bound.
    min, max : float or None
        Bounds used [SI].
    transform : str
        ``log`` or ``linear`` scaling.
    at_bound : str or None
        ``min`` or ``max`` when the fit ended on that bound.
    identifiable : bool
        False when the parameter takes part in a non-identifiable combination.
    held : bool
        Held at its value after the fit because the data cannot determine a
        combination it leads (:attr:`FitResult.held` says which and why).
    """

    key: str
    unit: str | None
    start: float
    value: float
    stderr: float | None
    min: float | None
    max: float | None
    transform: str
    at_bound: str | None = None
    identifiable: bool = True
    held: bool = False

    @property
    def relative_stderr(self) -> float | None:
        """``|stderr / value|`` [-] (None without a standard error or at 0)."""
        if self.stderr is None or self.value == 0:
            return None
        return abs(self.stderr / self.value)


@dataclass
class FitResult:
    """Outcome of one least-squares fit (one parameter set).

    Attributes
    ----------
    model : Model
        The fitted model (``start_model.with_values(values)``).
    method : str
        Evaluation method (tf, rk4gl, hb).
    parameters : dict of str to FitParameter
        The free parameters, in fit order.
    correlation : ndarray (n, n)
        Correlation matrix of the free parameters (NaN where undefined).
    rms : dict of float to float or None
        Eq. (13) RMS error per amplitude [m] -> fraction of ``K0`` at the solution.
    rms_start : dict of float to float or None
        The same at the start values.
    K0 : float
        Normalising static stiffness [N/m].
    amplitude_m, frequency_hz : ndarray (n,)
        The fitted points [m], [Hz].
    K_meas, K_model : complex ndarray (n,)
        Measured and fitted-model stiffness [N/m] (``K_model`` 0 where not converged).
    converged : bool ndarray (n,)
    reason : object ndarray (n,)
        Why a model point did not converge ('' if it did).
    iterations, nfev : int
        LM iterations (Jacobian evaluations) and residual evaluations.
    n_model_evals, n_batches : int
        Parameter sets evaluated and batched solver calls, in all.
    elapsed_s : float
        Wall time of the fit [s].
    success : bool
    message : str
    cost : float
        ``0.5 * sum r^2`` at the solution [-].
    residual_std : float
        ``s = sqrt(sum r^2 / (m - n))`` [-].
    singular_values : ndarray
        Relative singular values of the scaled Jacobian (free, not on a bound).
    non_identifiable : list of dict
        Each: ``combination`` (key -> weight of ``ln|x|``, or of the scaled
        unit for a parameter at 0), ``relative_singular_value``, ``kind``
        (``non-identifiable`` or ``poorly determined``) and ``text``.
    notes : list of str
    settings : dict
        Solver and fitter settings used.
    data_source : str
        The data file.
    min_pressure_pa : ndarray (n,), optional
        Lowest node pressure over the period of each fitted point [Pa] (rk4gl,
        hb; NaN if unknown). With absolute pressures, values below the vapour
        pressure mean the fitted model cavitates there (not modelled).
    K0_source : str
        Where ``K0`` comes from (``data set``, ``given (--k0)``, ``start model's K(0)``).
    static : dict, optional
        The static datum: measured and fitted ``K(0)``, its weight and source (None when not used).
    held : dict of str to str
        Entries held because the data cannot determine a combination they lead -> why.
    warnings : list of str
        What the user should act on (a parameter stopped on a bound, with the fix).
    priors : list of dict
        The priors of the fit.
    stages : list of dict
        The stages of the fit (start, multi-start, polish, refits) with their costs and times.
    """

    model: Model
    start_model: Model
    method: str
    parameters: dict[str, FitParameter]
    correlation: np.ndarray
    rms: dict
    rms_start: dict
    K0: float
    amplitude_m: np.ndarray
    frequency_hz: np.ndarray
    K_meas: np.ndarray
    K_model: np.ndarray
    converged: np.ndarray
    reason: np.ndarray
    iterations: int
    nfev: int
    n_model_evals: int
    n_batches: int
    elapsed_s: float
    success: bool
    message: str
    cost: float
    residual_std: float
    singular_values: np.ndarray
    non_identifiable: list
    notes: list = field(default_factory=list)
    settings: dict = field(default_factory=dict)
    data_source: str = ""
    min_pressure_pa: np.ndarray | None = None
    K0_source: str = ""
    static: dict | None = None
    held: dict = field(default_factory=dict)
    warnings: list = field(default_factory=list)
    priors: list = field(default_factory=list)
    stages: list = field(default_factory=list)

    def min_pressure_by_amplitude(self) -> dict:
        """Amplitude [m] -> lowest node pressure over its converged points [Pa] (None if unknown)."""
        out = {}
        for a in self.rms:
            sel = np.isclose(self.amplitude_m, a, rtol=1e-9, atol=0) & self.converged
            p = self.min_pressure_pa[sel] if self.min_pressure_pa is not None else np.zeros(0)
            p = p[np.isfinite(p)]
            out[a] = float(p.min()) if p.size else None
        return out

    @property
    def keys(self) -> list[str]:
        """The free entry keys, in fit order."""
        return list(self.parameters)

    @property
    def values(self) -> dict[str, float]:
        """Fitted values of the free parameters [SI]."""
        return {k: p.value for k, p in self.parameters.items()}

    @property
    def stderr(self) -> dict[str, float | None]:
        """Standard errors of the free parameters [SI] (None: not available)."""
        return {k: p.stderr for k, p in self.parameters.items()}

    @property
    def amplitudes(self) -> list[float]:
        """The fitted amplitudes [m]."""
        return list(self.rms)

    def record(self) -> dict:
        """JSON-ready dictionary (no NaN: undefined numbers are null)."""
        pts = []
        for i in range(self.amplitude_m.size):
            pt = {"amplitude_pp_mm": self.amplitude_m[i] * 1e3, "frequency_hz": self.frequency_hz[i],
                  "k_meas_real_n_per_m": self.K_meas[i].real, "k_meas_imag_n_per_m": self.K_meas[i].imag,
                  "converged": bool(self.converged[i])}
            if self.min_pressure_pa is not None and np.isfinite(self.min_pressure_pa[i]):
                pt["min_pressure_pa"] = float(self.min_pressure_pa[i])
            if self.converged[i]:
                K = complex(self.K_model[i])
                pt.update(k_model_real_n_per_m=K.real, k_model_imag_n_per_m=K.imag,
                          stiffness_magnitude_n_per_mm=abs(K) / 1e3,
                          loss_angle_deg=math.degrees(math.atan2(K.imag, K.real)))
            else:
                pt["error"] = str(self.reason[i]) or "not converged"
            pts.append(pt)
        keys = self.keys
        return jsonable({
            "model": {"name": self.model.name, "file": self.start_model.path, "sha256": self.start_model.sha256},
            "data": self.data_source,
            "method": self.method,
            "settings": self.settings,
            "K0_n_per_m": self.K0,
            "K0_source": self.K0_source,
            "static_stiffness": self.static,
            "amplitudes_pp_mm": [a * 1e3 for a in self.rms],
            "success": self.success,
            "message": self.message,
            "iterations": self.iterations,
            "function_evaluations": self.nfev,
            "model_evaluations": self.n_model_evals,
            "batched_solver_calls": self.n_batches,
            "elapsed_s": self.elapsed_s,
            "cost": self.cost,
            "residual_std": self.residual_std,
            "rms_error": {amplitude_key(a): v for a, v in self.rms.items()},
            "rms_error_start": {amplitude_key(a): v for a, v in self.rms_start.items()},
            "min_pressure_pa": {amplitude_key(a): v for a, v in self.min_pressure_by_amplitude().items()},
            "pressure_datum": self.model.pressure_datum,
            "parameters": {k: {"value": p.value, "start": p.start, "stderr": p.stderr,
                               "relative_stderr": p.relative_stderr, "unit_of_file": p.unit,
                               "min": p.min, "max": p.max, "scaling": p.transform,
                               "at_bound": p.at_bound, "identifiable": p.identifiable, "held": p.held}
                           for k, p in self.parameters.items()},
            "held": self.held,
            "warnings": self.warnings,
            "priors": self.priors,
            "stages": self.stages,
            "correlation": {"keys": keys, "matrix": [[_finite_or_none(v) for v in row]
                                                     for row in self.correlation]},
            "singular_values_relative": self.singular_values,
            "non_identifiable": self.non_identifiable,
            "parameters_si": self.model.parameters.as_si(),
            "notes": self.notes,
            "points": pts,
        })


@dataclass
class PerAmplitudeFit:
    """Separate fits at each amplitude (quasi-linear models, paper section 4).

    Attributes
    ----------
    results : dict of float to FitResult
        Amplitude [m] -> its fit.
    elapsed_s : float
        Wall time of all fits [s].
    """

    results: dict
    elapsed_s: float

    @property
    def rms(self) -> dict:
        """Amplitude [m] -> RMS error of its own fit [-]."""
        return {a: r.rms.get(a) for a, r in self.results.items()}

    @property
    def success(self) -> bool:
        """Whether every per-amplitude fit succeeded."""
        return all(r.success for r in self.results.values())

    @property
    def method(self) -> str:
        """The evaluation method of the fits."""
        return next(iter(self.results.values())).method

    @property
    def model_name(self) -> str:
        """The fitted model's name."""
        return next(iter(self.results.values())).model.name

    def record(self) -> dict:
        """JSON-ready dictionary of all per-amplitude fits."""
        return jsonable({"per_amplitude": True, "model": self.model_name, "method": self.method,
                          "success": self.success, "elapsed_s": self.elapsed_s,
                          "rms_error": {amplitude_key(a): v for a, v in self.rms.items()},
                          "fits": {amplitude_key(a): r.record() for a, r in self.results.items()}})


def _finite_or_none(v):
    return float(v) if v is not None and np.isfinite(v) else None


def _uncertainty(J, r, u, scl: _Scaling, at_bound, rcond, rows):
    """Standard errors [SI], correlation, relative singular values, weak combinations, identifiable flags.

    The analysis runs in relative units ``d ln|x|`` for every parameter
    (whatever its fit scaling), so that singular values and combinations do
    not depend on the units; a parameter at 0 uses its scaled unit instead.
    Parameters held on a bound (``at_bound`` not None, or ``"held"``) are left
    out. ``rows`` (bool, one per residual) selects the residuals that carry
    information (converged points, the static term, priors).
    """
    n = u.size
    stderr: list[float | None] = [None] * n
    corr = np.full((n, n), np.nan)
    ident = np.ones(n, dtype=bool)
    act = [j for j in range(n) if at_bound[j] is None]
    combos: list[dict] = []
    rows = np.asarray(rows, dtype=bool)
    if not act:
        return stderr, corr, np.zeros(0), combos, ident
    x = scl.to_x(u)[act]
    dxdu = scl.dx_du(u)[act]
    rel_unit = x != 0
    # dx / d(coordinate of the analysis): x for ln|x|, dx/du where x = 0
    dxdc = np.where(rel_unit, np.abs(x), dxdu)
    Ja = J[rows][:, act] * (dxdc / dxdu)
    ra = r[rows]
    _, S, Vt = np.linalg.svd(Ja, full_matrices=False)
    smax = S[0] if S.size and S[0] > 0 else 1.0
    rel = S / smax
    keep = rel >= rcond
    dof = max(ra.size - int(np.sum(keep)), 1)
    s2 = float(ra @ ra) / dof
    s = math.sqrt(s2)
    weak = np.zeros(len(act), dtype=bool)
    for i in range(S.size):
        v = Vt[i] * np.sign(Vt[i][np.argmax(np.abs(Vt[i]))])
        sd_dir = s / S[i] if S[i] > 0 else np.inf
        if keep[i] and sd_dir <= 1.0:
            continue
        kind = "non-identifiable" if not keep[i] else "poorly determined"
        comp = {scl.keys[act[j]]: float(v[j]) for j in np.argsort(-np.abs(v)) if abs(v[j]) >= 0.05}
        terms = " ".join(f"{w:+.3f}*{'ln ' if rel_unit[act.index(scl.keys.index(k))] else 'u '}{k}"
                         for k, w in comp.items())
        combos.append({"kind": kind, "relative_singular_value": float(rel[i]),
                       "std_along_direction": _finite_or_none(sd_dir), "combination": comp,
                       "text": f"{terms} is {kind} (relative singular value {rel[i]:.2e})"})
        if not keep[i]:
            weak |= np.abs(v) >= 0.1
    Vk = Vt[keep].T
    cov_c = s2 * (Vk / S[keep] ** 2) @ Vk.T
    cov_x = cov_c * np.outer(dxdc, dxdc)
    sd = np.sqrt(np.clip(np.diag(cov_x), 0, None))
    for a, j in enumerate(act):
        if weak[a]:
            ident[j] = False
        else:
            stderr[j] = float(sd[a])
    for a, j in enumerate(act):
        for b, k in enumerate(act):
            if ident[j] and ident[k] and sd[a] > 0 and sd[b] > 0:
                corr[j, k] = cov_x[a, b] / (sd[a] * sd[b])
    return stderr, corr, rel, combos, ident

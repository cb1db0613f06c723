"""What a study returns: :class:`StudyResult`, built from the merged tables, and its xarray form."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..parameters import amplitude_key
from .merit import MERIT_UNITS
from .store import merit_columns

__all__ = ["StudyResult", "result_from_tables"]


@dataclass
class StudyResult:
    """The outcome of a study (``bushframe sweep``).

    Attributes
    ----------
    name : str
    keys : list of str
        Varied parameters.
    values : ndarray (V, D)
        Parameter values of every variant [SI].
    unit_points : ndarray (V, D)
        Their points of the unit hypercube (what the sensitivity analysis uses).
    amplitudes_m, frequencies_hz : ndarray (A,), (F,)
    named_hz : ndarray (N,)
        Frequencies of the named figures of merit [Hz].
    K : complex ndarray (V, A, F)
        Dynamic stiffness [N/m]; NaN where not converged.
    converged : bool ndarray (V, A, F)
    p_min_pa : ndarray (V, A, F)
        Lowest chamber pressure of each point [Pa].
    status, reason : object ndarray (V,)
        ``ok``, ``not_converged``, ``inadmissible``, ``error`` or ``lost``, and why.
    merits : dict of str to ndarray
        Figures of merit, ``(V, A)`` or ``(V, A, N)`` (:mod:`bushframe.design.merit`).
    sensitivity : list of dict
        Rows of sensitivity.csv.
    record : dict
        Settings, backend, timings, worker losses, tasks run and skipped.
    """

    name: str
    keys: list
    values: np.ndarray
    unit_points: np.ndarray
    amplitudes_m: np.ndarray
    frequencies_hz: np.ndarray
    named_hz: np.ndarray
    K: np.ndarray
    converged: np.ndarray
    p_min_pa: np.ndarray
    status: np.ndarray
    reason: np.ndarray
    merits: dict
    sensitivity: list = field(default_factory=list)
    record: dict = field(default_factory=dict)

    @property
    def n_variants(self) -> int:
        return self.values.shape[0]

    def failed(self) -> list[tuple[int, str, str]]:
        """``(variant, status, reason)`` of every variant that is not ``ok``."""
        return [(int(i), str(self.status[i]), str(self.reason[i])) for i in np.flatnonzero(self.status != "ok")]

    def merit_table(self) -> list[tuple[str, str, np.ndarray]]:
        """Flat figures of merit ``(column, merit, values (V,))`` as in variants.parquet."""
        return merit_columns(self.merits, self.amplitudes_m, self.named_hz)

    def to_xarray(self):
        """The study as an :class:`xarray.Dataset` with dimensions variant x amplitude x frequency.

        Data variables: ``K`` (complex, N/m), ``magnitude_n_per_mm``, ``loss_angle_deg``,
        ``converged``, ``min_pressure_pa``; the figures of merit over (variant, amplitude)
        and (variant, amplitude, named_frequency); the parameter values, ``status`` and
        ``reason`` over variant. Coordinates: ``amplitude_pp_m``, ``frequency_hz``,
        ``variant``, ``named_frequency_hz``.
        """
        import xarray as xr  # noqa: PLC0415

        dims3 = ("variant", "amplitude_pp_m", "frequency_hz")
        with np.errstate(all="ignore"):
            data = {"K": (dims3, self.K, {"units": "N/m"}),
                    "magnitude_n_per_mm": (dims3, np.abs(self.K) / 1e3, {"units": "N/mm"}),
                    "loss_angle_deg": (dims3, np.degrees(np.angle(self.K)), {"units": "deg"}),
                    "converged": (dims3, self.converged),
                    "min_pressure_pa": (dims3, self.p_min_pa, {"units": "Pa"})}
        for name, arr in self.merits.items():
            dims = ("variant", "amplitude_pp_m") + (("named_frequency_hz",) if arr.ndim == 3 else ())
            data[name] = (dims, arr, {"units": MERIT_UNITS.get(name, "")})
        for j, k in enumerate(self.keys):
            data[f"parameter:{k}"] = (("variant",), self.values[:, j])
        data["status"] = (("variant",), self.status.astype(str))
        data["reason"] = (("variant",), self.reason.astype(str))
        coords = {"variant": np.arange(self.n_variants), "amplitude_pp_m": self.amplitudes_m,
                  "frequency_hz": self.frequencies_hz, "named_frequency_hz": self.named_hz}
        return xr.Dataset(data, coords=coords, attrs={"study": self.name, "parameters": ", ".join(self.keys)})


def _column(table, name: str) -> np.ndarray:
    """A table column as a numpy array: floats with NaN for nulls, strings as objects (None for nulls)."""
    import pyarrow as pa  # noqa: PLC0415
    import pyarrow.compute as pc  # noqa: PLC0415

    col = table.column(name)
    if pa.types.is_string(col.type):
        return np.array(col.to_pylist(), dtype=object)
    if pa.types.is_floating(col.type):
        return pc.fill_null(col, float("nan")).to_numpy()
    return col.to_numpy()


def result_from_tables(name: str, keys, variants_obj, amplitudes_m, freqs, named_hz, points, variants,
                       merit_names) -> StudyResult:
    """A :class:`StudyResult` from the merged points and variants tables (missing variants: NaN, ``lost``)."""
    V, A, F = len(variants_obj), len(amplitudes_m), len(freqs)
    K = np.full((V, A, F), np.nan + 0j)
    conv = np.zeros((V, A, F), dtype=bool)
    pmin = np.full((V, A, F), np.nan)
    if points is not None and points.num_rows:
        v = points.column("variant").to_numpy()
        amps_mm = np.asarray(amplitudes_m) * 1e3
        order = np.argsort(amps_mm)
        a = order[np.searchsorted(amps_mm[order], points.column("amplitude_pp_mm").to_numpy())]
        f = np.searchsorted(freqs, points.column("frequency_hz").to_numpy())
        re, im = _column(points, "k_real_n_per_m"), _column(points, "k_imag_n_per_m")
        K[v, a, f] = re.astype(float) + 1j * im.astype(float)
        conv[v, a, f] = points.column("converged").to_numpy(zero_copy_only=False)
        pmin[v, a, f] = _column(points, "min_pressure_pa").astype(float)
    status = np.full(V, "lost", dtype=object)
    reason = np.full(V, "not computed", dtype=object)
    merits = {}
    if variants is not None and variants.num_rows:
        ids = variants.column("variant").to_numpy()
        status[ids] = _column(variants, "status")
        reason[ids] = [r or "" for r in _column(variants, "reason")]
        cols = set(variants.column_names)
        for m in merit_names:
            shape = (V, A, len(named_hz)) if m in ("k_n_per_mm", "ratio") else (V, A)
            arr = np.full(shape, np.nan)
            for ai, amp in enumerate(amplitudes_m):
                if len(shape) == 2:
                    col = f"{m}@{amplitude_key(amp)}"
                    if col in cols:
                        arr[ids, ai] = _column(variants, col).astype(float)
                    continue
                for j, fh in enumerate(named_hz):
                    col = f"{m}@{amplitude_key(amp)}@{fh:g}Hz"
                    if col in cols:
                        arr[ids, ai, j] = _column(variants, col).astype(float)
            merits[m] = arr
    return StudyResult(name, list(keys), variants_obj.values, variants_obj.unit, np.asarray(amplitudes_m),
                       np.asarray(freqs), np.asarray(named_hz), K, conv, pmin, status, reason, merits)

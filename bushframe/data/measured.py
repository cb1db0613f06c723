"""The measured data set (:class:`MeasuredData`) and its shared engineering CSV format (:func:`write_measured_csv`)."""
from __future__ import annotations

import csv
import io
import os
import tempfile
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from ..errors import InputError

__all__ = ["MeasuredData", "write_measured_csv", "ENGINEERING_COLUMNS"]

ENGINEERING_COLUMNS = ("amplitude_pp_mm", "frequency_hz", "stiffness_magnitude_n_per_mm",
                       "loss_angle_deg")
"""Header of the shared engineering CSV format."""

_REL_TOL = 1e-9


@dataclass(frozen=True, eq=False)
class MeasuredData:
    """Measured dynamic stiffness points, in SI.

    Parameters
    ----------
    amplitude_pp_m : ndarray
        Peak-to-peak displacement amplitude of each point [m].
    frequency_hz : ndarray
        Excitation frequency of each point [Hz].
    K : ndarray of complex
        Dynamic stiffness ``|K| exp(i phi)`` [N/m].
    K0 : float or None
        Static stiffness used to normalise error norms [N/m].
    source : str
        Where the data came from (file name).
    skipped : int
        Rows skipped as not converged when loading [-].
    provenance : str or None
        Free text on how the data were obtained.
    """

    amplitude_pp_m: np.ndarray
    frequency_hz: np.ndarray
    K: np.ndarray
    K0: float | None = None
    source: str = ""
    skipped: int = 0
    provenance: str | None = None

    def __post_init__(self) -> None:
        arrays = {"amplitude_pp_m": np.array(self.amplitude_pp_m, dtype=float),
                  "frequency_hz": np.array(self.frequency_hz, dtype=float),
                  "K": np.array(self.K, dtype=complex)}
        shapes = {a.shape for a in arrays.values()}
        if len(shapes) != 1 or len(next(iter(shapes))) != 1:
            raise ValueError("amplitude_pp_m, frequency_hz and K must be 1-D arrays of one length")
        for name, array in arrays.items():
            array.setflags(write=False)
            object.__setattr__(self, name, array)
        if self.K0 is not None:
            object.__setattr__(self, "K0", float(self.K0))

    def __len__(self) -> int:
        return self.frequency_hz.size

    def amplitudes(self) -> np.ndarray:
        """Sorted distinct amplitudes (within 1e-9 relative) [m]."""
        distinct: list[float] = []
        for a in np.unique(self.amplitude_pp_m):
            if not distinct or a - distinct[-1] > _REL_TOL * abs(a):
                distinct.append(float(a))
        return np.array(distinct)

    def at_amplitude(self, a_m: float) -> MeasuredData:
        """The points at amplitude ``a_m`` [m] (1e-9 relative), sorted by frequency.

        Raises
        ------
        InputError
            If no point has that amplitude (the hint lists those present).
        """
        idx = np.flatnonzero(np.abs(self.amplitude_pp_m - a_m) <= _REL_TOL * abs(a_m))
        if idx.size == 0:
            present = ", ".join(f"{a * 1e3:g}" for a in self.amplitudes())
            raise InputError(f"no measured points at amplitude {a_m * 1e3:g} mm",
                             file=self.source or None, hint=f"amplitudes present: {present} mm")
        idx = idx[np.argsort(self.frequency_hz[idx], kind="stable")]
        return replace(self, amplitude_pp_m=self.amplitude_pp_m[idx],
                       frequency_hz=self.frequency_hz[idx], K=self.K[idx])

    @property
    def magnitude_n_per_mm(self) -> np.ndarray:
        """``|K|`` [N/mm]."""
        return np.abs(self.K) / 1e3

    @property
    def loss_angle_deg(self) -> np.ndarray:
        """Loss angle ``arg K`` [deg]."""
        return np.degrees(np.angle(self.K))


def write_measured_csv(path: str | os.PathLike, data: MeasuredData, *,
                       k0_comment: bool = True) -> None:
    """Write ``data`` in the shared engineering CSV format, atomically.

    Parameters
    ----------
    path : str or os.PathLike
        Output file; written to a temporary file in the same directory and
        then renamed over ``path``.
    data : MeasuredData
        The points, written in their order with 12 significant digits.
    k0_comment : bool
        Write a leading ``# K0: <value> N/m`` line when ``data.K0`` is set
        (read back by :func:`load_measured`).
    """
    buffer = io.StringIO()
    if k0_comment and data.K0 is not None:
        buffer.write(f"# K0: {data.K0:.12g} N/m\n")
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(ENGINEERING_COLUMNS)
    for a, f, m, phi in zip(data.amplitude_pp_m / 1e-3, data.frequency_hz,
                            data.magnitude_n_per_mm, data.loss_angle_deg):
        writer.writerow([f"{v:.12g}" for v in (a, f, m, phi)])
    target = Path(path)
    try:
        mode = target.stat().st_mode & 0o777 if target.exists() else 0o644
        fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp",
                                   dir=target.parent)
    except OSError as exc:
        raise InputError(f"cannot write file: {exc.strerror or exc}", file=str(target)) from None
    try:
        with os.fdopen(fd, "w", encoding="utf-8", newline="") as fh:
            fh.write(buffer.getvalue())
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, mode)
        os.replace(tmp, target)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise

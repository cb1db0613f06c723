"""The data-file options the commands that read measured data share (``fit``, ``study``, ``plot``, ``run --data``).

``--columns``, ``--sheet``, ``--amplitude`` (``--data-amplitude``) and
``--k0`` are declared once here (:func:`columns_option` ...) and passed to
:func:`bushframe.data.load_measured` by :func:`load_data`. :func:`k0_origin`
says which static stiffness normalises an RMS error and where it came from.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import typer

__all__ = ["DataOptions", "columns_option", "sheet_option", "amplitude_option", "k0_option", "load_data",
           "k0_origin", "rms_against", "K0_PLACES"]

#: Where a K0 may be given, for messages.
K0_PLACES = "--k0, a '# K0: ...' line above the table or K0: in the <name>.meta.yaml sidecar"


def columns_option():
    """``--columns KEY=HEADER,...``."""
    return typer.Option(None, "--columns", help="map data columns whose headers are not recognised: "
                                                "KEY=HEADER pairs, keys frequency, amplitude (amplitude_pp, "
                                                "amplitude_peak), magnitude, angle, storage, loss; e.g. "
                                                "\"frequency=Freq [Hz],amplitude_pp=Stroke [mm]\"")


def sheet_option():
    """``--sheet NAME``."""
    return typer.Option(None, "--sheet", help="worksheet of an .xlsx data file (default: the first)")


def amplitude_option(*names: str):
    """``--amplitude 0.5mm`` (the peak-to-peak amplitude of a data file without an amplitude column)."""
    return typer.Option(None, *(names or ("--amplitude", "--data-amplitude")),
                        help="peak-to-peak amplitude of a data file that has no amplitude column, with "
                             "its unit, e.g. 0.5mm")


def k0_option(default_text: str):
    """``--k0 '1200 N/mm'``; ``default_text`` says what is used without it."""
    return typer.Option(None, "--k0", help=f"static stiffness K0 that normalises the RMS error, e.g. '1200 N/mm' "
                                           f"(default: the data file's, {default_text})")


@dataclass(frozen=True)
class DataOptions:
    """The data-file options of one command.

    Parameters
    ----------
    columns : str or None
        ``--columns``.
    sheet : str or None
        ``--sheet``.
    amplitude : str or None
        ``--amplitude`` (peak-to-peak, with a unit; a bare number is in m).
    k0 : str or None
        ``--k0`` (a stiffness with a unit; a bare number is in N/m).
    """

    columns: Optional[str] = None
    sheet: Optional[str] = None
    amplitude: Optional[str] = None
    k0: Optional[str] = None


def load_data(path, opts: DataOptions, *, use_k0: bool = True):
    """The measured data at ``path`` read with ``opts`` (``--k0`` applied unless ``use_k0`` is false)."""
    from .data import load_measured  # noqa: PLC0415

    return load_measured(path, columns=opts.columns, sheet=opts.sheet, amplitude=opts.amplitude,
                         K0=opts.k0 if use_k0 else None)


def k0_origin(measured, opts: DataOptions, K0_used: float, fallback: str) -> str:
    """``"K0 = 1.2e+06 N/m (from the data file)"``: the K0 that normalises the RMS error and its origin.

    Parameters
    ----------
    measured : MeasuredData
        The data as loaded (its ``K0`` is the file's or ``--k0``).
    opts : DataOptions
    K0_used : float
        The value used [N/m].
    fallback : str
        What was used when no K0 was given anywhere (``"the start model's K(0)"``).
    """
    if opts.k0 is not None:
        where = "--k0"
    elif measured is not None and measured.K0 is not None:
        where = "the data file"
    else:
        where = f"{fallback}; no K0 was given ({K0_PLACES})"
    return f"K0 = {K0_used:.6g} N/m ({where})"


def rms_against(curves, measured, K0: float) -> dict[float, tuple[float, int]]:
    """Eq. (13) RMS error of ``curves`` against ``measured`` at their common points, per amplitude.

    Parameters
    ----------
    curves : Curves or SweepResult
        Anything with ``amplitude_pp_m`` [m], ``frequency_hz`` [Hz] and ``K`` [N/m].
    measured : MeasuredData
    K0 : float
        Static stiffness [N/m].

    Returns
    -------
    dict
        Amplitude [m] -> (RMS error [-], number of common points); amplitudes
        without a common point are left out.
    """
    import numpy as np  # noqa: PLC0415

    out = {}
    for a in measured.amplitudes():
        sel_m = np.flatnonzero(np.isclose(measured.amplitude_pp_m, a, rtol=1e-9, atol=0))
        sel_c = np.flatnonzero(np.isclose(curves.amplitude_pp_m, a, rtol=1e-9, atol=0))
        if not sel_c.size:
            continue
        f_c = np.asarray(curves.frequency_hz)[sel_c]
        match = np.isclose(measured.frequency_hz[sel_m][:, None], f_c[None, :], rtol=1e-9, atol=0)
        has = match.any(axis=1)
        if not has.any():
            continue
        K_c = np.asarray(curves.K)[sel_c][match.argmax(axis=1)[has]]
        diff = K_c - measured.K[sel_m][has]
        out[float(a)] = (float(np.sqrt(np.mean(np.abs(diff) ** 2)) / K0), int(has.sum()))
    return out

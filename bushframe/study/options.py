"""What a study is given (:class:`StudyOptions`, the model files), carries while it runs
(:class:`StudyRun`) and returns (:class:`StudyResult`)."""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from ..errors import InputError
from ..fit.options import FitOptions
from ..output import atomic_write

__all__ = ["MODEL_NAMES", "TABLE2_ORDER", "TABLE2_UNITS", "StudyOptions", "StudyResult", "StudyRun",
           "find_models_dir"]

MODEL_NAMES = ("I", "II", "III", "IV-0", "IV-1", "IV-2")

#: Parameter order of the paper's Table 2.
TABLE2_ORDER = ("A_x", "k_c", "eta_c", "alpha_c", "k_r", "eta_r", "alpha_r", "I_i", "R_i", "A_c")
#: Units shown in Table 2.
TABLE2_UNITS = {"A_x": "m^2", "k_c": "N/m", "eta_c": "N s^a/m", "alpha_c": "-", "k_r": "N/m",
                "eta_r": "N s^a/m", "alpha_r": "-", "I_i": "kg/m^4", "R_i": "N s/m^5", "A_c": "m^2"}

@dataclass
class StudyOptions:
    """Sizes of the study (``quick()`` gives a smoke-test run).

    Attributes
    ----------
    freq_stride : int
        Use every ``freq_stride``-th measured frequency per amplitude [-].
    linear_max_nfev, nonlinear_max_nfev : int or None
        Residual evaluations per fit (None: the fitter's default).
    points_per_period, tolerance : int, float
        RK4/GL settings of the nonlinear fits and sensitivity sweeps (rk4gl only).
    trace_points_per_period : int
        ``N_h`` of the time traces (Figs. 5, 10).
    sensitivity_freqs : ndarray
        Frequencies of Figs. 6-9 [Hz].
    hold_linear : tuple of str
        Parameters held in the per-amplitude fits of I and II (see the module docstring).
    nonlinear_vary : dict of str to list, optional
        Free parameters per nonlinear model (default: the model files' ``vary`` flags).
    final_jacobian : {"central", "last"}
        Jacobian of the uncertainty analysis of the nonlinear fits (see :func:`bushframe.fit.fit`).
    fit_options : FitOptions
        Options of every fit (starts, static datum, identifiability; :class:`bushframe.fit.FitOptions`).
    cross_validate : bool
        Cross-validate III, IV-1 and IV-2 across amplitudes (beside Table 4).
    cv_max_nfev : int or None
        Residual evaluations of each cross-validation fold.
    cv_workers : int
        Folds fitted in parallel worker processes (default 2: the folds are independent).
    """

    freq_stride: int = 1
    linear_max_nfev: int | None = None
    nonlinear_max_nfev: int | None = 100
    points_per_period: int = 64
    tolerance: float = 1e-5
    trace_points_per_period: int = 256
    sensitivity_freqs: np.ndarray = field(default_factory=lambda: np.arange(1.0, 51.0))
    hold_linear: tuple = ("I_i",)
    nonlinear_vary: dict | None = None
    final_jacobian: str = "central"
    fit_options: FitOptions = field(default_factory=FitOptions)
    cross_validate: bool = True
    cv_max_nfev: int | None = 30
    cv_workers: int = 2

    @classmethod
    def quick(cls) -> "StudyOptions":
        """Every 5th frequency, 3 nonlinear residual evaluations, coarse time steps."""
        return cls(freq_stride=5, linear_max_nfev=200, nonlinear_max_nfev=3, points_per_period=32,
                   tolerance=1e-4, trace_points_per_period=64,
                   sensitivity_freqs=np.array([2.0, 8.0, 12.0, 16.0, 25.0, 40.0]), final_jacobian="last",
                   fit_options=FitOptions(n_starts=2, short_nfev=2), cv_max_nfev=2)


@dataclass
class StudyResult:
    """What :func:`run_study` produced.

    Attributes
    ----------
    report : Path
        ``report.md``.
    elapsed_s : float
        Wall time of the whole study up to writing the report [s] (the figure in report.md).
    rms : dict of str to dict
        Model name -> amplitude [m] -> RMS error (eq. 13) [-].
    checks : dict of str to bool
        ``II < I``, ``IV-1 < III``, ``IV-2 <= IV-1`` at every amplitude.
    fits : dict
        Model name -> FitResult or PerAmplitudeFit.
    timings : dict of str to float
        Wall time per step [s].
    figures : dict of str to Path
    method : str
        Evaluation of the nonlinear models.
    cv : dict of str to CrossValidation
        Model name -> its cross-validation across amplitudes (III, IV-1, IV-2; empty when not asked).
    """

    report: Path
    elapsed_s: float
    rms: dict
    checks: dict
    fits: dict
    timings: dict
    figures: dict
    method: str
    cv: dict = field(default_factory=dict)


@dataclass
class StudyRun:
    """One study while it runs: its inputs and what its steps have produced so far.

    Attributes
    ----------
    out : Path
        Output folder.
    opts : StudyOptions
    quick : bool
        The study was asked for as a smoke run (said in the report).
    measured : MeasuredData
        The data set as loaded.
    data : MeasuredData
        The frequencies the study uses (``measured`` thinned by ``opts.freq_stride``).
    models_dir : Path
        Folder of the model files.
    models : dict of str to Model
        Model name -> the model as read from its file.
    method : {"hb", "rk4gl"}
        Evaluation of the nonlinear models.
    settings
        Solver settings of ``method``.
    log : callable
        Progress messages.
    fits : dict
        Model name -> FitResult (joint fits) or PerAmplitudeFit (I, II).
    rms : dict of str to dict
        Model name -> amplitude [m] -> RMS error (eq. 13) [-].
    timings : dict of str to float
        Step -> wall time [s], in the order of the report's run-time table.
    figures : dict of str to Path
        ``"fig3"`` ... -> the PNG written.
    iv0_deviation : float or None
        Largest ``|K_IV-0 - K_III| / |K_III|`` with III's parameters.
    harmonics : ndarray or None
        ``|F_k| / |F_1|``, k = 2..5, of ``F_T`` of IV-1 at 8 Hz, 2.0 mm.
    sensitivity_notes : list of str
        Remarks on Figs. 6-9 (clipped values, points left out).
    cv : dict of str to CrossValidation
        Model name -> cross-validation across amplitudes.
    """

    out: Path
    opts: StudyOptions
    quick: bool
    measured: object
    data: object
    models_dir: Path
    models: dict
    method: str
    settings: object
    log: Callable[[str], None]
    fits: dict = field(default_factory=dict)
    rms: dict = field(default_factory=dict)
    timings: dict = field(default_factory=dict)
    figures: dict = field(default_factory=dict)
    iv0_deviation: float | None = None
    harmonics: np.ndarray | None = None
    sensitivity_notes: list = field(default_factory=list)
    cv: dict = field(default_factory=dict)

    @property
    def K0(self) -> float:
        """Static stiffness of the data set [N/m]."""
        return float(self.measured.K0)

    def save_figure(self, key: str, file_name: str, png: bytes) -> None:
        """Write a PNG into the output folder and record it as figure ``key``."""
        path = self.out / file_name
        atomic_write(path, png)
        self.figures[key] = path


def find_models_dir(models_dir: str | Path | None = None) -> Path:
    """Folder holding the model files I.yaml ... IV-2.yaml (default: the shipped ``model_defs``).

    The default is bushframe's own installed model folder
    (:func:`bushframe.resources.builtin_models_dir`, read through
    ``importlib.resources``), so the study runs from an installed wheel in
    any folder.
    """
    from ..resources import builtin_models_dir  # noqa: PLC0415

    folder = Path(models_dir) if models_dir else builtin_models_dir()
    missing = [n for n in MODEL_NAMES if not (folder / f"{n}.yaml").is_file()]
    if missing:
        raise InputError(f"no model files {', '.join(m + '.yaml' for m in missing)} in {folder}",
                         file=str(folder), hint="give --models DIR with I.yaml, II.yaml, III.yaml, IV-0.yaml, "
                                                "IV-1.yaml and IV-2.yaml")
    return folder

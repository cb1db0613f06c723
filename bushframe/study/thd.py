"""The study's THD figure: harmonic distortion of F_T against frequency per amplitude, fitted IV-1 and IV-2.

The paper leaves the superharmonics to future work; the nonlinear models
compute them. The fitted models are swept over the study's frequencies with
the study's method (hb or rk4gl, through the solver contract) and the THD of
:mod:`bushframe.harmonics` (harmonics 2 to 5 of F_T) is drawn per amplitude.
The figure is drawn after the fits and changes none of the study's numbers.
"""
from __future__ import annotations

import time

import numpy as np

from ..harmonics import distortion
from ..sweep import run as sweep
from .figures import save
from .options import StudyRun

__all__ = ["thd_figure", "thd_section", "THD_MODELS", "FIGURE_KEY"]

#: The models of the figure (one panel each).
THD_MODELS = ("IV-1", "IV-2")
#: Key of the figure in :attr:`StudyRun.figures`.
FIGURE_KEY = "fig_thd"


def _figure(curves: dict, method: str):
    """One panel per model: THD [%] against frequency [Hz], one line per amplitude."""
    from .figures import _plt  # noqa: PLC0415

    plt = _plt()
    fig, axes = plt.subplots(1, len(curves), figsize=(5.6 * len(curves), 4.2), squeeze=False, sharey=True)
    for ax, (name, by_amp) in zip(axes[0], curves.items()):
        for a, (f, thd) in by_amp.items():
            ax.plot(f, thd, "o-", ms=3, lw=1.3, label=f"{a * 1e3:g} mm")
        ax.set_title(f"fitted model {name} ({method})")
        ax.set_xlabel("frequency [Hz]")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8, title="peak-to-peak")
    axes[0, 0].set_ylabel("THD of F_T, harmonics 2-5 [%]")
    fig.suptitle("Harmonic distortion of the transmitted force of the fitted nonlinear models")
    fig.tight_layout()
    return fig


def thd_figure(run: StudyRun) -> None:
    """Sweep the fitted IV-1 and IV-2 over the study's grid, draw the THD figure, record its time."""
    t0 = time.perf_counter()
    run.log("THD of the fitted IV-1 and IV-2 ...")
    amps, freqs = run.data.amplitudes(), np.unique(run.data.frequency_hz)
    curves = {}
    for name in THD_MODELS:
        res = sweep(run.fits[name].model, amps, freqs, run.method, run.settings)
        dist = distortion(res)
        thd = np.full(len(res.K), np.nan) if dist is None else dist["thd_percent"]
        curves[name] = {float(a): (res.frequency_hz[sel], thd[sel])
                        for a in amps for sel in [np.isclose(res.amplitude_pp_m, a, rtol=1e-9, atol=0)]}
    save(run, FIGURE_KEY, "fig17_thd_IV-1_IV-2.png", _figure(curves, run.method))
    run.thd_curves = curves
    run.timings[f"THD figure, IV-1 and IV-2 ({run.method} sweeps)"] = time.perf_counter() - t0


def thd_section(run: StudyRun) -> list[str]:
    """The report's lines on the THD figure (nothing when it was not drawn)."""
    if FIGURE_KEY not in run.figures:
        return []
    L = ["## Harmonic distortion of the fitted nonlinear models\n",
         "THD = sqrt(sum_k |F_k|^2) / |F_1| over the harmonics k = 2..5 of the transmitted force F_T "
         "(stiffness.csv's `thd_percent`), of the fitted IV-1 and IV-2 at the study's frequencies.\n"]
    for name, by_amp in run.thd_curves.items():
        parts = []
        for a, (f, thd) in by_amp.items():
            if np.isfinite(thd).any():
                i = int(np.nanargmax(thd))
                parts.append(f"{a * 1e3:g} mm {thd[i]:.2f} % at {f[i]:g} Hz")
        if parts:
            L.append(f"- {name}, largest THD: " + "; ".join(parts))
    L.append(f"\n![THD of F_T]({run.figures[FIGURE_KEY].name})\n")
    return L

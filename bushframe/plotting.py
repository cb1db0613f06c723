"""Plots of dynamic stiffness spectra (matplotlib, Agg backend)."""
from __future__ import annotations

import io

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

__all__ = ["stiffness_figure", "stiffness_figure_png"]


def stiffness_figure(res, data=None, title: str | None = None):
    """Magnitude [N/mm] and loss angle [deg] against frequency [Hz], one curve per amplitude.

    Parameters
    ----------
    res : SweepResult
    data : MeasuredData, optional
        Measured points to overlay (crosses, same colour per amplitude).
    """
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(7.5, 7), sharex=True)
    amps = np.unique(res.amplitude_pp_m)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for j, a in enumerate(amps):
        c = colors[j % len(colors)]
        sel = res.at_amplitude(a)
        f = res.frequency_hz[sel]
        order = np.argsort(f)
        K = res.K[sel][order]
        ax1.plot(f[order], np.abs(K) / 1e3, "-", color=c, label=f"{res.model}, {a * 1e3:g} mm")
        ax2.plot(f[order], np.degrees(np.angle(K)), "-", color=c)
        if data is not None:
            sel_d = np.isclose(data.amplitude_pp_m, a, rtol=1e-9)
            if np.any(sel_d):
                ax1.plot(data.frequency_hz[sel_d], np.abs(data.K[sel_d]) / 1e3, "x", color=c, ms=4,
                         label=f"measured, {a * 1e3:g} mm")
                ax2.plot(data.frequency_hz[sel_d], np.degrees(np.angle(data.K[sel_d])), "x", color=c, ms=4)
    ax1.set_ylabel("|K| [N/mm]")
    ax2.set_ylabel("loss angle [deg]")
    ax2.set_xlabel("frequency [Hz]")
    ax1.grid(True, alpha=0.3)
    ax2.grid(True, alpha=0.3)
    ax1.legend(fontsize=8, ncol=2)
    ax1.set_title(title or f"Dynamic stiffness of model {res.model} ({res.method})")
    fig.tight_layout()
    return fig


def stiffness_figure_png(res, data=None, title: str | None = None) -> bytes:
    """:func:`stiffness_figure` rendered to PNG bytes."""
    fig = stiffness_figure(res, data, title)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    return buf.getvalue()

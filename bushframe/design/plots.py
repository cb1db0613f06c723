"""Figures of a study: the envelope of the variants' spectra and the ranking of the sensitivities."""
from __future__ import annotations

import io

import numpy as np

__all__ = ["envelope_png", "sensitivity_png"]


def _figure(*args, **kw):
    import matplotlib  # noqa: PLC0415

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt  # noqa: PLC0415

    return plt, plt.subplots(*args, **kw)


def _png(plt, fig) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=120)
    plt.close(fig)
    return buf.getvalue()


def envelope_png(res) -> bytes:
    """|K| and loss angle against frequency per amplitude: min-max band, 5-95 % band, median (converged points)."""
    plt, (fig, axes) = _figure(2, 1, figsize=(8, 7), sharex=True)
    f = res.frequencies_hz
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    with np.errstate(all="ignore"):
        quantities = (np.where(res.converged, np.abs(res.K) / 1e3, np.nan),
                      np.where(res.converged, np.degrees(np.angle(res.K)), np.nan))
    for ax, q, label in zip(axes, quantities, ("|K| [N/mm]", "loss angle [deg]")):
        for a, amp in enumerate(res.amplitudes_m):
            y = q[:, a, :]
            if not np.isfinite(y).any():
                continue
            c = colours[a % len(colours)]
            import warnings  # noqa: PLC0415

            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)
                lo, p5, med, p95, hi = (np.nanmin(y, 0), np.nanpercentile(y, 5, 0), np.nanmedian(y, 0),
                                        np.nanpercentile(y, 95, 0), np.nanmax(y, 0))
            ax.fill_between(f, lo, hi, color=c, alpha=0.15, lw=0)
            ax.fill_between(f, p5, p95, color=c, alpha=0.35, lw=0)
            ax.plot(f, med, color=c, lw=1.5, label=f"{amp * 1e3:g} mm")
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
    if axes[0].get_legend_handles_labels()[0]:
        axes[0].legend(title="amplitude (median; 5-95 %, min-max)", fontsize=8)
    axes[1].set_xlabel("frequency [Hz]")
    ok = int(np.sum(res.status == "ok"))
    axes[0].set_title(f"{res.name}: {res.n_variants} variants ({ok} ok)")
    fig.tight_layout()
    return _png(plt, fig)


def _ranking_index(rows: list) -> tuple[str, str]:
    """The index the ranking shows: ST (sobol), mu_star (morris) or S1 (rbd-fast)."""
    methods = {r["method"] for r in rows}
    if "sobol" in methods:
        return "ST", "total Sobol index ST"
    if "morris" in methods:
        return "mu_star", "Morris mu* / max over parameters"
    return "S1", "first-order index S1 (RBD-FAST)"


def sensitivity_png(res) -> bytes | None:
    """Heat map of the sensitivity of every figure of merit (rows) to every parameter (columns); None if none."""
    rows = [r for r in res.sensitivity if not r["note"]]
    if not rows:
        return None
    index, title = _ranking_index(rows)
    merits = list(dict.fromkeys(r["merit"] for r in rows if r["index"] == index))
    M = np.full((len(merits), len(res.keys)), np.nan)
    for r in rows:
        if r["index"] == index and r["parameter"] in res.keys:
            M[merits.index(r["merit"]), res.keys.index(r["parameter"])] = r["value"]
    if index == "mu_star":
        with np.errstate(all="ignore"):
            M = M / np.nanmax(np.abs(M), axis=1, keepdims=True)
    plt, (fig, ax) = _figure(figsize=(1.6 + 1.2 * len(res.keys), 1.2 + 0.28 * len(merits)))
    im = ax.imshow(np.clip(M, 0, 1), aspect="auto", cmap="viridis", vmin=0, vmax=1)
    ax.set_xticks(range(len(res.keys)), res.keys)
    ax.set_yticks(range(len(merits)), merits, fontsize=7)
    for i in range(M.shape[0]):
        for j in range(M.shape[1]):
            if np.isfinite(M[i, j]):
                ax.text(j, i, f"{M[i, j]:.2f}", ha="center", va="center", fontsize=6,
                        color="white" if M[i, j] < 0.6 else "black")
    fig.colorbar(im, ax=ax, shrink=0.6)
    ax.set_title(f"{res.name}: {title}", fontsize=9)
    fig.tight_layout()
    return _png(plt, fig)

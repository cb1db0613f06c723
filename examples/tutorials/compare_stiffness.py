#!/usr/bin/env python
"""Compare two stiffness.csv files point by point (tutorial helper).

    python examples/tutorials/compare_stiffness.py A/stiffness.csv B/stiffness.csv [--freqs 5,12,30] [--plot out.png]

Prints, for every (amplitude, frequency) point present in both files, |K|
and the loss angle of each and the relative change of |K| from A to B.
"""
from __future__ import annotations

import argparse
import sys

import numpy as np

from bushframe.data import load_measured


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("a", help="reference stiffness.csv")
    ap.add_argument("b", help="variant stiffness.csv")
    ap.add_argument("--freqs", help="only these frequencies [Hz], comma list")
    ap.add_argument("--plot", help="write a comparison figure (PNG) here")
    args = ap.parse_args(argv)
    A, B = load_measured(args.a), load_measured(args.b)
    name_a, name_b = _model_name(args.a), _model_name(args.b)
    keep = None if not args.freqs else {float(f) for f in args.freqs.split(",")}
    index = {(round(a * 1e6, 6), round(f, 9)): k for a, f, k in zip(A.amplitude_pp_m, A.frequency_hz, A.K)}
    print(f"{'x_a [mm]':>8} {'f [Hz]':>7} | {name_a + ' |K|':>16} {'phi':>6} | {name_b + ' |K|':>22} {'phi':>6} | {'d|K|':>7}")
    n = 0
    for a, f, kb in zip(B.amplitude_pp_m, B.frequency_hz, B.K):
        ka = index.get((round(a * 1e6, 6), round(f, 9)))
        if ka is None or (keep is not None and f not in keep):
            continue
        n += 1
        print(f"{a * 1e3:8.2g} {f:7.3g} | {abs(ka) / 1e3:11.1f} N/mm {np.degrees(np.angle(ka)):6.1f} | "
              f"{abs(kb) / 1e3:17.1f} N/mm {np.degrees(np.angle(kb)):6.1f} | {abs(kb) / abs(ka) - 1:+7.1%}")
    if n == 0:
        print("no common points", file=sys.stderr)
        return 1
    if args.plot:
        _plot(A, B, name_a, name_b, args.plot)
        print(f"wrote {args.plot}")
    return 0


def _model_name(path: str) -> str:
    with open(path, encoding="utf-8") as fh:
        fh.readline()
        return fh.readline().split(",", 1)[0] or path


def _plot(A, B, name_a, name_b, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax1, ax2) = plt.subplots(2, 1, sharex=True, figsize=(7, 6))
    for data, name, style in ((A, name_a, "-"), (B, name_b, "--")):
        for amp in data.amplitudes():
            d = data.at_amplitude(amp)
            label = f"{name}, {amp * 1e3:g} mm"
            ax1.plot(d.frequency_hz, d.magnitude_n_per_mm, style, marker=".", label=label)
            ax2.plot(d.frequency_hz, d.loss_angle_deg, style, marker=".", label=label)
    ax1.set_ylabel("|K| [N/mm]")
    ax2.set_ylabel("loss angle [deg]")
    ax2.set_xlabel("frequency [Hz]")
    ax1.legend(fontsize=8)
    for ax in (ax1, ax2):
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=90)


if __name__ == "__main__":
    sys.exit(main())

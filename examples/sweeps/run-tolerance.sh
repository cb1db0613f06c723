#!/usr/bin/env bash
# The tolerance study of the design-study tutorial (docs/tutorials/design-study.md).
# Usage: OUT=out bash examples/sweeps/run-tolerance.sh     (about a minute on 2 cores)
set -euo pipefail
OUT=${OUT:-out}

# 96 variants of IV-1 (k_r, I_i, eta_c +-10 %, A_x +-5 %) x 4 amplitudes x 26 frequencies, 2 worker processes
bushframe sweep examples/sweeps/tolerance-IV-1.yaml --out "$OUT/tolerance-IV-1" --jobs 2

# the same study on a local Dask cluster gives the same numbers:
#   bushframe sweep examples/sweeps/tolerance-IV-1.yaml --out "$OUT/tolerance-dask" --scheduler local --jobs 2

# which parameter drives each figure of merit (total Sobol index ST, with its 95 % confidence half-width)
python - "$OUT/tolerance-IV-1" <<'PY'
import csv, sys
rows = [r for r in csv.DictReader(open(f"{sys.argv[1]}/sensitivity.csv")) if r["index"] == "ST"]
for merit in ("loss_peak_deg@0.1mm", "loss_peak_hz@0.1mm", "notch_n_per_mm@0.1mm", "k_n_per_mm@2mm@40Hz"):
    top = sorted((r for r in rows if r["merit"] == merit), key=lambda r: -float(r["value"] or 0))
    print(merit + ": " + ", ".join(f"{r['parameter']} {float(r['value']):.2f} +- {float(r['conf']):.2f}"
                                   for r in top))
PY

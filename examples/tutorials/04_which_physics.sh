#!/usr/bin/env bash
# Tutorial 4: which physics does my bushing have? Rank candidate models by cross-validated error.
# Run from the repository root:   bash examples/tutorials/04_which_physics.sh
# QUICK=1 compares only IV-1 and the linear-track variant (half the time).
set -euo pipefail
OUT=${OUT:-out/tutorial-which-physics}
DATA=${DATA:-examples/data/measured_dynamic_stiffness.csv}
mkdir -p "$OUT"

# 1. a variant says only what differs from its base; --resolved shows the whole model it means
bushframe validate examples/variants/IV-2-linear-track.yaml
bushframe validate examples/variants/IV-2-linear-track.yaml --resolved > "$OUT/IV-2-linear-track.full.yaml"
bushframe validate "$OUT/IV-2-linear-track.full.yaml"

# 2. fit every candidate, predict each amplitude from a fit to the others, rank
if [ "${QUICK:-0}" = 1 ]; then
    CANDIDATES=(IV-1 examples/variants/IV-2-linear-track.yaml)
else
    CANDIDATES=(IV-1 IV-2 examples/variants/IV-2-linear-track.yaml examples/variants/IV-2-dual-track.yaml)
fi
bushframe compare "${CANDIDATES[@]}" --data "$DATA" --out "$OUT/compare" --jobs 2

# 3. the ranking as a table
python - "$OUT/compare/ranking.csv" <<'PY'
import csv, sys
for row in csv.DictReader(open(sys.argv[1], newline="")):
    print(f"{row['rank']}. {row['model']:<20} cross-validated {row['cv_rms_percent']:>6} %   "
          f"fit {row['fit_rms_percent']:>6} %   {row['n_free']:>2} free   AIC {float(row['aic']):9.1f}")
PY

#!/usr/bin/env bash
# Tutorial 3: fit a model to measured dynamic stiffness.
# Run from the repository root:   bash examples/tutorials/03_fit.sh
# NONLINEAR=1 also fits the nonlinear model IV-1 (about 15 s more, harmonic balance).
set -euo pipefail
OUT=${OUT:-out/tutorial-fit}
DATA=${DATA:-examples/data/measured_dynamic_stiffness.csv}

# 1. the data against the nominal (unfitted) model
bushframe run model_defs/II.yaml --amplitudes 0.1,0.5,1.0,2.0 --data "$DATA" --out "$OUT/nominal" --quiet

# 2. quasi-linear model II, one parameter set per amplitude (the paper's section 4)
bushframe fit model_defs/II.yaml --data "$DATA" --per-amplitude --out "$OUT/II"
python - "$OUT/II/fit.json" <<'PY'
import json, sys
fit = json.load(open(sys.argv[1]))
for amp, eps in fit["rms_error"].items():
    print(f"model II at {amp}: RMS error (eq. 13) {100 * eps:.2f} %")
PY

# 3. a fitted model is a model file like any other
bushframe run "$OUT/II/fitted-0.1mm.yaml" --amplitudes 0.1 --data "$DATA" --out "$OUT/II-0.1mm" --quiet

# 4. optional: one parameter set for all amplitudes of the nonlinear model IV-1
#    (four free parameters, two amplitudes; drop --vary and --amplitudes for the full fit, about 25 s,
#    and add --cross-validate to predict each amplitude from a fit to the others)
if [ "${NONLINEAR:-0}" = 1 ]; then
    bushframe fit model_defs/IV-1.yaml --data "$DATA" --vary k_r,eta_c,mu_c,xi_R \
        --amplitudes 0.1,2.0 --out "$OUT/IV-1"
fi

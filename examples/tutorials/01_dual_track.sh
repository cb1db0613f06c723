#!/usr/bin/env bash
# Tutorial 1: author a bushing variant that is not in the paper, run it, compare with IV-1.
# Run from the repository root:   bash examples/tutorials/01_dual_track.sh
set -euo pipefail
OUT=${OUT:-out/tutorial-dual-track}
VARIANT=examples/tutorials/IV-1-dual-track.yaml

# 1. the file is valid, and the second track adds one state, q[track2_inertance]
bushframe validate "$VARIANT"

# 2. small-amplitude limit: the linearised networks (transfer functions), 1..50 Hz
bushframe run model_defs/IV-1.yaml --method tf --amplitudes 0.1 --out "$OUT/IV-1-tf" --no-plot --quiet
bushframe run "$VARIANT"           --method tf --amplitudes 0.1 --out "$OUT/dual-tf" --no-plot --quiet
python examples/tutorials/compare_stiffness.py "$OUT/IV-1-tf/stiffness.csv" "$OUT/dual-tf/stiffness.csv" \
    --freqs 5,9,12,20,30,50 --plot "$OUT/compare-tf.png"

# 3. the nonlinear models by time marching at a few points (64 steps per period keeps it quick)
for model in model_defs/IV-1.yaml "$VARIANT"; do
    name=$(basename "$model" .yaml)
    bushframe run "$model" --method rk4gl --amplitudes 0.1,2.0 --freqs 5,12,30 \
        --points-per-period 64 --out "$OUT/$name-rk4gl" --no-plot --quiet
done
python examples/tutorials/compare_stiffness.py "$OUT/IV-1-rk4gl/stiffness.csv" \
    "$OUT/IV-1-dual-track-rk4gl/stiffness.csv"

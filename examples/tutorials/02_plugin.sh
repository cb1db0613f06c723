#!/usr/bin/env bash
# Tutorial 2: a custom element as its own pip-installable package (examples/plugins/bushframe-dahl).
# Run from the repository root:   bash examples/tutorials/02_plugin.sh
# SKIP_INSTALL=1 skips the pip install (when the plugin is installed already).
set -euo pipefail
OUT=${OUT:-out/tutorial-plugin}
PLUGIN=examples/plugins/bushframe-dahl
MODEL=$PLUGIN/models/IV-1-dahl.yaml

# 1. install the plugin like any package (not editable: what users get)
if [ "${SKIP_INSTALL:-0}" != 1 ]; then
    python -m pip install --quiet "$PLUGIN"
fi

# 2. bushframe finds it through its entry point
bushframe elements | grep dahl_friction

# 3. its own tests: bushframe's contract suite plus the element's physics
python -m pytest -q -p no:cacheprovider "$PLUGIN/tests"

# 4. use it in a model file: IV-1 with Dahl friction on the chamber walls
bushframe validate "$MODEL"
for model in model_defs/IV-1.yaml "$MODEL"; do
    name=$(basename "$model" .yaml)
    bushframe run "$model" --method rk4gl --amplitudes 0.1,2.0 --freqs 5,12,20 \
        --points-per-period 128 --out "$OUT/$name" --no-plot --quiet
done
python examples/tutorials/compare_stiffness.py "$OUT/IV-1/stiffness.csv" "$OUT/IV-1-dahl/stiffness.csv"

# A production-tolerance study of model IV-1 (docs: tutorials/design-study.md).
#   bushframe sweep examples/sweeps/tolerance-IV-1.yaml --out out/tolerance-IV-1 --jobs 2
sweep: 1
name: tolerance-IV-1
description: >
  +-10 % on the rubber stiffness k_r, the track inertance I_i and the chamber wall damping eta_c,
  +-5 % on the pumping area A_x (uniform within the tolerances); Sobol indices of every figure of merit.
model: ../../model_defs/IV-1.yaml
parameters:
  k_r:   {tolerance: 10 %}
  I_i:   {tolerance: 10 %}
  eta_c: {tolerance: 10 %}
  A_x:   {tolerance: 5 %}
sampling: {method: saltelli, samples: 16, seed: 1}    # 16 x (4 + 2) = 96 variants
amplitudes: [0.1 mm, 0.5 mm, 1 mm, 2 mm]
frequencies: {start: 2 Hz, stop: 50 Hz, step: 2 Hz}
solver:
  method: hb
  settings: {k_tol: 1.0e-3}
merit:
  frequencies: [10 Hz, 40 Hz]
  data: ../data/measured_dynamic_stiffness.csv
sensitivity: {method: sobol}

# Sidecar of measured_dynamic_stiffness.csv, read by bushframe.data.load_measured.
K0: 1.2e6 N/m
provenance: >-
  Synthetic data set, copied unchanged from the project's shared data
  (shared/data/measured_dynamic_stiffness.csv). No public measurement of the
  Fredette & Singh bushing exists. The points were computed from a nonlinear
  bushing model that is not among the paper's models I-IV (it has physics they
  lack) and then given 0.5 % complex measurement noise per point. Treat it as a
  rig measurement with unknown generating parameters. Static stiffness for
  error norms K0 = 1.2e6 N/m (1200 N/mm).

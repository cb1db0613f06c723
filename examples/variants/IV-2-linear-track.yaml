bushframe: 1
name: IV-2-linear-track
extends: IV-2
description: >
  IV-2 with a linear (laminar) resistance R_l in series with the turbulent
  inertia track: chamber1 -> inertance -> turbulent loss -> laminar loss -> chamber2.
  The turbulent loss vanishes at small flow, the laminar one does not.
parameters:
  add:
    R_l: {value: 3.0e8, unit: N*s/m^5, min: 0, max: 1.0e11, vary: true, description: laminar track resistance}
network:
  replace:
    - {name: track_resistance, type: turbulent_resistor, between: [track, mid], xi: xi_R, beta: beta_R}
  add:
    - {name: track_laminar, type: resistor, between: [mid, chamber2], R: R_l}

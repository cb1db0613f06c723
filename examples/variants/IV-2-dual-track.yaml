bushframe: 1
name: IV-2-dual-track
extends: IV-2
description: >
  IV-2 with a second, shorter inertia track in parallel with the first
  (inertance I_2 and laminar resistance R_2 from chamber1 to chamber2 through node track2).
parameters:
  add:
    I_2: {value: 3.0e7, unit: kg/m^4, min: 1.0e5, max: 1.0e9, vary: true, description: second track inertance}
    R_2: {value: 2.0e9, unit: N*s/m^5, min: 0, max: 1.0e12, vary: true, description: second track laminar resistance}
network:
  add:
    - {name: track2_inertance, type: inertance, between: [chamber1, track2], I: I_2}
    - {name: track2_resistance, type: resistor, between: [track2, chamber2], R: R_2}

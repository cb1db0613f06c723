bushframe: 1
name: I
description: >
  Quasi-linear model of prior work (paper Table 1, Fig. 1): undamped pumping
  chambers with linear compliance C, linear inertia track (I_i, R_i), viscous
  rubber damping eta_r.
pressure_datum: gauge
parameters:
  k_r:   {value: 1000 N/mm, min: 0, vary: true, description: rubber path stiffness}
  eta_r: {value: 2.0e3, unit: N*s/m, min: 0, vary: true, description: viscous rubber damping}
  A_x:   {value: 3.0e-3, unit: m^2, min: 1.0e-4, max: 1.0e-2, vary: true, description: pumping area of the inner sleeve}
  C:     {value: 3.0e-11, unit: m^5/N, min: 1.0e-13, max: 1.0e-8, vary: true, description: chamber compliance (each)}
  I_i:   {value: 1.2e7, unit: kg/m^4, min: 1.0e5, max: 1.0e9, vary: true, description: track inertance}
  R_i:   {value: 6.0e8, unit: N*s/m^5, min: 0, max: 1.0e11, vary: true, description: track resistance}
network:
  # rubber path
  - {name: rubber_spring, type: spring, between: [sleeve, ground], k: k_r}
  - {name: rubber_damper, type: fractional_damper, between: [sleeve, ground], eta: eta_r, alpha: 1}
  # fluid path
  - {name: pumping, type: pumping_area, mechanical: [sleeve, ground], hydraulic: [chamber1, chamber2], A: A_x}
  - {name: compliance1, type: compliance, between: [chamber1, ground], C: C}
  - {name: compliance2, type: compliance, between: [chamber2, ground], C: C}
  - {name: track_inertance, type: inertance, between: [chamber1, track], I: I_i}
  - {name: track_resistance, type: resistor, between: [track, chamber2], R: R_i}
excitation: {node: sleeve}
solver: {method: tf}

bushframe: 1
name: III
description: >
  Nonlinear model of prior work (paper Table 1, Fig. 1): pressure-dependent
  chamber compliance C(p) of the cubic volume law, turbulent inertia-track
  resistance, undamped chambers, fractional rubber damping. Pressures are absolute.
pressure_datum: absolute
parameters:
  k_r:     {value: 1000 N/mm, min: 0, vary: true, description: rubber path stiffness}
  eta_r:   {value: 8.0e4, unit: N*s^a/m, min: 0, vary: true, description: rubber fractional damping}
  alpha_r: {value: 0.25, min: 0.01, max: 1, vary: true, description: rubber fractional order}
  A_x:     {value: 3.0e-3, unit: m^2, min: 1.0e-4, max: 1.0e-2, vary: true, description: pumping area of the inner sleeve}
  I_i:     {value: 1.2e7, unit: kg/m^4, min: 1.0e5, max: 1.0e9, vary: true, description: track inertance}
  xi_R:    {value: 2.0, min: 0.1, max: 100, vary: true, description: turbulent resistance correction factor}
  beta_R:  {value: 1.52e11, unit: Pa*s^1.75/m^5.25, min: 0, description: turbulent resistance coefficient}
  p0:      {value: 121.3 kPa, min: 0, description: absolute chamber pressure at rest}
  beta_C1: {value: 3.45218e-11, unit: m^3/Pa, description: cubic volume law}
  beta_C2: {value: -2.2278e-17, unit: m^3/Pa^2, description: cubic volume law}
  beta_C3: {value: 2.0e-23, unit: m^3/Pa^3, description: cubic volume law}
network:
  - {name: rubber_spring, type: spring, between: [sleeve, ground], k: k_r}
  - {name: rubber_damper, type: fractional_damper, between: [sleeve, ground], eta: eta_r, alpha: alpha_r}
  - {name: pumping, type: pumping_area, mechanical: [sleeve, ground], hydraulic: [chamber1, chamber2], A: A_x}
  - {name: compliance1, type: cubic_compliance, between: [chamber1, ground], beta_C1: beta_C1, beta_C2: beta_C2, beta_C3: beta_C3, p0: p0}
  - {name: compliance2, type: cubic_compliance, between: [chamber2, ground], beta_C1: beta_C1, beta_C2: beta_C2, beta_C3: beta_C3, p0: p0}
  - {name: track_inertance, type: inertance, between: [chamber1, track], I: I_i}
  - {name: track_resistance, type: turbulent_resistor, between: [track, chamber2], xi: xi_R, beta: beta_R}
excitation: {node: sleeve}
solver: {method: rk4gl}

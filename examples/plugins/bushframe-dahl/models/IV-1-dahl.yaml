bushframe: 1
name: IV-1-dahl
description: >
  Model IV-1 with Dahl friction (pre-sliding stiffness sigma_c0, Coulomb force F_c)
  in place of the smoothed friction mu_c tanh(sigma_c dy/dt) of the chamber walls.
  Needs the bushframe-dahl plugin (pip install ./examples/plugins/bushframe-dahl).
  Pressures are absolute.
pressure_datum: absolute
parameters:
  k_r:     {value: 1000 N/mm, min: 0, vary: true, description: rubber path stiffness}
  eta_r:   {value: 8.0e4, unit: N*s^a/m, min: 0, vary: true, description: rubber fractional damping}
  alpha_r: {value: 0.25, min: 0.01, max: 1, vary: true, description: rubber fractional order}
  A_x:     {value: 3.0e-3, unit: m^2, min: 1.0e-4, max: 1.0e-2, vary: true, description: pumping area of the inner sleeve}
  A_c:     {value: 3.0e-3, unit: m^2, min: 1.0e-4, max: 1.0e-2, description: chamber wall piston area}
  I_i:     {value: 1.2e7, unit: kg/m^4, min: 1.0e5, max: 1.0e9, vary: true, description: track inertance}
  xi_R:    {value: 2.0, min: 0.1, max: 100, vary: true, description: turbulent resistance correction factor}
  beta_R:  {value: 1.52e11, unit: Pa*s^1.75/m^5.25, min: 0, description: turbulent resistance coefficient}
  p0:      {value: 121.3 kPa, min: 0, description: absolute chamber pressure at rest (V_c(p0) = V_c0)}
  V_c0:    {value: 1.0e-5, unit: m^3, description: chamber volume at rest}
  beta_C0: {value: 6.1046e-6, unit: m^3, description: cubic volume law}
  beta_C1: {value: 3.45218e-11, unit: m^3/Pa, description: cubic volume law}
  beta_C2: {value: -2.2278e-17, unit: m^3/Pa^2, description: cubic volume law}
  beta_C3: {value: 2.0e-23, unit: m^3/Pa^3, description: cubic volume law}
  eta_c:   {value: 1.5e4, unit: N*s^a/m, min: 0, vary: true, description: chamber wall fractional damping}
  alpha_c: {value: 0.3, min: 0.01, max: 1, vary: true, description: chamber wall fractional order}
  F_c:      {value: 4.0 N, min: 0.01, vary: true, description: chamber wall Coulomb friction force}
  sigma_c0: {value: 1.0e5, unit: N/m, min: 1.0e3, max: 1.0e7, vary: true, description: chamber wall pre-sliding stiffness (F_c/sigma_c0 = 40 um)}
network:
  - {name: rubber_spring, type: spring, between: [sleeve, ground], k: k_r}
  - {name: rubber_damper, type: fractional_damper, between: [sleeve, ground], eta: eta_r, alpha: alpha_r}
  - {name: pumping, type: pumping_area, mechanical: [sleeve, ground], hydraulic: [chamber1, chamber2], A: A_x}
  - {name: wall1_area, type: pumping_area, mechanical: [wall1, ground], hydraulic: [ground, chamber1], A: A_c}
  - {name: wall1_spring, type: cubic_compliance_spring, between: [wall1, ground], A_c: A_c, V_c0: V_c0, beta_C0: beta_C0, beta_C1: beta_C1, beta_C2: beta_C2, beta_C3: beta_C3}
  - {name: wall1_damper, type: fractional_damper, between: [wall1, ground], eta: eta_c, alpha: alpha_c}
  - {name: wall1_friction, type: dahl_friction, between: [wall1, ground], sigma0: sigma_c0, F_c: F_c}
  - {name: wall2_area, type: pumping_area, mechanical: [wall2, ground], hydraulic: [ground, chamber2], A: A_c}
  - {name: wall2_spring, type: cubic_compliance_spring, between: [wall2, ground], A_c: A_c, V_c0: V_c0, beta_C0: beta_C0, beta_C1: beta_C1, beta_C2: beta_C2, beta_C3: beta_C3}
  - {name: wall2_damper, type: fractional_damper, between: [wall2, ground], eta: eta_c, alpha: alpha_c}
  - {name: wall2_friction, type: dahl_friction, between: [wall2, ground], sigma0: sigma_c0, F_c: F_c}
  - {name: track_inertance, type: inertance, between: [chamber1, track], I: I_i}
  - {name: track_resistance, type: turbulent_resistor, between: [track, chamber2], xi: xi_R, beta: beta_R}
excitation: {node: sleeve}
solver: {method: rk4gl}

bushframe: 1
name: II
description: >
  New quasi-linear model (paper section 4, Fig. 2): fractionally damped pumping
  chamber walls (k_c, eta_c, alpha_c behind the piston area A_c), linear inertia
  track, fractional rubber damping. Its transfer function is eq. (12).
pressure_datum: gauge
parameters:
  k_r:     {value: 1000 N/mm, min: 0, vary: true, description: rubber path stiffness}
  eta_r:   {value: 8.0e4, unit: N*s^a/m, min: 0, vary: true, description: rubber fractional damping}
  alpha_r: {value: 0.25, min: 0.01, max: 1, vary: true, description: rubber fractional order}
  A_x:     {value: 3.0e-3, unit: m^2, min: 1.0e-4, max: 1.0e-2, vary: true, description: pumping area of the inner sleeve}
  A_c:     {value: 3.0e-3, unit: m^2, min: 1.0e-4, max: 1.0e-2, description: chamber wall piston area (held fixed; only k_c/A_c^2 and eta_c/A_c^2 are identifiable)}
  k_c:     {value: 3.0e5, unit: N/m, min: 0, vary: true, description: chamber wall stiffness}
  eta_c:   {value: 1.5e4, unit: N*s^a/m, min: 0, vary: true, description: chamber wall fractional damping}
  alpha_c: {value: 0.3, min: 0.01, max: 1, vary: true, description: chamber wall fractional order}
  I_i:     {value: 1.2e7, unit: kg/m^4, min: 1.0e5, max: 1.0e9, vary: true, description: track inertance}
  R_i:     {value: 6.0e8, unit: N*s/m^5, min: 0, max: 1.0e11, vary: true, description: track resistance}
network:
  # rubber path
  - {name: rubber_spring, type: spring, between: [sleeve, ground], k: k_r}
  - {name: rubber_damper, type: fractional_damper, between: [sleeve, ground], eta: eta_r, alpha: alpha_r}
  # inner sleeve pumps A_x dx/dt into chamber 1 and out of chamber 2
  - {name: pumping, type: pumping_area, mechanical: [sleeve, ground], hydraulic: [chamber1, chamber2], A: A_x}
  # chamber 1 wall: moving out (y1 > 0) takes A_c dy1/dt from chamber 1
  - {name: wall1_area, type: pumping_area, mechanical: [wall1, ground], hydraulic: [ground, chamber1], A: A_c}
  - {name: wall1_spring, type: spring, between: [wall1, ground], k: k_c}
  - {name: wall1_damper, type: fractional_damper, between: [wall1, ground], eta: eta_c, alpha: alpha_c}
  # chamber 2 wall
  - {name: wall2_area, type: pumping_area, mechanical: [wall2, ground], hydraulic: [ground, chamber2], A: A_c}
  - {name: wall2_spring, type: spring, between: [wall2, ground], k: k_c}
  - {name: wall2_damper, type: fractional_damper, between: [wall2, ground], eta: eta_c, alpha: alpha_c}
  # inertia track
  - {name: track_inertance, type: inertance, between: [chamber1, track], I: I_i}
  - {name: track_resistance, type: resistor, between: [track, chamber2], R: R_i}
excitation: {node: sleeve}
solver: {method: tf}

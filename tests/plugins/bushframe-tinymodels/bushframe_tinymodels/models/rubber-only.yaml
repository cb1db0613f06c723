bushframe: 1
name: rubber-only
description: >
  Rubber path alone (test model): a spring k_r beside a fractional damper
  (eta_r, alpha_r), so K(s) = k_r + eta_r s^alpha_r. Shipped by a third-party
  package to test the bushframe.models entry point.
pressure_datum: gauge
parameters:
  k_r:     {value: 800 N/mm, min: 0, vary: true, description: rubber path stiffness}
  eta_r:   {value: 6.0e4, unit: N*s^a/m, min: 0, vary: true, description: rubber fractional damping}
  alpha_r: {value: 0.3, min: 0.01, max: 1, vary: true, description: rubber fractional order}
network:
  - {name: rubber_spring, type: spring, between: [sleeve, ground], k: k_r}
  - {name: rubber_damper, type: fractional_damper, between: [sleeve, ground], eta: eta_r, alpha: alpha_r}
excitation: {node: sleeve}
solver: {method: tf}

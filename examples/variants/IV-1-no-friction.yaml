bushframe: 1
name: IV-1-no-friction
extends: IV-1
description: >
  IV-1 with friction-free chamber walls: the tanh friction elements and their
  parameters are removed, so the walls are damped by the fractional dampers only.
parameters:
  remove: [mu_c, sigma_c]
network:
  remove: [wall1_friction, wall2_friction]

bushframe: 1
name: IV-2-linear-track-no-friction
extends: IV-2-linear-track.yaml      # a variant of a variant: the chain is IV-2 -> IV-2-linear-track -> this
description: >
  IV-2-linear-track with friction-free chamber walls: does the laminar track
  loss alone explain the small-amplitude damping that IV-2 gives the walls' friction?
parameters:
  remove: [mu_c, sigma_c]
network:
  remove: [wall1_friction, wall2_friction]

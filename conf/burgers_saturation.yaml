# The thesis's Burgers BT-ROM controller with saturated actuators |u_k| <= u_max,
# u_max swept as fractions of the unbounded control's peak; FOM cost of each control
# (python experiments/burgers_saturation.py).
defaults:
  - saturation_schema
  - base
  - _self_
  - override system: burgers
  - override solver: robust
  - override rom: bt

rom:
  order: 5
solver:
  tol: 1.0e-8
saturation:
  fractions: [0.75, 0.5, 0.25, 0.1, 0.05]

# 2-D viscous Burgers on the unit square (torch_ilqr.problems_fem.burgers2d): P1 triangles,
# n = (n_side - 2)² states, 4 actuator patches along y = 0.5, 4 sensor averages along y = 0.75,
# a bump z0 at (0.35, 0.35) convected along (1, 1)/√2.  Q = Q_f = M (xᵀQx = ∫ z²), R = 0.01 I.
defaults:
  - burgers2d_schema
  - _self_
name: burgers2d
n_side: 32
viscosity: 0.01
amplitude: 0.5      # z0's peak (1.0 makes every quadratic ROM of this app blow up)
dt: 0.01
horizon: 100
state_weight: 1.0
input_weight: 0.01

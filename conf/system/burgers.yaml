# Sec. 4.3: viscous Burgers, linear FEM as in the thesis's reference [39] (jborggaard/QQR).
defaults:
  - burgers_schema
  - _self_
name: burgers
n: 101
m: 5
viscosity: 5.0e-4
z0: sin                      # 0.5 sin(2πξ) on [0, 0.5], 0 elsewhere (QQR's original zZero)
input_matrix: point_sampled  # what the 2019 QQR code (and the thesis) used; or galerkin
dt: 0.01                     # T = 5
horizon: 500
method: backward_euler
state_weight: 1.0            # Q = Qf = state_weight * CᵀC, C = I
input_weight: 1000.0         # R = input_weight * I

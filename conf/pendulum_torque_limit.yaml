# The pendulum swing-up with |u| <= u_max, which forces a pump-up (several swings)
# (python experiments/pendulum_torque_limit.py).  T = 5 s.
defaults:
  - saturation_schema
  - base
  - _self_
  - override solver: robust

system:
  horizon: 500
solver:
  tol: 1.0e-8
  max_iter: 1000
saturation:
  u_max: 3.0

# Sec. 4.3: viscous Burgers, linear FEM as in the thesis's reference [39] (jborggaard/QQR).
# Defaults (n = 101, m = 5, eps = 5e-4, the "sin" z0, QQR's point-sampled B, dt = 0.01, N = 500,
# backward Euler, Q = Qf = CᵀC with C = I, R = 1000 I) live in torch_ilqr.problems.burgers;
# set a key here (or on the command line: system.n=201) to override.
defaults:
  - burgers_schema
  - _self_
name: burgers

# Differentiable iLQR: recover the Burgers viscosity and the control weight R = rho I from a
# handful of ROM-optimal trajectories by gradient descent through the solver (docs/differentiable.md).
defaults:
  - learn_schema
  - base
  - _self_
  - experiment: null
  - override system: burgers

system:
  n: 41                    # small dense FOM: the BT basis and the ROM matrices
  m: 2
  viscosity: 0.02          # nu*, the value to recover
  input_weight: 0.1        # rho*, R = rho* I, the value to recover
  input_matrix: galerkin
  dt: 0.01
  horizon: 100
  sparse: false
learn:
  order: 5
  members: 4
  spread: 0.3
  init_viscosity_factor: 2.0
  init_input_weight_factor: 0.3
  optimizer: lbfgs          # or adam (then lr)
  steps: 15
  lr: 0.05
  tol: 1.0e-12
  max_iter: 200

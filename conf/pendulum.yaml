# Fig. 4.1: iLQR swings the pendulum up (python experiments/pendulum.py).
defaults:
  - low_dimensional_schema
  - base
  - _self_
  - experiment: null

solver:
  tol: 1.0e-6

# Fig. 4.2: iLQR moves the arm to its target posture (python experiments/two_link_arm.py).
defaults:
  - low_dimensional_schema
  - base
  - _self_
  - experiment: null
  - override system: two_link_arm

solver:
  tol: 1.0e-6

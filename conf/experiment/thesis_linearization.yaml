# @package _global_
# Ablation: the linearization the published Burgers numbers are consistent with,
# A_k = I + dt ∂f/∂x(x_k), B_k = B (dt left out of B_k), instead of backward Euler's own.
solver:
  linearization: thesis

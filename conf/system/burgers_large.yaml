# The mesh-consistent Burgers problem for the large-scale study: a sparse descriptor
# model E x' = A x + F u (E = M, the FE mass matrix) whose cost and outputs converge as n grows.
# With these values, at n = 201: uncontrolled cost 19.6; the r = 5 BT / LQG-BT ROM controls give
# FOM costs 1.86 / 2.07 (open loop) and iLQR on the FOM 1.82, so control matters.
defaults:
  - burgers_schema
  - _self_
name: burgers
input_matrix: galerkin   # F = ∫ φ_i b_j: the same actuators whatever the mesh
outputs: 5               # p = 5 sensor averages C (p << n; what BT / LQG-BT balance)
state_cost: mass         # Q = Q_f = state_weight · M, so xᵀQx = state_weight · ∫ z² dξ
sparse: true             # sparse E, A and stencil term: O(n) per backward-Euler step
state_weight: 1.0
input_weight: 0.01       # R = input_weight · I

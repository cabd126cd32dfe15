# 2-D Fisher-KPP on the unit square (torch_ilqr.problems_fem.fisher2d): u_t = D Δu + ρ u(1 - u),
# unstable at u = 0 (ρ - D λ₁ ≈ 0.8 with λ₁ ≈ 2π²: six unstable modes), u0 = 0.1 sin(πx) sin(πy)
# grows towards the invaded state u = 1 unless controlled.  Patches and sensors as burgers2d.
defaults:
  - fisher2d_schema
  - _self_
name: fisher2d
n_side: 32
diffusion: 0.01
rate: 1.0
amplitude: 0.1
dt: 0.01
horizon: 100
state_weight: 1.0
input_weight: 1.0e-4   # cheap actuation: the ROM-gain feedback drives u back to 0

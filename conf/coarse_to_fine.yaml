# Beyond the thesis: coarse-to-fine time grids (Sec. 2.4.2) on eq. (2.26) with a bilinear
# coupling, on the pendulum, and for the Burgers ROM and FOM solves.
defaults:
  - coarse_to_fine_schema
  - base
  - _self_
  - experiment: null
  - override system: burgers
  - override rom: both

rom:
  order: 5
closed_loop:
  fom_max_iter: 100
coarse_to_fine:
  horizons: [50, 500]        # Burgers: dt = 0.1, then the thesis's 0.01
  interpolation: zoh
  fom: true
  toy_horizons: [5, 10, 20, 50, 100]
  toy_coarse: [2, 5]
  toy_tol: 1.0e-6
  toy_max_iter: 1000
  pendulum_horizons: [10, 25, 50, 100, 200, 400]

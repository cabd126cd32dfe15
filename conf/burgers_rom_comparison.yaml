# BT, LQG-BT, POD, QB-BT, operator inference (and energy-preserving variants) for
# r = 1..25 on the thesis's Burgers setup, all (method, order) ROMs solved as one batch.
# Multirun over method x seed: -m rom_comparison.methods='[bt],[pod]' seed=0,1
defaults:
  - rom_comparison_schema
  - base
  - _self_
  - experiment: null
  - override system: burgers

rom:
  method: none               # the families are rom_comparison.methods
  orders: [1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15, 16, 17, 18, 19, 20, 21, 22, 23, 24, 25]
closed_loop:
  fom_baseline: true
  fom_max_iter: 100
feedback:
  restriction: galerkin

# @package _global_
# A seconds-long version of any app (tests, smoke runs): coarse grids, short horizons.
system:
  horizon: 40
solver:
  max_iter: 20
  progress: false
rom:
  order: 3
closed_loop:
  fom_max_iter: 5

# @package _global_
# A seconds-long scaling point (tests, smoke runs): a coarse mesh, a short horizon.
system:
  n: 12
  horizon: 20
rom:
  order: 3
scaling:
  repeats: 1
  fom_eval_members: 2
  time_limit_s: 120.0
  final_time: null       # dt = 0.01

# @package _global_
# The horizon sweep at n = 101, T = 5 s (dt = 5 / N): python experiments/scaling.py -m
# experiment=scaling_N
hydra:
  sweeper:
    params:
      system.horizon: 125,250,500,1000,2000

# @package _global_
# The mesh sweep at N = 500: python experiments/scaling.py -m experiment=scaling_n
# FOM iLQR runs to convergence or to the 10-minute limit (its iterations so far are kept).
hydra:
  sweeper:
    params:
      system.n: 51,101,201,401,801

# @package _global_
# The mesh sweep of the large-scale study at N = 500, one job per n, run one after another:
#   python experiments/large_scale.py -m experiment=large_scale_n hydra.sweep.dir=results/large_scale
hydra:
  sweeper:
    params:
      system.n: 100,1000,10000,100000,1000000

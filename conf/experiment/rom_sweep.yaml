# @package _global_
# python experiments/burgers_closed_loop.py -m experiment=rom_sweep
hydra:
  sweeper:
    params:
      rom.method: bt,lqgbt
      rom.order: 1,3,5,7,9,11,13,15,17,19,21,23,25
      seed: 0,1,2

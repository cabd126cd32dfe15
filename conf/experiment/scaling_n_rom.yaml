# @package _global_
# Beyond the FOM's reach (n = 801 needs ~16 GB and minutes per iteration): the ROM paths
# only, once each, without applying the controls to the FOM (a FOM rollout there is minutes).
scaling:
  fom: false
  repeats: 1
  fom_eval_members: 0
hydra:
  sweeper:
    params:
      system.n: 1601,3201

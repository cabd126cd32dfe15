# @package _global_
# The batch sweep: B initial states x0_b = (1 + 0.2 ξ_b) x0 on the r = 5 BT ROM of the
# n = 101 model, one batched solve; the first 16 members' controls are applied to the FOM.
rom:
  method: bt
scaling:
  fom: false
hydra:
  sweeper:
    params:
      scaling.batch: 1,16,256,4096

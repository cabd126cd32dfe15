# Figs. 4.7-4.9 and the cost table: iLQR on the r = 5 BT and LQG-BT ROMs, applied to the FOM,
# with iLQR on the FOM itself as the baseline.
defaults:
  - thesis_burgers_schema
  - base
  - _self_
  - experiment: null
  - override system: burgers
  - override rom: both

rom:
  order: 5
closed_loop:
  fom_baseline: true
  fom_max_iter: 100

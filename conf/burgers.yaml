# The main job: every Burgers result of Sec. 4.3 (HSVs, open loop, closed loop, FOM baseline,
# and the thesis-linearization ablation) plus the reproduction table.
defaults:
  - thesis_burgers_schema
  - base
  - _self_
  - experiment: null
  - override system: burgers
  - override rom: both

rom:
  order: 5
  orders: [1, 3, 5, 7, 9, 11, 13, 15, 17, 19, 21, 23, 25]
open_loop:
  amplitude: 0.1
  figure_order: 5
closed_loop:
  fom_baseline: true
  fom_max_iter: 100

# Figs. 4.4-4.6: FOM vs ROMs of orders 1, 3, ..., 25 under u_i(t) = 0.1 sin(i t).
defaults:
  - thesis_burgers_schema
  - base
  - _self_
  - experiment: null
  - override system: burgers
  - override rom: both

rom:
  orders: [1, 3, 5, 7, 9, 11, 13, 15, 17, 19, 21, 23, 25]
open_loop:
  amplitude: 0.1
  figure_order: 5

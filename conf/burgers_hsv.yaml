# Fig. 4.3: normalized singular values of BT and LQG-BT for Burgers.
defaults:
  - thesis_burgers_schema
  - base
  - _self_
  - experiment: null
  - override system: burgers
  - override rom: both

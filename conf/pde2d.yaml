# The 2-D finite-element pipeline: build the sparse FOM (scikit-fem), roll it out uncontrolled,
# balance (BT, LQG-BT) with the free trajectory's snapshots as extra inputs, iLQR on the ROMs of
# every order of rom.orders as one batch, and the ROM controls (open loop, ROM-gain feedback) on
# the full nonlinear model.
#   python experiments/pde2d.py system=burgers2d system.n_side=52
#   python experiments/pde2d.py system=fisher2d system.n_side=52
defaults:
  - pde2d_schema
  - base
  - _self_
  - override system: burgers2d
  - override rom: both
  - override solver: robust

threads: 1
rom:
  orders: [6, 9, 12]     # >= the 6 unstable Fisher modes that BT keeps exactly
solver:
  max_iter: 100
  progress: true
feedback:
  restriction: galerkin  # the feedback reads the FOM state as z = Wᵀ E x
logger:
  per_member: 3
pde2d:
  x0_input: snapshots    # none | x0 | snapshots (docs/pde2d.md)
  snapshots: 11          # x(t_k), k = 0, N/10, ..., N of the uncontrolled FOM rollout
  x0_scale: 1.0
  bt_num_eigs: 16        # Fisher's 6 unstable modes lie beyond the first stable ones near 0
  field_times: [0.0, 0.5, 1.0]
  field_order: 0         # 0: the largest of rom.orders

# Beyond the thesis: the r = 5 BT and LQG-BT ROM controllers deployed on the full model as open
# loop (the thesis), ROM-gain feedback and MPC, against iLQR on the FOM; the open-loop/feedback
# sweep over orders 1, 3, ..., 25.
defaults:
  - feedback_schema
  - base
  - _self_
  - experiment: null
  - override system: burgers
  - override rom: both

rom:
  order: 5
  orders: [1, 3, 5, 7, 9, 11, 13, 15, 17, 19, 21, 23, 25]
closed_loop:
  fom_baseline: true
  fom_max_iter: 100
feedback:
  sweep_max_iter: 100
  restriction: galerkin      # z = Wᵀx; least_squares: z = (VᵀQV)⁻¹VᵀQx
mpc:
  enabled: true
  interval: 25               # re-solve every 0.25 s of the 5 s task
  horizon: 50                # 0.5 s prediction window (null: to the end of the task)
  feedback: false
  resolve_max_iter: 1        # one Gauss-Newton step per solve (the first from the offline plan)
  pad: hold
  sweep: false

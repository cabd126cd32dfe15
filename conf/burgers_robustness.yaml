# Beyond the thesis: the r = 5 ROM controllers on the full model under initial-state
# perturbations, actuator noise and a different FOM viscosity; open loop, feedback and MPC.
defaults:
  - robustness_schema
  - base
  - _self_
  - experiment: null
  - override system: burgers
  - override rom: both

rom:
  order: 5
feedback:
  restriction: galerkin
mpc:
  enabled: true
  interval: 25               # re-solve every 0.25 s of the 5 s task
  horizon: 50                # 0.5 s prediction window (null: to the end of the task)
  feedback: false
  resolve_max_iter: 1
  pad: hold
robustness:
  seeds: 16
  scenarios: [initial, noise, mismatch]
  initial_scale: 0.05        # RMS of the perturbation of z0 (z0 peaks at 0.5)
  initial_modes: 3
  noise_scale: 0.002         # actuator noise std (the nominal r = 5 control has RMS 0.0021)
  viscosity_range: [0.5, 2.0]

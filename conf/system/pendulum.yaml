# Sec. 4.1: inverted pendulum, eqs. (4.1)-(4.3). Defaults (the thesis's and Li & Todorov's
# parameters, T = 1, cost 0.5 |x(T)|^2 + 0.5 ∫ r u^2 dt, from hanging down to upright) live in
# torch_ilqr.problems.pendulum and torch_ilqr.systems.InvertedPendulum; set a key here to override.
defaults:
  - pendulum_schema
  - _self_
name: pendulum

# Sec. 4.1: inverted pendulum, eqs. (4.1)-(4.3); parameters of the thesis and of Li & Todorov.
defaults:
  - pendulum_schema
  - _self_
name: pendulum
mass: 1.0
length: 1.0
gravity: 9.8
friction: 0.01
dt: 0.01          # T = horizon * dt = 1
horizon: 100
method: euler
r: 1.0e-5         # cost 0.5 |x(T)|^2 + 0.5 ∫ r u^2 dt
x0: [3.141592653589793, 0.0]   # hanging down
target: [0.0, 0.0]             # upright, at rest

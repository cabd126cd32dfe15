# Sec. 4.2: two-link arm, eqs. (4.4)-(4.8). The thesis gives no start or target posture:
# these are ours (shoulder 45° -> 90°, elbow 90° -> 45°).
defaults:
  - two_link_arm_schema
  - _self_
name: two_link_arm
dt: 0.01          # T = 1
horizon: 100
method: rk4
r: 1.0e-5         # cost 0.5 |θ(T) - θ*|^2 + 0.5 ∫ r uᵀu dt
x0: [0.7853981633974483, 1.5707963267948966, 0.0, 0.0]
target: [1.5707963267948966, 0.7853981633974483]

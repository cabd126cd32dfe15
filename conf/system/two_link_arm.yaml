# Sec. 4.2: two-link arm, eqs. (4.4)-(4.8). The thesis gives no start or target posture: the
# defaults in torch_ilqr.problems.two_link_arm are ours (shoulder 45° -> 90°, elbow 90° -> 45°).
# Model parameters: torch_ilqr.systems.TwoLinkArm. Set a key here to override.
defaults:
  - two_link_arm_schema
  - _self_
name: two_link_arm

# Time and memory of iLQR on the FOM vs reduce-then-solve (BT / LQG-BT + ROM iLQR),
# one point per job: python experiments/scaling.py [-m experiment=scaling_n|scaling_N|...]
# The thesis's Burgers setup (Sec. 4.3) at n = 101, N = 500; one BLAS thread per process.
defaults:
  - scaling_schema
  - base
  - _self_
  - experiment: null
  - override system: burgers
  - override rom: both

threads: 1
rom:
  order: 5
solver:
  progress: false
logger:
  per_member: 1
scaling:
  fom: true
  final_time: 5.0        # dt = final_time / system.horizon
  batch: 1
  batch_spread: 0.2
  fom_max_iter: 500
  time_limit_s: 600.0
  memory_limit_gb: 0.0    # 0: MemAvailable at the path's start - 1 GB
  repeats: 3
  fom_eval_members: 16
  profile: false

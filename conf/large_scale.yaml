# The large-scale study: one job = one mesh size n = system.n (N = 500, dt = 0.01).
# Per phase wall/CPU time and peak memory of: model build, BT and LQG-BT balancing, ROM build,
# ROM iLQR (r = 5), and the FOM verification of the ROM control (open loop, ROM-gain feedback).
#   python experiments/large_scale.py system.n=10000
#   python experiments/large_scale.py -m experiment=large_scale_n hydra.sweep.dir=results/large_scale
#   python experiments/large_scale_report.py results/large_scale
defaults:
  - large_scale_schema
  - base
  - _self_
  - experiment: null
  - override system: burgers_large
  - override rom: both
  - override solver: robust

threads: 1
rom:
  order: 5
solver:
  progress: false
logger:
  per_member: 1
  figures: false
large_scale:
  fom_ilqr: true         # iLQR on the FOM itself as the reference, only up to fom_max_n states
  fom_max_n: 200
  feedback: true         # also deploy the ROM's LQR gains on the FOM (z = restrict(x))
  sample_ms: 10.0        # RSS sampling interval of the per-phase peak memory

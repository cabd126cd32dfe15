# Time-parallel mode: multiple shooting, associative-scan Riccati, merit line search
# (docs/time_parallel.md); same fixed points as the sequential solver.
name: time_parallel
tol: 3.0e-5
max_iter: 500
line_search: true
regularization: 0.0
num_starts: 0
start_scale: 0.1
linearization: consistent
progress: true
time_parallel: true

# Algorithm 1 as printed (typos corrected): full steps, no regularization.
name: thesis
tol: 3.0e-5
max_iter: 500
line_search: false
regularization: 0.0
num_starts: 0
start_scale: 0.1
linearization: consistent
progress: true

# Backtracking line search on the expected decrease + Levenberg-Marquardt on Q_uu.
name: robust
tol: 3.0e-5
max_iter: 500
line_search: true
regularization: 0.0
num_starts: 0
start_scale: 0.1
linearization: consistent
progress: true

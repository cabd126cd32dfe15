"""The scaling study: time and memory of iLQR and reduce-then-solve against n, N and B."""

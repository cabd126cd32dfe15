"""Using a solver in closed loop: rollouts and policies (``rollout``), MPC (``mpc``),
coarse-to-fine horizons (``coarse_to_fine``), multi-start (``multistart``) and
disturbances for robustness studies (``disturbances``)."""

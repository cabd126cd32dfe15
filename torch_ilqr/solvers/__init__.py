"""iLQR solvers: the sequential ``ILQR`` (``ilqr``), its time-parallel mode
(``time_parallel``), the constrained solver (``constrained``), implicit gradients
(``implicit``), the result and statuses (``result``), control bounds (``bounds``),
the shared iteration bookkeeping (``iterations``) and autograd Jacobians
(``jacobians``).  A new solver mode goes here."""

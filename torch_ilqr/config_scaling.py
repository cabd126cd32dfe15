"""Structured-config schema of the scaling study (``experiments/scaling.py``, issue 7).

``ScalingConfig`` is the ``scaling`` node of ``ExperimentConfig`` (``torch_ilqr.config``); it is
``None`` in every other app, so only ``conf/scaling.yaml`` and its presets give it values and
Hydra checks their keys and types against this dataclass.

One job of the app measures one point (n = ``system.n``, N = ``system.horizon``, B =
``scaling.batch``) along these paths:

* ``fom`` (when ``scaling.fom``): iLQR on the full model, to convergence or ``fom_max_iter``
  iterations;
* ``bt``, ``lqgbt`` (as ``rom.method`` says: bt, lqgbt, both or none): the reduction set-up
  (Gramians + SVD), the projection, iLQR on the order ``rom.order`` ROM, and its controls
  applied to the full model.

Each path runs in a fresh process (its peak RSS is its own), stopped after ``time_limit_s``
and capped at ``memory_limit_gb``.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass
class ScalingConfig:
    fom: bool = True             # measure iLQR on the full model
    # dt = final_time / system.horizon (the same T = 5 s problem, finer in time as N grows);
    # null keeps system.dt, so that T = N dt grows with N
    final_time: float | None = 5.0
    batch: int = 1               # B: ROM initial states x0_b = (1 + batch_spread ξ_b) x0, ...
    batch_spread: float = 0.2    # ... ξ_0 = 0, ξ_b ~ U[-1, 1] (seeded), solved as one batch
    fom_max_iter: int = 500      # iteration cap of the FOM path (2-3: per-iteration time only)
    time_limit_s: float = 600.0  # a path still running then is stopped; what it did is kept
    # address-space cap of a path's process, GB; 0: the memory available at its start less
    # 1 GB, so that an allocation fails in it (status out_of_memory) on a shared machine
    memory_limit_gb: float = 0.0
    repeats: int = 3             # reduction and ROM solve repeated in their process (medians)
    fom_eval_members: int = 16   # ROM controls of at most this many members applied to the FOM
    profile: bool = False        # cProfile the FOM solve: time in linearize/backward/forward

"""Intra-op threads of a Hydra job (``threads`` in every app's config).

Default: one thread per job.  Measured on a 2-core VM (docs/time_parallel.md,
``benchmarks/bench_threads.py``): with torch's default (one thread per core) a small solve
slows down several-fold as soon as another process shares the cores, and one thread is also
as fast or faster when alone at the dispatch-bound sizes of the thesis problems.  A multirun
with one worker per core is the normal case.  ``threads=0`` keeps the library default; a
large single job (dense n = 10⁴ Gramians) may set ``threads`` to the core count.
The same limit applies to the BLAS/OpenMP pools of NumPy and SciPy (threadpoolctl): SciPy's
own OpenBLAS, which the compiled kernels' larger products call, otherwise starts one thread
per core whatever torch's setting.  The core library never sets threads itself.
"""

from __future__ import annotations

import torch
from threadpoolctl import threadpool_limits

DEFAULT_THREADS = 1


def apply_threads(threads: int) -> int:
    """torch.set_num_threads(threads) and the same limit for NumPy's and SciPy's BLAS pools
    when threads > 0 (0: leave the library defaults); returns torch's thread count now."""
    threads = int(threads)
    if threads < 0:
        raise ValueError(f"threads must be >= 0 (0: library default), got {threads}")
    if threads > 0:
        torch.set_num_threads(threads)
        threadpool_limits(limits=threads)  # process-wide (not used as a context)
    return torch.get_num_threads()

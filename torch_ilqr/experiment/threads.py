"""Intra-op threads of a Hydra job (``threads`` in every app's config).

Default: one thread per job.  Measured on a 2-core VM (docs/time_parallel.md,
``benchmarks/bench_threads.py``): with torch's default (one thread per core) a small solve
slows down several-fold as soon as another process shares the cores, and one thread is also
as fast or faster when alone at the dispatch-bound sizes of the thesis problems.  A multirun
with one worker per core is the normal case.  ``threads=0`` keeps the library default; a
large single job (dense n = 10⁴ Gramians) may set ``threads`` to the core count.
The core library never sets threads itself.
"""

from __future__ import annotations

import torch

DEFAULT_THREADS = 1


def apply_threads(threads: int) -> int:
    """torch.set_num_threads(threads) when threads > 0 (0: leave the library default);
    returns the thread count now in effect."""
    threads = int(threads)
    if threads < 0:
        raise ValueError(f"threads must be >= 0 (0: library default), got {threads}")
    if threads > 0:
        torch.set_num_threads(threads)
    return torch.get_num_threads()

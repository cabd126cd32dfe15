"""Dense vs low-rank BT / LQG-BT on the sparse Burgers model: where ``method="auto"`` switches.

    OMP_NUM_THREADS=1 python -m benchmarks.bench_dense_vs_low_rank [--sizes 100 200 400 800]

Model: E = M (FE mass), A = -5e-4 K, m = 5 Galerkin inputs, p = 5 sensor averages; order 5.
Prints seconds of each path (the dense one includes E^-1) and the largest relative difference
of the 10 leading finite values.  The crossover sets ``reduction.LOW_RANK_MIN_STATES``.
"""

from __future__ import annotations

import argparse
import time
import warnings

import numpy as np
import scipy.sparse

from torch_ilqr.reduction import balanced_truncation, lqg_balanced_truncation
from torch_ilqr.systems.burgers import averaging_outputs, galerkin_inputs, mass_stiffness


def _timed(fn, *args, **kwargs):
    start = time.perf_counter()
    out = fn(*args, **kwargs)
    return out, time.perf_counter() - start


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[100, 200, 400, 800])
    args = parser.parse_args(argv)
    warnings.simplefilter("ignore")
    print("| n | BT dense s | BT low-rank s | max rel. diff | LQG-BT dense s | LQG-BT low-rank s "
          "| max rel. diff |")
    print("|---|---|---|---|---|---|---|")
    for n in args.sizes:
        M, K = mass_stiffness(n)
        A, E = scipy.sparse.csc_matrix(-5e-4 * K), scipy.sparse.csc_matrix(M)
        B, C = galerkin_inputs(n, 5), averaging_outputs(n, 5).toarray()
        cells = [str(n)]
        for reduce in (balanced_truncation, lqg_balanced_truncation):
            dense, td = _timed(reduce, A, B, C, 5, E=E, method="dense")
            low, tl = _timed(reduce, A, B, C, 5, E=E, method="low_rank")
            d = dense.singular_values[:10]
            lo = low.singular_values[:d.size]
            finite = np.isfinite(d) & np.isfinite(lo)
            diff = float(np.max(np.abs(lo[finite] - d[finite]) / d[finite]))
            cells += [f"{td:.3f}", f"{tl:.3f}", f"{diff:.1e}"]
        print("| " + " | ".join(cells) + " |", flush=True)


if __name__ == "__main__":
    main()

"""Dense vs low-rank BT / LQG-BT on the sparse Burgers model: where ``method="auto"`` switches.

    OMP_NUM_THREADS=1 python -m benchmarks.bench_dense_vs_low_rank [--sizes 100 200 400 800]

Model: E = M (FE mass), A = -5e-4 K, m = 5 Galerkin inputs, p = 5 sensor averages; order 5.
Prints seconds of each path (the dense one includes E^-1), the largest relative difference
of the 10 leading finite values, and of the order-5 ROMs' transfer functions
C_r (iω I − A_r)⁻¹ B_r at 9 frequencies ω in [10⁻², 10²] (relative to max |G_r|).  The
crossover sets ``reduction.LOW_RANK_MIN_STATES``; ``--methods bt`` skips LQG-BT (whose dense
Riccati solve is the slow one at n in the thousands).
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


FREQUENCIES = np.logspace(-2, 2, 9)


def transfer_gap(A, B, C, a, b) -> float:
    """max over ω of |G_a(iω) − G_b(iω)| / max |G_b| for the ROMs of projections a, b."""
    G = []
    for proj in (a, b):
        Ar, Br, Cr = proj.reduce(A, B, C)
        eye = np.eye(Ar.shape[0])
        G.append(np.array([Cr @ np.linalg.solve(1j * w * eye - Ar, Br) for w in FREQUENCIES]))
    return float(np.abs(G[0] - G[1]).max() / np.abs(G[1]).max())


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[100, 200, 400, 800])
    parser.add_argument("--methods", nargs="+", default=["bt", "lqgbt"],
                        choices=["bt", "lqgbt"])
    args = parser.parse_args(argv)
    warnings.simplefilter("ignore")
    reducers = {"bt": balanced_truncation, "lqgbt": lqg_balanced_truncation}
    head = ["n"]
    for m in args.methods:
        head += [f"{m} dense s", f"{m} low-rank s", "values: max rel. diff", "G_r: max rel. diff"]
    print("| " + " | ".join(head) + " |")
    print("|" + "---|" * len(head))
    for n in args.sizes:
        M, K = mass_stiffness(n)
        A, E = scipy.sparse.csc_matrix(-5e-4 * K), scipy.sparse.csc_matrix(M)
        B, C = galerkin_inputs(n, 5), averaging_outputs(n, 5).toarray()
        cells = [str(n)]
        for reduce in (reducers[m] for m in args.methods):
            dense, td = _timed(reduce, A, B, C, 5, E=E, method="dense")
            low, tl = _timed(reduce, A, B, C, 5, E=E, method="low_rank")
            d = dense.singular_values[:10]
            lo = low.singular_values[:d.size]
            finite = np.isfinite(d) & np.isfinite(lo)
            diff = float(np.max(np.abs(lo[finite] - d[finite]) / d[finite]))
            gap = transfer_gap(A, B, C, low, dense)
            cells += [f"{td:.3f}", f"{tl:.3f}", f"{diff:.1e}", f"{gap:.1e}"]
        print("| " + " | ".join(cells) + " |", flush=True)


if __name__ == "__main__":
    main()

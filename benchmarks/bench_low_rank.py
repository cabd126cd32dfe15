"""Low-rank BT and LQG-BT of the sparse Burgers model at large n (not a test).

Run from the repository root, one BLAS thread:

    OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 python -m benchmarks.bench_low_rank \\
        [--sizes 1000 10000 100000] [--order 5] [--pymor] [--pymor-max-n 10000]

Model: E x' = A x + B u, y = C x with E = M (periodic linear-FE mass, h/6 circ(1, 4, 1)),
A = -eps K (K = circ(-1, 2, -1) / h), eps = 5e-4, m = 5 Galerkin inputs, p = 5 outputs that
average z over 5 equal intervals (C = p * galerkin_inputs(n, p)^T). A has the exact eigenvalue 0
(the mean mode); our BT keeps it exactly, LQG-BT needs nothing special.

Each case runs in a fresh subprocess, so "peak RSS" is that case's own maximum resident set
(including ~0.3 GB of interpreter, NumPy, SciPy and torch imports, reported as "base RSS").
"seconds" is the whole reduction: for BT the marginal eigenvectors, both Gramian factors, the
SVD and the projection; for LQG-BT the PBH check, both Riccati factors, SVD and projection.

--pymor adds pyMOR's BTReductor / LQGBTReductor (its lradi / lrradi) on the same sparse matrices.
pyMOR's LR-ADI cannot handle the marginal mode, so for the comparison BOTH libraries reduce the
stable model A - 0.1 E ("A-0.1E" in the model column).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time

import numpy as np
import scipy.sparse

EPS = 5e-4
M_INPUTS = P_OUTPUTS = 5


def periodic_tridiagonal(n: int, diag: float, off: float) -> scipy.sparse.csc_array:
    """Sparse circ(off, diag, off), (n, n)."""
    e = np.ones(n)
    M = scipy.sparse.diags([off * e[1:], diag * e, off * e[1:]], [-1, 0, 1], format="lil")
    M[0, n - 1] = M[n - 1, 0] = off
    return scipy.sparse.csc_array(M)


def sparse_burgers(n: int, shift: float = 0.0):
    """(A - shift E, E, B, C) of the Burgers model as sparse / dense float64 arrays."""
    from torch_ilqr.systems.burgers import galerkin_inputs, mass_stiffness

    h = 1.0 / n
    E = periodic_tridiagonal(n, 4 * h / 6, h / 6)
    K = periodic_tridiagonal(n, 2 / h, -1 / h)
    if n <= 64:  # the sparse assembly is the package's dense one
        Md, Kd = mass_stiffness(n)
        assert np.allclose(E.toarray(), Md) and np.allclose(K.toarray(), Kd)
    A = scipy.sparse.csc_array(-EPS * K - shift * E)
    return A, E, galerkin_inputs(n, M_INPUTS), P_OUTPUTS * galerkin_inputs(n, P_OUTPUTS).T


def _rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def run_ours(method: str, n: int, order: int, shift: float) -> dict:
    from torch_ilqr.reduction.large_scale import (
        low_rank_balanced_truncation,
        low_rank_lqg_balanced_truncation,
    )

    A, E, B, C = sparse_burgers(n, shift)
    base = _rss_mb()
    reduce = low_rank_balanced_truncation if method == "bt" else low_rank_lqg_balanced_truncation
    start = time.perf_counter()
    proj = reduce(A, B, C, order, E=E)
    seconds = time.perf_counter() - start
    s = proj.singular_values
    return dict(
        seconds=seconds, ranks=list(proj.gramian_ranks),
        iterations=list(proj.solver_info["iterations"]), base=base, peak=_rss_mb(),
        values=[float(v) for v in s[proj.num_exact:proj.num_exact + 3]],
        num_exact=proj.num_exact,
    )


def run_pymor(method: str, n: int, order: int, shift: float) -> dict:
    from pymor.models.iosys import LTIModel
    from pymor.reductors.bt import BTReductor, LQGBTReductor

    A, E, B, C = sparse_burgers(n, shift)
    base = _rss_mb()
    start = time.perf_counter()
    fom = LTIModel.from_matrices(A.tocsc(), B, C, E=E.tocsc())
    reductor = BTReductor(fom) if method == "bt" else LQGBTReductor(fom)
    reductor.reduce(order, projection="sr")  # the square-root method, as ours
    seconds = time.perf_counter() - start
    values = reductor._hankel_svd()[1]  # cached by pyMOR: no recomputation
    cf = reductor._gramians()
    return dict(
        seconds=seconds, ranks=[len(cf[0]), len(cf[1])], iterations=["-", "-"], base=base,
        peak=_rss_mb(), values=[float(v) for v in values[:3]], num_exact=0,
    )


def run_case(args) -> None:
    runner = run_ours if args.library == "ours" else run_pymor
    print(json.dumps(runner(args.method, args.n, args.order, args.shift)))


def spawn(library: str, method: str, n: int, order: int, shift: float, timeout: float) -> dict:
    cmd = [sys.executable, "-m", "benchmarks.bench_low_rank", "--case", library, method, str(n),
           "--order", str(order), "--shift", str(shift)]
    try:
        out = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, check=False)
    except subprocess.TimeoutExpired:
        return dict(error=f"timeout {timeout:.0f} s")
    if out.returncode != 0:
        return dict(error=out.stderr.strip().splitlines()[-1][:60])
    return json.loads(out.stdout.strip().splitlines()[-1])


def row(n, method, library, model, r) -> str:
    if "error" in r:
        return f"| {n:>7} | {method:<6} | {library:<5} | {model:<8} | {r['error']} |"
    values = ", ".join(f"{v:.6g}" for v in r["values"])
    its = "/".join(str(i) for i in r["iterations"])
    return (f"| {n:>7} | {method:<6} | {library:<5} | {model:<8} | {r['seconds']:8.2f} | "
            f"{r['ranks'][0]:>4}/{r['ranks'][1]:<4} | {its:>9} | {r['peak']:7.0f} | "
            f"{r['base']:5.0f} | {r['num_exact']} | {values} |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[1000, 10000, 100000])
    parser.add_argument("--order", type=int, default=5)
    parser.add_argument("--methods", nargs="+", default=["bt", "lqgbt"])
    parser.add_argument("--pymor", action="store_true", help="add pyMOR on A - 0.1 E")
    parser.add_argument("--pymor-max-n", type=int, default=10000)
    parser.add_argument("--timeout", type=float, default=600.0)
    parser.add_argument("--case", nargs=3, metavar=("LIBRARY", "METHOD", "N"))
    parser.add_argument("--shift", type=float, default=0.0)
    args = parser.parse_args()
    if args.case:
        args.library, args.method, args.n = args.case[0], args.case[1], int(args.case[2])
        run_case(args)
        return
    print(f"# OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS')}, load average "
          f"{os.getloadavg()[0]:.2f}, order r = {args.order}, eps = {EPS}, m = p = 5")
    print("| n | method | lib | model | seconds | ranks P/Q | iterations | peak RSS MB | "
          "base RSS MB | exact | leading finite values |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for n in args.sizes:
        for method in args.methods:
            cases = [("ours", "marginal", 0.0)]
            if args.pymor and n <= args.pymor_max_n:
                cases += [("ours", "A-0.1E", 0.1), ("pymor", "A-0.1E", 0.1)]
            for library, model, shift in cases:
                result = spawn(library, method, n, args.order, shift, args.timeout)
                print(row(n, method, library, model, result), flush=True)


if __name__ == "__main__":
    main()

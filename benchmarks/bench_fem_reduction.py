"""Low-rank BT and LQG-BT of the 2-D Burgers FEM model (``problems_fem.burgers2d``; not a test),
ours against pyMOR on the same saved (E, A, B, C) and LR-ADI / RADI tolerance.

    OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 \\
        python -m benchmarks.bench_fem_reduction --sides 102 318 --order 12 \\
        [--pymor-python <venv>/bin/python] [--data <dir>]

The matrices (the linear part of the model: E = M, A = -nu K, B the 4 actuator loads, C the 4
sensor averages) are saved by ``scipy.sparse.save_npz`` / ``numpy.save`` into ``--data``; each
case then runs in its own process (ours in this interpreter, pyMOR in ``--pymor-python``,
e.g. a separate venv with ``pip install pymor``), so "seconds" is the reduction alone and
"peak RSS" that process's own.  pyMOR: ``BTReductor`` / ``LQGBTReductor`` with its default
lradi / lrradi at tol 1e-10 (the default of both libraries), ``projection="sr"``.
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

TOL = 1e-10


def save_model(n_side: int, folder: str) -> str:
    """Build burgers2d(n_side) and save its (E, A, B, C); returns the file prefix."""
    from torch_ilqr import problems_fem

    system = problems_fem.burgers2d(n_side=n_side).system
    prefix = os.path.join(folder, f"burgers2d_{n_side}")
    scipy.sparse.save_npz(prefix + "_E.npz", system.E.tocsc())
    scipy.sparse.save_npz(prefix + "_A.npz", system.A_sparse.tocsc())
    np.save(prefix + "_B.npy", system.B.numpy())
    C = system.C_matrix
    np.save(prefix + "_C.npy", C.dense().numpy() if hasattr(C, "dense") else C.numpy())
    return prefix


def load_model(prefix: str):
    E = scipy.sparse.load_npz(prefix + "_E.npz").tocsc()
    A = scipy.sparse.load_npz(prefix + "_A.npz").tocsc()
    return A, E, np.load(prefix + "_B.npy"), np.load(prefix + "_C.npy")


def _rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def run_ours(method: str, prefix: str, order: int) -> dict:
    from torch_ilqr.reduction.large_scale import (
        low_rank_balanced_truncation,
        low_rank_lqg_balanced_truncation,
    )

    A, E, B, C = load_model(prefix)
    reduce = low_rank_balanced_truncation if method == "bt" else low_rank_lqg_balanced_truncation
    start = time.perf_counter()
    proj = reduce(A, B, C, order, E=E, tol=TOL)
    seconds = time.perf_counter() - start
    s = proj.singular_values[proj.num_exact:]
    return dict(seconds=seconds, ranks=[int(r) for r in proj.gramian_ranks],
                peak=_rss_mb(), values=[float(v) for v in s[:3]], num_exact=proj.num_exact)


def run_pymor(method: str, prefix: str, order: int) -> dict:
    from pymor.models.iosys import LTIModel
    from pymor.reductors.bt import BTReductor, LQGBTReductor

    A, E, B, C = load_model(prefix)
    start = time.perf_counter()
    fom = LTIModel.from_matrices(A, B, C, E=E)
    reductor = BTReductor(fom) if method == "bt" else LQGBTReductor(fom)
    reductor.reduce(order, projection="sr")
    seconds = time.perf_counter() - start
    values = reductor._hankel_svd()[1]  # cached by pyMOR: no recomputation
    cf = reductor._gramians()
    return dict(seconds=seconds, ranks=[len(cf[0]), len(cf[1])], peak=_rss_mb(),
                values=[float(v) for v in values[:3]], num_exact=0)


def spawn(python: str, library: str, method: str, prefix: str, order: int,
          timeout: float) -> dict:
    cmd = [python, "-m", "benchmarks.bench_fem_reduction", "--case", library, method, prefix,
           "--order", str(order)]
    env = dict(os.environ, PYTHONPATH=os.getcwd())
    try:
        out = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout,
                             check=False, env=env)
    except subprocess.TimeoutExpired:
        return dict(error=f"timeout {timeout:.0f} s")
    if out.returncode != 0:
        return dict(error=(out.stderr.strip().splitlines() or ["?"])[-1][:80])
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--sides", type=int, nargs="+", default=[102, 318])
    parser.add_argument("--order", type=int, default=12)
    parser.add_argument("--methods", nargs="+", default=["bt", "lqgbt"])
    parser.add_argument("--pymor-python", default=None)
    parser.add_argument("--data", default=".")
    parser.add_argument("--timeout", type=float, default=1800)
    parser.add_argument("--case", nargs=3, metavar=("LIBRARY", "METHOD", "PREFIX"))
    args = parser.parse_args()
    if args.case:
        library, method, prefix = args.case
        runner = run_ours if library == "ours" else run_pymor
        print(json.dumps(runner(method, prefix, args.order)))
        return
    print(f"order {args.order}, tol {TOL}, load average {os.getloadavg()[0]:.2f}")
    print("| n | nnz(A) | method | lib | seconds | ranks P/Q | peak RSS MB | exact | "
          "leading HSVs |")
    print("|---|---|---|---|---|---|---|---|---|")
    for side in args.sides:
        prefix = save_model(side, args.data)
        A = scipy.sparse.load_npz(prefix + "_A.npz")
        libs = [("ours", sys.executable)] + (
            [("pymor", args.pymor_python)] if args.pymor_python else [])
        for method in args.methods:
            for lib, python in libs:
                r = spawn(python, lib, method, prefix, args.order, args.timeout)
                if "error" in r:
                    print(f"| {A.shape[0]} | {A.nnz} | {method} | {lib} | {r['error']} |")
                    continue
                vals = ", ".join(f"{v:.6g}" for v in r["values"])
                print(f"| {A.shape[0]} | {A.nnz} | {method} | {lib} | {r['seconds']:.2f} | "
                      f"{r['ranks'][0]}/{r['ranks'][1]} | {r['peak']:.0f} | {r['num_exact']} | "
                      f"{vals} |", flush=True)


if __name__ == "__main__":
    main()

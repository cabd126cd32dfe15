"""Timing of BT and LQG-BT against SciPy's own Lyapunov and Riccati solvers (not a test).

Run from the repository root:  python -m benchmarks.bench_reduction [--sizes 101 1000]

Problems: a random stable system (m = p = 5) and the linear part of the thesis's Burgers model
(Sec. 4.3: periodic linear FEM on [0, 1], n elements, eps = 5e-4, m = 5 indicator controls,
C = I, R = 1e3 I), whose A has an exact zero eigenvalue (the mean mode). "ours" is the whole
reduction to order 25; the SciPy columns are only the two Gramian solves that a reduction needs
(solve_continuous_lyapunov x2, solve_continuous_are x2), without factoring or SVD. On the
Burgers model SciPy's Lyapunov solves return, without a warning, indefinite matrices (the
equation is singular); they are timed anyway. Each time is the best of --repeats runs.

On a shared machine, run with OPENBLAS_NUM_THREADS=1 (NumPy's and SciPy's OpenBLAS both read
it): with another busy process on one of 2 cores, BT at n = 1000 took 51 s with two BLAS threads
and 4.6 s with one. The output's header gives the load average and the setting.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np
import scipy.linalg

from torch_ilqr.reduction import balanced_truncation, lqg_balanced_truncation

ORDER = 25


def periodic_tridiag(n: int, off: float, diag: float) -> np.ndarray:
    M = diag * np.eye(n) + off * (np.eye(n, k=1) + np.eye(n, k=-1))
    M[0, -1] = M[-1, 0] = off
    return M


def hat_integrals(n: int, a: float, b: float) -> np.ndarray:
    """(n,) integrals over [a, b] of the periodic hat functions on the nodes i / n."""
    h, nodes = 1.0 / n, np.arange(n) / n

    def antiderivative(t):  # of max(0, 1 - |t|)
        t = np.clip(t, -1.0, 1.0)
        return np.where(t < 0, 0.5 * (1 + t) ** 2, 1 - 0.5 * (1 - t) ** 2)

    return sum(
        h * (antiderivative((b - x) / h) - antiderivative((a - x) / h))
        for x in (nodes - 1, nodes, nodes + 1)
    )


def burgers_linear(n: int, eps: float = 5e-4, m: int = 5):
    """(A, B, C, R): A = eps M^-1 (-K), B = M^-1 [int chi_k phi_i], C = I, R = 1e3 I."""
    h = 1.0 / n
    M = h / 6 * periodic_tridiag(n, 1.0, 4.0)
    K = periodic_tridiag(n, -1.0, 2.0) / h
    Bg = np.stack([hat_integrals(n, k / m, (k + 1) / m) for k in range(m)], axis=1)
    return eps * np.linalg.solve(M, -K), np.linalg.solve(M, Bg), np.eye(n), 1e3 * np.eye(m)


def random_stable(n: int, m: int = 5, p: int = 5, seed: int = 0):
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((n, n)) / np.sqrt(n)
    A -= (np.linalg.eigvals(A).real.max() + 0.1) * np.eye(n)
    return A, rng.standard_normal((n, m)), rng.standard_normal((p, n)), np.eye(m)


def best_time(repeats: int, fn, *args) -> tuple[float, object]:
    """Best wall time of ``fn(*args)`` over ``repeats`` runs, and its result."""
    best, out = np.inf, None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn(*args)
        best = min(best, time.perf_counter() - t0)
    return best, out


def scipy_lyapunov_pair(A, B, C):
    P = scipy.linalg.solve_continuous_lyapunov(A, -B @ B.T)
    Q = scipy.linalg.solve_continuous_lyapunov(A.T, -C.T @ C)
    return P, Q


def scipy_riccati_pair(A, B, C, R):
    P = scipy.linalg.solve_continuous_are(A.T, C.T, B @ B.T, np.eye(C.shape[0]))
    Q = scipy.linalg.solve_continuous_are(A, B, C.T @ C, R)
    return P, Q


def normalized(values: np.ndarray, k: int = 12) -> str:
    """The first k values over the largest finite one; inf stays inf (a mode kept exactly)."""
    finite = values[np.isfinite(values)]
    return ", ".join("inf" if np.isinf(v) else f"{v / finite[0]:.5g}" for v in values[:k])


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[101, 1000])
    parser.add_argument("--repeats", type=int, default=5, help="best of; 1 above n = 500")
    parser.add_argument("--scipy-care-max-n", type=int, default=500,
                        help="skip SciPy's Riccati solver above this n (n = 1000 takes minutes)")
    args = parser.parse_args(argv)

    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs,"
          f" OPENBLAS_NUM_THREADS={os.environ.get('OPENBLAS_NUM_THREADS', 'unset')}", flush=True)
    rows, values = [], {}
    for n in args.sizes:
        repeats = args.repeats if n <= 500 else 1
        for name, (A, B, C, R) in (("random", random_stable(n)), ("burgers", burgers_linear(n))):
            t_bt, bt = best_time(repeats, balanced_truncation, A, B, C, ORDER)
            t_lqg, lqg = best_time(repeats, lqg_balanced_truncation, A, B, C, ORDER, R)
            t_lyap, scipy_gramians = best_time(repeats, scipy_lyapunov_pair, A, B, C)
            t_care = "skipped"
            if n <= args.scipy_care_max_n:
                t_care = f"{best_time(repeats, scipy_riccati_pair, A, B, C, R)[0]:.3f}"
            rows.append(f"| {name} | {n} | {t_bt:.3f} | {t_lqg:.3f} | {t_lyap:.3f} | {t_care} |")
            values[name, n] = bt.singular_values, lqg.singular_values, scipy_gramians
            print(f"done: {name} n={n}", flush=True)

    print(f"\nTimes in seconds, reduction to order {ORDER} (best of {args.repeats}; 1 run above"
          f" n = 500); load average now {os.getloadavg()[0]:.2f}\n")
    print("| problem | n | ours BT | ours LQG-BT | SciPy Lyapunov x2 | SciPy CARE x2 |")
    print("|---|---|---|---|---|---|")
    print("\n".join(rows))
    for n in args.sizes:
        hsv, lqg, (P, Q) = values["burgers", n]
        ranges = [np.linalg.eigvalsh(0.5 * (X + X.T))[[0, -1]] for X in (P, Q)]
        print(f"\nBurgers n={n}: SciPy's Lyapunov 'Gramians' have eigenvalues in"
              f" [{ranges[0][0]:.3g}, {ranges[0][1]:.3g}] (P), [{ranges[1][0]:.3g},"
              f" {ranges[1][1]:.3g}] (Q): the equations are singular")
        print(f"Burgers n={n}, first 12 normalized Hankel singular values (inf: mean mode,"
              f" kept exactly):\n  {normalized(hsv)}")
        print(f"Burgers n={n}, first 12 normalized LQG characteristic values (R = 1e3 I):"
              f"\n  {normalized(lqg)}")


if __name__ == "__main__":
    main()

"""Sparse (descriptor) Burgers FOM: build cost, backward-Euler rollout, banded linearization.

    PYTHONPATH=. OMP_NUM_THREADS=1 python benchmarks/bench_sparse_fom.py [--sizes 1e5 1e6]
        [--steps 500] [--repeat 1] [--no-lin]

(PYTHONPATH=. from the repository root times this checkout, not an installed copy.)

Setup: ε = 5e-4, m = 5, Galerkin inputs, z0 = "sin", dt = 0.01, backward Euler, one thread,
the control u_i(t) = 0.1 sin(i t), i = 1..m, t = k dt.  Each size runs in a fresh subprocess
so that its peak RSS is its own; with --repeat r the rollout runs r times and the best is shown.
Columns: n | build s | peak MB (process peak RSS, the trajectory X included) | rollout s |
Newton iterations/step | max |x| over the trajectory.
Then the banded linearization (dense A_k, B_k of all N steps by cyclic tridiagonal solves,
the per-iteration Jacobian cost of a FOM iLQR) at n = 401, 801, 1601 over --lin-steps steps.
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time

import torch


def _rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def one(n: int, steps: int, repeat: int = 1) -> dict:
    import torch_ilqr as ti
    from torch_ilqr.systems.burgers import Burgers

    torch.set_num_threads(1)
    t = time.perf_counter()
    sys_ = Burgers(n, 5, 5e-4, z0="sin", input_matrix="galerkin", sparse=True)
    x0 = sys_.x0
    build = time.perf_counter() - t
    t_k = 0.01 * torch.arange(steps, dtype=torch.float64)[:, None]
    U = 0.1 * torch.sin(torch.arange(1, 6, dtype=torch.float64) * t_k)
    best = float("inf")
    for _ in range(repeat):
        dyn = ti.discretize(sys_, 0.01, "backward_euler")
        X = None  # free the previous trajectory before the next one
        t = time.perf_counter()
        X = dyn.rollout(x0, U)
        best = min(best, time.perf_counter() - t)
    peak = _rss_mb()
    rows = X.unbind(-2)  # per-state reductions: no temporary the size of X
    return dict(n=n, build=build, peak=peak, rollout=best,
                finite=all(bool(torch.isfinite(x).all()) for x in rows),
                its=dyn.newton_iterations / dyn.implicit_steps,
                xmax=max(float(x.abs().max()) for x in rows))


def linearization(n: int, steps: int) -> float:
    import torch_ilqr as ti
    from torch_ilqr.systems.burgers import Burgers

    sys_ = Burgers(n, 5, 5e-4, sparse=True)
    dyn = ti.discretize(sys_, 0.01, "backward_euler")
    U = torch.zeros(steps, 5, dtype=torch.float64)
    X = dyn.rollout(sys_.x0, U)
    t = time.perf_counter()
    dyn.linearize(X, U)
    return time.perf_counter() - t


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--sizes", type=float, nargs="+", default=[1e4, 1e5, 1e6])
    p.add_argument("--steps", type=int, default=500)
    p.add_argument("--lin-sizes", type=int, nargs="+", default=[401, 801, 1601])
    p.add_argument("--lin-steps", type=int, default=50)
    p.add_argument("--repeat", type=int, default=1)
    p.add_argument("--no-lin", action="store_true", help="skip the banded linearization table")
    p.add_argument("--one", type=int, help=argparse.SUPPRESS)
    a = p.parse_args()
    if a.one:
        print(json.dumps(one(a.one, a.steps, a.repeat)))
        return
    print(f"n | build s | peak MB | rollout N={a.steps} s | Newton its/step | max |x|")
    for n in (int(s) for s in a.sizes):
        out = subprocess.run([sys.executable, __file__, "--one", str(n), "--steps", str(a.steps),
                              "--repeat", str(a.repeat)],
                             capture_output=True, text=True, check=True)
        r = json.loads(out.stdout.strip().splitlines()[-1])
        flag = "" if r["finite"] else " (non-finite!)"
        print(f"{n} | {r['build']:.3f} | {r['peak']:.0f} | {r['rollout']:.2f}{flag} | "
              f"{r['its']:.2f} | {r['xmax']:.6f}", flush=True)
    if a.no_lin:
        return
    torch.set_num_threads(1)
    print(f"\nn | banded linearization of N={a.lin_steps} steps s | s per step")
    for n in a.lin_sizes:
        s = linearization(n, a.lin_steps)
        print(f"{n} | {s:.2f} | {s / a.lin_steps:.4f}")


if __name__ == "__main__":
    main()

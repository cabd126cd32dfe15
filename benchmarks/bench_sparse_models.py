"""2-D Burgers (scikit-fem P1, ``problems_fem.burgers2d``) as a SparseQuadraticSystem: build time,
backward-Euler rollout time for N steps, iterations, factorizations, solves and memory, per
state count, step mode (``sparse_backward_euler.MODES``) and direct solver (``BACKENDS``;
"pardiso" needs the optional pypardiso).  One thread.  Needs the extra ``fem``.

    OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 python benchmarks/bench_sparse_models.py \
        --sides 102 318 --steps 100 --modes newton chord newton_krylov --backends superlu pardiso
"""

from __future__ import annotations

import argparse
import itertools
import os
import resource
import time
import tracemalloc

os.environ.setdefault("OMP_NUM_THREADS", "1")

import torch  # noqa: E402

from torch_ilqr import problems_fem  # noqa: E402
from torch_ilqr.dynamics import discretize  # noqa: E402
from torch_ilqr.systems.sparse_backward_euler import SparseBackwardEulerNewton  # noqa: E402


def run(n_side: int, steps: int, mode: str, backend: str, dt: float, newton_tol: float
        ) -> dict:
    tracemalloc.start()
    t0 = time.perf_counter()
    problem = problems_fem.burgers2d(n_side=n_side, horizon=steps, dt=dt)
    build = time.perf_counter() - t0
    system = problem.system
    dynamics = discretize(system, dt, "backward_euler", newton_tol=newton_tol)
    newton = SparseBackwardEulerNewton(system, dt, mode=mode, backend=backend)
    system._newton = ((float(dt), "auto"), newton)  # the solver this run measures
    U = 0.5 * torch.ones(steps, system.control_dim, dtype=torch.float64)
    t0 = time.perf_counter()
    X = dynamics.rollout(problem.x0, U)
    rollout = time.perf_counter() - t0
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    assert torch.isfinite(X).all(), "a Newton solve failed"
    return dict(n=system.state_dim, nnz_A=system.A_sparse.nnz,
                nnz_H=int(system.quadratic.values.numel()), mode=mode, backend=backend,
                newton_tol=newton_tol, build_s=build, rollout_s=rollout,
                s_per_step=rollout / steps, newton_its=dynamics.newton_iterations,
                factorizations=newton.factorizations, solves=newton.solves,
                peak_MiB=peak / 2**20,
                maxrss_MiB=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--sides", type=int, nargs="+", default=[33, 102, 318])
    parser.add_argument("--steps", type=int, default=100)
    parser.add_argument("--dt", type=float, default=0.01)
    parser.add_argument("--modes", nargs="+", default=["newton", "chord", "newton_krylov"])
    parser.add_argument("--backends", nargs="+", default=["superlu", "pardiso"])
    parser.add_argument("--newton-tol", type=float, default=1e-12)
    args = parser.parse_args()
    torch.set_num_threads(1)
    head = ("n", "nnz_A", "nnz_H", "mode", "backend", "newton_tol", "build_s", "rollout_s",
            "s_per_step", "newton_its", "factorizations", "solves", "peak_MiB", "maxrss_MiB")
    print(f"steps={args.steps} dt={args.dt} load average {os.getloadavg()[0]:.2f}")
    print(" | ".join(head))
    for side in args.sides:
        for mode, backend in itertools.product(args.modes, args.backends):
            row = run(side, args.steps, mode, backend, args.dt, args.newton_tol)
            print(" | ".join(f"{row[k]:.3g}" if isinstance(row[k], float) else str(row[k])
                             for k in head), flush=True)


if __name__ == "__main__":
    main()

"""Time per gradient through an iLQR solve: torch_ilqr's implicit gradients (forward solve +
backward) against unrolled autograd through the same iterations and mpc.pytorch's backward.

Problems (benchmarks/problems.py, explicit Euler, float64, CPU): the pendulum (N = 100) at
B = 1 and 1024, and a Burgers ROM: BT of torch_ilqr's FE Burgers model (n = 101, Galerkin B,
ν = 0.01) at r = 5, N = 100, dt = 0.01, J = Σ ½(x_rᵀ Q_r x_r + u ᵀ u) + ½ x_rNᵀ Q_r x_rN.
Loss: Σ w ⊙ U (fixed random w); gradients w.r.t. x0 (B, n) and a scale s on R (R = s R_0).
Columns: forward (solve with the autograd hook), backward, their ratio, the no-grad solve
time, each method's gradient w.r.t. x0 relative to the implicit one, and how far mpc.pytorch's
solution is from torch_ilqr's.

    OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 .venv-peers/bin/python -m benchmarks.bench_gradients
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

import torch_ilqr as ti
from benchmarks import problems as bp
from benchmarks.solvers import mpc_solver
from benchmarks.solvers.torch_ilqr_solver import build
from torch_ilqr import problems as tp
from torch_ilqr.solvers import implicit as implicit


def rom_problem(horizon: int = 100) -> bp.Problem:
    """The r = 5 BT ROM of the FE Burgers model as a benchmark Problem (dense A, G, B)."""
    p = tp.burgers(n=101, m=5, viscosity=0.01, input_matrix="galerkin", dt=0.01,
                   horizon=horizon, method="euler", input_weight=1.0, sparse=False)
    rom = tp.reduce(p, tp.balance(p, "bt", order=5))
    s, c = rom.system, rom.cost
    def arr(t):
        return t.detach().numpy().copy()

    return bp.Problem("burgers_rom5", bp.QuadraticModel(arr(s.A), arr(s.G.dense()), arr(s.B)),
                      arr(rom.x0), 0.01, horizon, 0.5 * arr(c.Q), 0.5 * arr(c.R),
                      0.5 * arr(c.Qf))


def _best(runs: list[dict]) -> dict:
    """The first run's results with every timing the minimum over the runs."""
    out = dict(runs[0])
    for k, v in out.items():
        if isinstance(v, float):
            out[k] = min(r[k] for r in runs)
    return out


def _timed(fn):
    t = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t


def run_torch_ilqr(problem, x0_np, w, tol):
    dyn, cost0 = build(problem)
    s = torch.tensor(1.0, dtype=torch.float64, requires_grad=True)
    x0 = torch.as_tensor(x0_np).requires_grad_(True)
    U0 = torch.zeros(x0.shape[0], problem.horizon, problem.control_dim, dtype=torch.float64)

    def solver():
        cost = ti.QuadraticCost(cost0.Q, s * cost0.R, cost0.Qf)
        return ti.ILQR(dyn, cost, tol=tol, line_search=True, max_iter=500)

    with torch.no_grad():
        plain, t_plain = _timed(lambda: solver().solve(x0, U0))
    res, t_fwd = _timed(lambda: solver().solve(x0, U0))
    grads, t_bwd = _timed(lambda: torch.autograd.grad((res.U * w).sum(), (x0, s)))
    iters = int(res.iterations.max())
    # unrolled: the same number of full Gauss-Newton steps from the same start, recorded
    sol = solver()
    (_, Uu, _), t_ufwd = _timed(lambda: implicit.unrolled(sol, x0, U0, iters))
    ugrads, t_ubwd = _timed(lambda: torch.autograd.grad((Uu * w).sum(), (x0, s)))
    ok = bool(res.ok().all())
    return dict(fwd=t_fwd, bwd=t_bwd, plain=t_plain, iters=iters, ok=ok, g=grads,
                ufwd=t_ufwd, ubwd=t_ubwd, ug=ugrads, U=res.U.detach())


def run_mpc(problem, x0_np, w, eps=1e-8, max_iter=200):
    from mpc import mpc
    from mpc.mpc import QuadCost

    dx = mpc_solver._dynamics_module(problem)
    C, c = mpc_solver._quad_cost(problem)
    n, m, N = problem.state_dim, problem.control_dim, problem.horizon
    s = torch.tensor(1.0, dtype=torch.float64, requires_grad=True)
    scale = torch.ones(n + m, dtype=torch.float64)
    x0 = torch.as_tensor(x0_np).requires_grad_(True)

    def forward():
        sc = torch.cat([scale[:n], s * scale[n:]])
        Cs = C * torch.sqrt(sc[:, None] * sc[None, :])  # s on the R block only
        ctrl = mpc.MPC(n, m, N + 1, u_lower=None, u_upper=None, lqr_iter=max_iter,
                       grad_method=mpc.GradMethods.ANALYTIC, verbose=-1, eps=eps,
                       n_batch=x0.shape[0], exit_unconverged=False, detach_unconverged=False,
                       backprop=False, not_improved_lim=5, best_cost_eps=0.0)
        _, u, _ = ctrl(x0, QuadCost(Cs, c), dx)
        return u[:N].permute(1, 0, 2)

    U, t_fwd = _timed(forward)
    grads, t_bwd = _timed(lambda: torch.autograd.grad((U * w).sum(), (x0, s)))
    return dict(fwd=t_fwd, bwd=t_bwd, g=grads, U=U.detach())


def fd_check(problem, x0_np, w, g_x0, h=1e-5):
    """Directional central difference of Σ w ⊙ U w.r.t. x0 (re-solves at tol 1e-13 plus 20
    full Gauss-Newton steps) and the relative error of g_x0 along it."""
    dyn, cost = build(problem)
    solver = ti.ILQR(dyn, cost, tol=1e-13, line_search=True, max_iter=500)
    d = torch.randn(x0_np.shape, generator=torch.Generator().manual_seed(1), dtype=torch.float64)
    x0 = torch.as_tensor(x0_np)
    U0 = torch.zeros(x0.shape[0], problem.horizon, problem.control_dim, dtype=torch.float64)
    with torch.no_grad():
        vals = []
        for sgn in (1, -1):
            xs = x0 + sgn * h * d
            _, U, _ = implicit.unrolled(solver, xs, solver.solve(xs, U0).U, 20)
            vals.append(float((U * w).sum()))
    fd = (vals[0] - vals[1]) / (2 * h)
    return abs(float((g_x0 * d).sum()) - fd) / abs(fd)


def _rel(a, b):
    return float((a - b).norm() / b.norm())


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batches", type=int, nargs="+", default=[1, 1024])
    ap.add_argument("--problems", nargs="+", default=["pendulum", "burgers_rom5"])
    ap.add_argument("--no-mpc", action="store_true")
    ap.add_argument("--tol", type=float, default=1e-12)
    ap.add_argument("--repeats", type=int, default=3, help="timings: best of this many")
    ap.add_argument("--mpc-repeats", type=int, default=1,
                    help="mpc.pytorch runs (~2 min per solve at B = 1024 here)")
    args = ap.parse_args(argv)
    have_mpc = not args.no_mpc and mpc_solver.available() is None
    makers = {"pendulum": bp.pendulum, "burgers_rom5": rom_problem}
    fd_errors = []
    print("| problem | B | iters | ok | no-grad solve s | fwd s | bwd s | bwd/fwd | unrolled "
          "fwd s | unrolled bwd s | speed-up fwd+bwd | speed-up bwd | ‖g_unr−g‖/‖g‖ | "
          "mpc fwd s | mpc bwd s | ‖g_mpc−g‖/‖g‖ | ‖U_mpc−U‖/‖U‖ |")
    print("|" + "---|" * 17)
    for name in args.problems:
        problem = makers[name]()
        for B in args.batches:
            x0 = problem.initial_states(B)
            g = torch.Generator().manual_seed(0)
            w = torch.randn(B, problem.horizon, problem.control_dim, generator=g,
                            dtype=torch.float64)
            r = _best([run_torch_ilqr(problem, x0, w, args.tol) for _ in range(args.repeats)])
            unr = r["ufwd"] + r["ubwd"]
            row = [name, B, r["iters"], r["ok"], f"{r['plain']:.3f}", f"{r['fwd']:.3f}",
                   f"{r['bwd']:.3f}", f"{r['bwd'] / r['fwd']:.2f}", f"{r['ufwd']:.3f}",
                   f"{r['ubwd']:.3f}", f"{unr / (r['fwd'] + r['bwd']):.1f}x",
                   f"{r['ubwd'] / r['bwd']:.1f}x",
                   f"{_rel(r['ug'][0], r['g'][0]):.1e}"]
            if have_mpc:
                mres = _best([run_mpc(problem, x0, w) for _ in range(args.mpc_repeats)])
                row += [f"{mres['fwd']:.3f}", f"{mres['bwd']:.3f}",
                        f"{_rel(mres['g'][0], r['g'][0]):.1e}", f"{_rel(mres['U'], r['U']):.1e}"]
                if B == 1:
                    fd_errors.append((name, fd_check(problem, x0, w, r["g"][0]),
                                      fd_check(problem, x0, w, mres["g"][0])))
            else:
                row += ["n/a"] * 4
            print("| " + " | ".join(str(v) for v in row) + " |", flush=True)
    for name, e_imp, e_mpc in fd_errors:
        print(f"{name}, B = 1: d/dx0 along a random direction vs central differences of "
              f"re-solves: implicit {e_imp:.1e}, mpc.pytorch {e_mpc:.1e} (relative)")


if __name__ == "__main__":
    np.set_printoptions(precision=3)
    main()

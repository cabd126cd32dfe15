"""Control bounds |u| <= u_max on the thesis pendulum (benchmarks.problems.pendulum): torch_ilqr
bounded vs unbounded at one batch, and beside it crocoddyl's SolverBoxFDDP and mpc.pytorch's
box-DDP (``MPC(u_lower, u_upper)``) on the same bounded problem, all costs re-scored by the
shared NumPy rollout (``benchmarks.rescore``).  Prints a markdown table.  ``--time-parallel``
adds the time-parallel mode (``ILQR(..., time_parallel=True)``) unbounded and bounded rows.

    OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 python -m benchmarks.bench_bounds --batch 1024

``--side-by-side``: instead, bounded vs unbounded sequential solves at batch 1 and
``--batch``, interleaved in one process (median of ``--repeats``): |u| <= half the peak of
the unbounded optimum from zero controls (or ``--u-max``), x0 = (π, 0) for every member,
random initial controls (seeded) clamped into the box, the same U0 for both solves.  The
bounded solve runs with the compiled box-DDP backward pass (``backward="auto"``) and with
the batched torch sweep (``backward="torch"``, the bounded path before it was compiled).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from benchmarks import problems, rescore


def torch_ilqr(problem, x0, u_max, bounded: bool, tol: float, time_parallel: bool = False):
    import torch

    import torch_ilqr as ti
    from benchmarks.solvers.torch_ilqr_solver import build

    dyn, cost = build(problem)
    bounds = dict(u_lower=-u_max, u_upper=u_max) if bounded else {}
    solver = ti.ILQR(dyn, cost, tol=tol, line_search=True, max_iter=1000,
                     time_parallel=time_parallel, **bounds)
    x = torch.as_tensor(x0)
    U0 = torch.zeros(x.shape[0], problem.horizon, problem.control_dim, dtype=torch.float64)
    start = time.perf_counter()
    res = solver.solve(x, U0)
    return time.perf_counter() - start, res.U.numpy(), res.iterations.numpy()


def side_by_side(problem, batches, u_max, tol: float, repeats: int, seed: int = 0) -> None:
    """Print the bounded / unbounded table of ``--side-by-side`` (see the module docstring)."""
    import torch

    import torch_ilqr as ti
    from benchmarks.solvers.torch_ilqr_solver import build

    dyn, cost = build(problem)
    N, m = problem.horizon, problem.control_dim
    x_nominal = torch.as_tensor(problem.initial_states(1)[0])
    free = ti.ILQR(dyn, cost, tol=tol, line_search=True, max_iter=1000)
    if u_max is None:
        u_max = 0.5 * float(free.solve(x_nominal, torch.zeros(N, m)).U.abs().max())
    solvers = {"unbounded": free}
    for backward in ("torch", "auto"):
        solvers[f"bounded ({backward})"] = ti.ILQR(dyn, cost, tol=tol, line_search=True,
                                                   max_iter=1000, u_lower=-u_max,
                                                   u_upper=u_max, backward=backward)
    gen = torch.Generator().manual_seed(seed)
    print(f"pendulum N={N}, |u| <= {u_max:.6g}, tol={tol:g}, U0 = randn clamped, median of "
          f"{repeats} interleaved runs")
    print("| batch | solve | ms | mean iters | max iters | mean J | × unbounded |")
    print("|---|---|---|---|---|---|---|")
    for batch in batches:
        U0 = torch.randn(batch, N, m, generator=gen, dtype=torch.float64).clamp(-u_max, u_max)
        x0 = x_nominal.expand(batch, -1)
        for s in solvers.values():  # warm-up (numba compilation, allocator)
            s.solve(x0[:1], U0[:1])
        times = {name: [] for name in solvers}
        results = {}
        for _ in range(repeats):
            for name, s in solvers.items():
                start = time.perf_counter()
                results[name] = s.solve(x0, U0)
                times[name].append(time.perf_counter() - start)
        base = float(np.median(times["unbounded"]))
        for name, res in results.items():
            t = float(np.median(times[name]))
            print(f"| {batch} | {name} | {1e3 * t:.1f} | {res.iterations.double().mean():.2f} "
                  f"| {int(res.iterations.max())} | {res.cost.mean():.10g} | {t / base:.2f} |")
        a, b = results["bounded (auto)"], results["bounded (torch)"]
        gap = float(((a.cost - b.cost).abs() / b.cost.abs()).max())
        print(f"| {batch} | compiled vs torch sweep: max rel. J gap {gap:.1e}, max abs U gap "
              f"{float((a.U - b.U).abs().max()):.1e}, same iterations "
              f"{bool((a.iterations == b.iterations).all())} | | | | | |", flush=True)


def crocoddyl_box_fddp(problem, x0, u_max, tol: float):
    import crocoddyl

    from benchmarks.solvers.crocoddyl_solver import _action_model_class

    Action = _action_model_class()
    running = Action(problem, terminal=False)
    running.u_lb = -u_max * np.ones(problem.control_dim)
    running.u_ub = u_max * np.ones(problem.control_dim)
    shooting = crocoddyl.ShootingProblem(x0[0].copy(), [running] * problem.horizon,
                                         Action(problem, terminal=True))
    solver = crocoddyl.SolverBoxFDDP(shooting)
    solver.th_stop = tol
    us0 = [np.zeros(problem.control_dim) for _ in range(problem.horizon)]
    U = np.empty((x0.shape[0], problem.horizon, problem.control_dim))
    iters = np.empty(x0.shape[0], dtype=int)
    start = time.perf_counter()
    for b in range(x0.shape[0]):
        shooting.x0 = x0[b]
        solver.solve(shooting.rollout(us0), us0, 1000, True, 1e-9)
        U[b], iters[b] = np.asarray(solver.us), solver.iter
    return time.perf_counter() - start, U, iters


def mpc_box_ddp(problem, x0, u_max, eps: float):
    import torch
    from mpc import mpc

    from benchmarks.solvers.mpc_solver import _dynamics_module, _quad_cost

    B, N, m = x0.shape[0], problem.horizon, problem.control_dim
    lo = torch.full((N + 1, B, m), -u_max, dtype=torch.float64)
    solver = mpc.MPC(problem.state_dim, m, N + 1, u_lower=lo, u_upper=-lo, lqr_iter=1000,
                     grad_method=mpc.GradMethods.ANALYTIC, verbose=-1, eps=eps, n_batch=B,
                     exit_unconverged=False, detach_unconverged=False, backprop=False,
                     best_cost_eps=0.0)
    start = time.perf_counter()
    with torch.no_grad():
        _, u, _ = solver(torch.as_tensor(x0), _quad_cost(problem), _dynamics_module(problem))
    return time.perf_counter() - start, u[:N].permute(1, 0, 2).numpy(), None


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--batch", type=int, default=1024)
    p.add_argument("--peer-batch", type=int, default=16, help="members for the peers")
    p.add_argument("--u-max", type=float, default=None,
                   help="the bound (default 5; with --side-by-side half the free peak)")
    p.add_argument("--tol", type=float, default=1e-10)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--no-peers", action="store_true", help="torch_ilqr rows only")
    p.add_argument("--time-parallel", action="store_true",
                   help="also the time-parallel mode, unbounded and bounded")
    p.add_argument("--side-by-side", action="store_true",
                   help="bounded vs unbounded sequential solves at batch 1 and --batch")
    args = p.parse_args(argv)
    problem = problems.pendulum()
    if args.side_by_side:
        side_by_side(problem, (1, args.batch), args.u_max, args.tol, args.repeats)
        return
    args.u_max = 5.0 if args.u_max is None else args.u_max
    x0 = problem.initial_states(args.batch)
    rows = []

    def record(name, batch, fn):
        runs = [fn() for _ in range(args.repeats)]
        t = float(np.median([r[0] for r in runs]))
        _, U, iters = runs[0]
        J = rescore.rescore(problem, x0[:batch], U)
        viol = float(np.maximum(np.abs(U) - args.u_max, 0).max())
        it = "" if iters is None else f"{np.mean(iters):.1f}"
        per_it = "" if iters is None else f"{1e3 * t / batch / max(iters.max(), 1):.3f}"
        rows.append((name, batch, t, 1e3 * t / batch, it, per_it, float(np.mean(J)), viol))

    record("torch_ilqr unbounded", args.batch,
           lambda: torch_ilqr(problem, x0, args.u_max, False, args.tol))
    record("torch_ilqr bounded", args.batch,
           lambda: torch_ilqr(problem, x0, args.u_max, True, args.tol))
    xp = x0[: args.peer_batch]
    if args.time_parallel:
        record("torch_ilqr time-parallel unbounded", args.batch,
               lambda: torch_ilqr(problem, x0, args.u_max, False, args.tol, True))
        record("torch_ilqr time-parallel bounded", args.batch,
               lambda: torch_ilqr(problem, x0, args.u_max, True, args.tol, True))
    record("torch_ilqr bounded", args.peer_batch,
           lambda: torch_ilqr(problem, xp, args.u_max, True, args.tol))
    if args.time_parallel:
        record("torch_ilqr time-parallel bounded", args.peer_batch,
               lambda: torch_ilqr(problem, xp, args.u_max, True, args.tol, True))
    peers = () if args.no_peers else (
        ("crocoddyl BoxFDDP", lambda: crocoddyl_box_fddp(problem, xp, args.u_max, 1e-16)),
        ("mpc.pytorch box-DDP", lambda: mpc_box_ddp(problem, xp, args.u_max, 1e-8)))
    for name, fn in peers:
        try:
            record(name, args.peer_batch, fn)
        except ImportError as exc:
            rows.append((f"{name} (not installed: {exc})", args.peer_batch) + (float("nan"),) * 2
                        + ("", "") + (float("nan"),) * 2)
    print(f"pendulum N={problem.horizon}, |u| <= {args.u_max}, tol={args.tol:g}, median of "
          f"{args.repeats}")
    print("| solver | batch | time (s) | ms / problem | mean iters | ms / problem / iter "
          "(batch's iters) | mean J (rescored) | max bound violation |")
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r[0]} | {r[1]} | {r[2]:.3f} | {r[3]:.2f} | {r[4]} | {r[5]} | {r[6]:.6g} | "
              f"{r[7]:.1e} |")
    ratio = rows[1][3] / rows[0][3]
    per_iter = float(rows[1][5]) / float(rows[0][5])
    print(f"\nbounded / unbounded at batch {args.batch}: {ratio:.2f}x per problem, "
          f"{per_iter:.2f}x per problem and iteration")
    if args.time_parallel:
        print(f"time-parallel bounded / sequential bounded per problem: batch {args.batch} "
              f"{rows[3][3] / rows[1][3]:.2f}x, batch {args.peer_batch} "
              f"{rows[5][3] / rows[4][3]:.2f}x")


if __name__ == "__main__":
    main()

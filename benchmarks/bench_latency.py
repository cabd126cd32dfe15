"""Single-problem latency: the sequential and the time-parallel iLQR side by side.

Cases (float64, ``ILQR(tol=1e-10, line_search=True)``, from zero controls unless noted):
  pendulum        N = 100, explicit Euler, batch 1
  pendulum_b1024  the same, batch 1024 (x0 + 0.01 N(0, I)), time per problem
  rom5            Burgers BT ROM r = 5 of the n = 101 model, N = 500, backward Euler, batch 1
  mpc_rom5        one MPC re-solve on that ROM, H = 50: from x_1 of the H = 50 plan, warm-started
                  with the plan shifted by one step (the time-parallel modes also with its
                  states, ``solve(..., X0=...)``, as ``ti.MPC`` does)
  fom101          the n = 101 Burgers model itself, N = 500, backward Euler, batch 1
Modes: sequential (on a CPU with numba its backward pass compiled, ``ILQR(backward="auto")``),
sequential-torch (``backward="torch"``: the batched torch sweep), time-parallel
(``TimeParallel()``: on a CPU with numba its LQ subproblems by the compiled Riccati
recursion) and time-parallel-scan (``lq_method="scan"``, the associative scans).  Each
cell: one warm-up solve, then the median of ``--repeats`` timed solves (one only when a
solve takes longer than ``--long-seconds``).  ``--lq`` prints
instead the LQ subproblem alone, ``solve_lq`` compiled against scanned, over state sizes;
``--backward`` the sequential backward pass alone, compiled (dense and CSC) against torch.
``--grid`` times the grid behind ``time_parallel="auto"`` (docs/time_parallel.md, "Choosing
the mode"): sequential against the time-parallel mode auto would run
(``TimeParallel(init="rollout")``) over problems, state sizes and batch sizes, the two
interleaved, median of ``--repeats``; mode "auto" runs ``ILQR``'s default.
Run with OMP_NUM_THREADS=1 on a quiet machine:

    OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 python benchmarks/bench_latency.py
    OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 python benchmarks/bench_latency.py --lq
    OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 python benchmarks/bench_latency.py --backward
    OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 python benchmarks/bench_latency.py --grid
    python benchmarks/bench_latency.py --threads   # torch's threads; alone, then beside a
                                                   # busy neighbour process
    python benchmarks/bench_latency.py --cases pendulum rom5 --device cuda
"""

from __future__ import annotations

import argparse
import functools
import os
import statistics
import time

import torch

import torch_ilqr as ti
from torch_ilqr.lq.parallel import solve_lq
from torch_ilqr.lq.riccati import backward_pass

CASES = ("pendulum", "pendulum_b1024", "rom5", "mpc_rom5", "fom101")
MODES = {"sequential": {"time_parallel": False},
         "sequential-torch": {"time_parallel": False, "backward": "torch"},
         "time-parallel": {"time_parallel": ti.TimeParallel()},
         "time-parallel-scan": {"time_parallel": ti.TimeParallel(lq_method="scan")},
         "auto": {"time_parallel": "auto"}}
BACKWARD_SIZES = ((1, 100, 2, 1), (1, 500, 5, 1), (1, 500, 20, 2), (1, 500, 101, 5),
                  (64, 100, 2, 1), (16, 100, 101, 5))
LQ_SIZES = ((1, 500, 2, 1), (1, 500, 5, 1), (1, 500, 16, 2), (1, 500, 32, 4), (1, 500, 101, 12),
            (64, 100, 2, 1), (64, 100, 5, 1), (64, 100, 16, 2))


GRID = (("pendulum", 1), ("pendulum", 16), ("pendulum", 256), ("pendulum", 1024),
        ("pendulum+grad", 1), ("rom5", 1), ("rom5", 16), ("rom5", 64), ("rom20", 1),
        ("rom32", 1), ("rom32", 16))
GRID_MODES = {"sequential": False, "time-parallel": ti.TimeParallel(init="rollout")}


@functools.cache
def _burgers(horizon: int, order: int = 5):
    fom = ti.problems.burgers(n=101, horizon=horizon)
    return fom, ti.problems.reduce(fom, ti.problems.balance(fom, order=order))


def case(name: str, device: str):
    """(dynamics, cost, x0, U0, batch, X0) of a case, on ``device``; X0 the warm start's
    states (mpc_rom5) or None."""
    X0 = None
    if name.startswith("pendulum"):
        p = ti.problems.pendulum()
        batch = 1024 if name.endswith("b1024") else 1
        g = torch.Generator().manual_seed(0)
        x0 = p.x0 if batch == 1 else p.x0 + 0.01 * torch.randn(batch, 2, generator=g)
        U0 = p.zero_controls()
    elif name == "fom101":
        p, _ = _burgers(500)
        x0, U0, batch = p.x0, p.zero_controls(), 1
    elif name == "rom5":
        _, p = _burgers(500)
        x0, U0, batch = p.x0, p.zero_controls(), 1
    else:  # mpc_rom5: the re-solve after one applied step
        _, p = _burgers(50)
        plan = ti.ILQR(p.dynamics, p.cost, tol=1e-10, line_search=True).solve(
            p.x0, p.zero_controls())
        x0, U0, batch = plan.X[1], torch.cat([plan.U[1:], plan.U[-1:]]), 1
        X0 = torch.cat([plan.X[1:], p.dynamics.step(plan.X[-1], plan.U[-1])[None]]).to(device)
    return (p.dynamics.to(device), p.cost.to(device), x0.to(device), U0.to(device), batch, X0)


def measure(name: str, options: dict, repeats: int, long_seconds: float, device: str) -> dict:
    dyn, cost, x0, U0, batch, X0 = case(name, device)
    solver = ti.ILQR(dyn, cost, tol=1e-10, line_search=True, **options)
    warm = {} if solver.time_parallel is None or X0 is None else {"X0": X0}

    def run():
        t = time.perf_counter()
        res = solver.solve(x0, U0, **warm)
        if device.startswith("cuda"):
            torch.cuda.synchronize()
        return res, time.perf_counter() - t

    res, first = run()  # warm-up (timed only to decide on repeats)
    times = []
    for _ in range(repeats if first < long_seconds else 1):
        res, t = run()
        times.append(t)
    return {"time": statistics.median(times), "batch": batch, "res": res}


def _fmt(t: float) -> str:
    return f"{t * 1e3:.3g} ms" if t < 1 else f"{t:.2f} s"


def _median_time(repeats: int, fn, *args, **kwargs) -> float:
    """Median wall time of ``repeats`` calls of fn(*args, **kwargs) after one warm-up call."""
    fn(*args, **kwargs)
    runs = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn(*args, **kwargs)
        runs.append(time.perf_counter() - t)
    return statistics.median(runs)


def lq_table(repeats: int) -> None:
    """The LQ subproblem with defects alone (random data), compiled against scanned."""
    print("| members | N | n | m | compiled | scan | scan / compiled |")
    print("|---|---|---|---|---|---|---|")
    g = torch.Generator().manual_seed(0)
    for Bn, N, n, m in LQ_SIZES:
        Q, R = torch.eye(n), torch.eye(m)
        args = (torch.randn(Bn, N, n, n, generator=g) / n ** 0.5, torch.randn(Bn, N, n, m,
                generator=g), torch.randn(Bn, N, n, generator=g), Q, R, Q,
                torch.randn(Bn, N, n, generator=g), torch.randn(Bn, N, m, generator=g),
                torch.randn(Bn, n, generator=g))
        times = {method: _median_time(repeats, solve_lq, *args, method=method)
                 for method in ("compiled", "scan")}
        print(f"| {Bn} | {N} | {n} | {m} | {_fmt(times['compiled'])} | {_fmt(times['scan'])} | "
              f"{times['scan'] / times['compiled']:.1f} |", flush=True)


def backward_table(repeats: int) -> None:
    """iLQR's backward pass alone (random data): the compiled sweep, dense and with A's
    nonzeros in CSC form (a periodic tridiagonal A, as burgers101's), against the torch sweep."""
    print("| members | N | n | m | A | torch | compiled | torch / compiled |")
    print("|---|---|---|---|---|---|---|---|")
    g = torch.Generator().manual_seed(0)
    for Bn, N, n, m in BACKWARD_SIZES:
        for structure in ("dense", "tridiagonal") if n >= 12 else ("dense",):
            A = torch.randn(Bn, N, n, n, generator=g) / n ** 0.5
            if structure == "tridiagonal":
                i = torch.arange(n)
                band = (i[:, None] - i[None, :]).remainder(n)
                A = A * ((band <= 1) | (band == n - 1))
            Bu, X = torch.randn(Bn, N, n, m, generator=g), torch.randn(Bn, N + 1, n, generator=g)
            U = torch.randn(Bn, N, m, generator=g)
            cost = ti.QuadraticCost(torch.eye(n), torch.eye(m), torch.eye(n))
            times = {method: _median_time(repeats, backward_pass, A, Bu, X, U, cost,
                                          method=method)
                     for method in ("torch", "compiled")}
            print(f"| {Bn} | {N} | {n} | {m} | {structure} | {_fmt(times['torch'])} | "
                  f"{_fmt(times['compiled'])} | {times['torch'] / times['compiled']:.1f} |",
                  flush=True)


def _grid_problem(name: str, batch: int):
    """(dynamics, cost, x0 (batch, n), U0 (batch, N, m)) of a grid cell: pendulum N = 100
    or the Burgers BT ROM of order r (``romR``) with N = 500, backward Euler; members
    x0 + 0.01 max|x0| N(0, I)."""
    if name.startswith("pendulum"):
        p = ti.problems.pendulum()
    else:
        _, p = _burgers(500, int(name[3:]))
    g = torch.Generator().manual_seed(0)
    x0 = p.x0 + 0.01 * p.x0.abs().max() * torch.randn(batch, p.x0.shape[-1], generator=g)
    x0 = x0 if batch > 1 else x0[:1]
    return p.dynamics, p.cost, x0, p.zero_controls().expand(batch, -1, -1)


def _timed_solve(solver, x0, U0, grad: bool):
    """(result, seconds) of one solve; with ``grad`` x0 requires grad and the time includes
    the gradient of the summed cost."""
    if grad:
        x0 = x0.clone().requires_grad_(True)
    t = time.perf_counter()
    res = solver.solve(x0, U0)
    if grad:
        res.cost.sum().backward()
    return res, time.perf_counter() - t


def grid_table(repeats: int) -> None:
    """Sequential against auto's time-parallel options on ``GRID``, interleaved per repeat."""
    print("| problem | n | batch | sequential | time-parallel | seq / tp | iterations (seq, tp) "
          "| rel. cost gap | statuses | auto picks |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for name, batch in GRID:
        dyn, cost, x0, U0 = _grid_problem(name.split("+")[0], batch)
        grad = name.endswith("+grad")
        solvers = {mode: ti.ILQR(dyn, cost, tol=1e-10, line_search=True, time_parallel=tp)
                   for mode, tp in GRID_MODES.items()}
        times = {mode: [] for mode in solvers}
        res = {}
        for i in range(repeats + 1):  # the first round warms up
            for mode, solver in solvers.items():
                res[mode], t = _timed_solve(solver, x0, U0, grad)
                if i > 0:
                    times[mode].append(t)
        seq, tp = (statistics.median(times[k]) for k in solvers)
        Js, Jt = (res[k].cost.detach() for k in solvers)
        gap = float(((Jt - Js).abs() / Js.abs()).max())
        its = "/".join(f"{float(res[k].iterations.double().median()):.0f}" for k in solvers)
        statuses = ",".join(sorted({s.name.lower() for k in solvers for s in res[k].statuses()}))
        auto = ti.ILQR(dyn, cost, tol=1e-10, line_search=True).choose_mode(batch, "cpu", grad)
        print(f"| {name} | {x0.shape[-1]} | {batch} | {_fmt(seq)} | {_fmt(tp)} | "
              f"{seq / tp:.2g} | {its} | {gap:.1e} | {statuses} | {auto} |", flush=True)


def threads_table(repeats: int) -> None:
    """The pendulum (N = 100, batch 1) in both modes with the one-thread switch of small
    solves on (``ILQR``'s default) and off, interleaved per repeat, at torch's thread count."""
    from torch_ilqr.solvers import ilqr as ilqr_module

    dyn, cost, x0, U0 = _grid_problem("pendulum", 1)
    limit = ilqr_module.ONE_THREAD_MAX_WORK
    print(f"| mode | switch on (1 thread) | switch off ({torch.get_num_threads()} threads) |")
    print("|---|---|---|")
    for mode, tp in GRID_MODES.items():
        solver = ti.ILQR(dyn, cost, tol=1e-10, line_search=True, time_parallel=tp)
        times = {"on": [], "off": []}
        for i in range(repeats + 1):
            for switch in times:
                ilqr_module.ONE_THREAD_MAX_WORK = limit if switch == "on" else -1
                _, t = _timed_solve(solver, x0, U0, False)
                if i > 0:
                    times[switch].append(t)
        ilqr_module.ONE_THREAD_MAX_WORK = limit
        print(f"| {mode} | {_fmt(statistics.median(times['on']))} | "
              f"{_fmt(statistics.median(times['off']))} |", flush=True)


def main(argv=None) -> list[dict]:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--cases", nargs="+", default=list(CASES), choices=CASES)
    ap.add_argument("--modes", nargs="+", default=list(MODES), choices=list(MODES))
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--long-seconds", type=float, default=20.0)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--lq", action="store_true", help="the LQ subproblem alone, by size")
    ap.add_argument("--backward", action="store_true",
                    help="the sequential backward pass alone, compiled vs torch, by size")
    ap.add_argument("--threads", action="store_true",
                    help="the one-thread switch of small solves on and off (pendulum)")
    ap.add_argument("--grid", action="store_true",
                    help="sequential vs time-parallel over the grid behind time_parallel='auto'")
    args = ap.parse_args(argv)
    torch.set_default_dtype(torch.float64)
    load = " ".join(f"{v:.2f}" for v in os.getloadavg())
    print(f"{os.cpu_count()} cores, torch {torch.__version__}, {torch.get_num_threads()} "
          f"intra-op threads, device {args.device}; load average at the start {load}\n")
    if args.lq or args.backward or args.grid or args.threads:
        table = (lq_table if args.lq else backward_table if args.backward
                 else threads_table if args.threads else grid_table)
        table(args.repeats)
        print(f"\nload average at the end {' '.join(f'{v:.2f}' for v in os.getloadavg())}")
        return []
    print("| case | mode | iterations | cost | rel. gap to sequential | status | time per "
          "problem |")
    print("|---|---|---|---|---|---|---|")
    rows = []
    for name in args.cases:
        ref = None
        for mode in args.modes:
            m = measure(name, MODES[mode], args.repeats, args.long_seconds, args.device)
            res = m["res"]
            J = res.cost.double().cpu()
            ref = J if ref is None else ref
            gap = float(((J - ref).abs() / ref.abs()).max())
            its = res.iterations.reshape(-1).double()
            statuses = sorted({s.name.lower() for s in res.statuses()})
            rows.append({"case": name, "mode": mode, "time": m["time"] / m["batch"], "gap": gap})
            print(f"| {name} | {mode} | {float(its.median()):.0f} | {float(J.mean()):.10g} | "
                  f"{gap:.1e} | {','.join(statuses)} | {_fmt(m['time'] / m['batch'])} |",
                  flush=True)
    print(f"\nload average at the end {' '.join(f'{v:.2f}' for v in os.getloadavg())}")
    return rows


if __name__ == "__main__":
    main()

"""CPU-versus-device agreement and times of the main solve paths, for a first CUDA machine.

    bash benchmarks/gpu_check.sh                        # pytest -m gpu, then this table
    python -m benchmarks.gpu_check --device cpu --quick   # the smoke test (tests/test_gpu_check.py)

Every case is built on the CPU, solved there (the reference) and, from a copy moved to
``--device``, solved again, both in float64, from zero controls with tol = 1e-10 and the line
search; the table gives each side's seconds (after one warm-up solve per device), how many members
converged, and the max relative difference max|a - b| / max|b| of the costs and controls (of the
gradients for the implicit-gradient case):

  * pendulum (thesis Sec. 4.1, N = 100) at batch 1 and 10^4 (x0 perturbed by 0.01 N(0, I)),
    sequential and time-parallel;
  * implicit gradients of the batch's total cost by x0 and by the pendulum's mass, batch 10^3;
  * the main job's ROM solve: the Burgers problem (n = 101, m = 5, N = 500), its BT ROMs of
    orders 1, 3 and 5 as one zero-padded batch (``problems.balance`` / ``problems.reduce``).
    (Orders 7 to 25 of the main job's list need 50 to 60+ line-searched iterations to tol 1e-10,
    about 3 minutes for the 13 members on one CPU core: too long for the reference side.)

Bounds (exit status 1 when one is exceeded, or a member did not converge): the stopping rule
leaves the cost within ~tol of the optimum on either side, so costs must agree to 100 tol; the
cost is stationary there, so controls (and the gradients, first order in them) only to
sqrt(100 tol) = 1e-4.  ``--quick`` shrinks every case (horizon 20, batch 16, a 24-state model).
"""

from __future__ import annotations

import argparse
import copy
import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass

import torch
from torch import Tensor, nn

import torch_ilqr as ti

TOL = 1e-10
COST_BOUND = 100 * TOL
SOLUTION_BOUND = math.sqrt(100 * TOL)


@dataclass
class Case:
    """One row: ``run(device)`` solves the case on that device and returns (outputs moved to the
    CPU by name, converged members, batch size)."""

    name: str
    batch: int
    run: Callable[[str], tuple[dict[str, Tensor], int]]


def _sync(device: str) -> None:
    if device.startswith("cuda"):
        torch.cuda.synchronize()


def _moved(problem: ti.problems.Problem, device: str):
    """(dynamics, cost, x0) of a copy of ``problem`` on ``device`` (the original stays put)."""
    dyn, cost = copy.deepcopy(problem.dynamics), copy.deepcopy(problem.cost)
    return dyn.to(device), cost.to(device), problem.x0.to(device)


def _perturbed(x0: Tensor, batch: int | None) -> Tensor:
    """(batch, n) x0 + 0.01 N(0, I) (the nominal x0 for a batch of 1), seeded on the CPU;
    batch None: x0 as it is (a stacked ROM's (K, r) initial states)."""
    if batch is None:
        return x0
    if batch == 1:
        return x0[None]
    g = torch.Generator().manual_seed(0)
    return x0 + 0.01 * torch.randn(batch, x0.shape[-1], generator=g, dtype=x0.dtype)


def solve_case(name: str, problem, batch: int | None, **options) -> Case:
    """Costs and controls of ``problem`` from ``batch`` perturbed initial states (None: from
    the problem's own x0, a batch of its members)."""

    def run(device: str):
        dyn, cost, x0 = _moved(problem, device)
        x0 = _perturbed(x0.cpu(), batch).to(device)
        U0 = torch.zeros(problem.horizon, dyn.control_dim, dtype=x0.dtype, device=device)
        res = ti.ILQR(dyn, cost, tol=TOL, line_search=True, **options).solve(x0, U0)
        return {"cost": res.cost.cpu(), "U": res.U.cpu()}, int(res.converged.sum())
    return Case(name, problem.x0.shape[0] if batch is None else batch, run)


def gradient_case(horizon: int, batch: int) -> Case:
    """d(Σ_b J_b)/dx0 and d(Σ_b J_b)/d(mass) through the implicit backward of the solve."""

    def run(device: str):
        p = ti.problems.pendulum(horizon=horizon)
        p.system.mass = nn.Parameter(torch.tensor(1.0, dtype=torch.float64))
        dyn, cost, x0 = _moved(p, device)
        x0 = _perturbed(x0.cpu(), batch).to(device).requires_grad_(True)
        mass = dyn.system.mass
        U0 = torch.zeros(horizon, 1, dtype=x0.dtype, device=device)
        res = ti.ILQR(dyn, cost, tol=TOL, line_search=True).solve(x0, U0)
        gx0, gmass = torch.autograd.grad(res.cost.sum(), (x0, mass))
        return {"dJ/dx0": gx0.cpu(), "dJ/dmass": gmass.cpu()}, int(res.converged.sum())
    return Case("pendulum implicit gradients", batch, run)


def burgers_roms(quick: bool) -> ti.problems.Problem:
    """The main job's BT ROM batch (orders 1, 3, 5 of the default Burgers problem)."""
    if quick:
        fom, orders = ti.problems.burgers(n=24, dt=0.05, horizon=20), [1, 3]
    else:
        fom, orders = ti.problems.burgers(), [1, 3, 5]
    proj = ti.problems.balance(fom, "bt", max(orders))
    return ti.problems.reduce(fom, [proj.truncate(r) for r in orders])


def cases(quick: bool) -> list[Case]:
    horizon, big, grad_batch = (20, 16, 4) if quick else (100, 10**4, 10**3)
    pendulum = ti.problems.pendulum(horizon=horizon)
    rows = []
    for batch in (1, big):
        rows.append(solve_case("pendulum sequential", pendulum, batch))
        rows.append(solve_case("pendulum time-parallel", pendulum, batch, time_parallel=True))
    rows.append(gradient_case(horizon, grad_batch))
    roms = burgers_roms(quick)
    rows.append(solve_case("Burgers BT ROMs (one per order)", roms, None))
    return rows


def relative_difference(a: Tensor, b: Tensor) -> float:
    """max|a - b| / max|b| (0 for two zero tensors); inf when a is not finite."""
    if not bool(torch.isfinite(a).all()):
        return math.inf
    scale = float(b.abs().max())
    return float((a - b).abs().max()) / (scale if scale > 0 else 1.0)


def timed(case: Case, device: str):
    _sync(device)
    start = time.perf_counter()
    out = case.run(device)
    _sync(device)
    return out, time.perf_counter() - start


def measure(case: Case, device: str) -> dict:
    """One row of the table: times, converged counts, relative differences, verdict."""
    (ref, ref_ok), ref_s = timed(case, "cpu")
    (got, got_ok), got_s = timed(case, device)
    diffs = {k: relative_difference(got[k], ref[k]) for k in ref}
    bounds = {k: COST_BOUND if k == "cost" else SOLUTION_BOUND for k in ref}
    ok = (ref_ok == got_ok == case.batch) and all(diffs[k] <= bounds[k] for k in diffs)
    return {"case": case.name, "batch": case.batch, "cpu_s": ref_s, "device_s": got_s,
            "converged": f"{ref_ok} / {got_ok}", "diffs": diffs, "ok": ok}


HEADER = ("| case | batch | cpu s | {device} s | converged (cpu / {device}) | "
          "max rel. difference | ok |\n" + "|---" * 7 + "|")


def table_row(r: dict) -> str:
    diffs = ", ".join(f"{k} {v:.1e}" for k, v in r["diffs"].items())
    return (f"| {r['case']} | {r['batch']} | {r['cpu_s']:.2f} | {r['device_s']:.2f} | "
            f"{r['converged']} | {diffs} | {'yes' if r['ok'] else 'NO'} |")


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--device", default="cuda", help="the device to compare with the CPU")
    p.add_argument("--quick", action="store_true", help="small cases (the smoke test)")
    return p.parse_args(argv)


def main(argv=None) -> int:
    """Prints the table; 0 when every row agrees within its bounds, 1 otherwise, 2 without
    the device."""
    args = parse_args(argv)
    if args.device.startswith("cuda") and not torch.cuda.is_available():
        print(f"gpu_check: CUDA not available (torch {torch.__version__}, CUDA build "
              f"{torch.version.cuda}); run it on a CUDA machine, or pass --device cpu for the "
              "smoke test", file=sys.stderr)
        return 2
    torch.set_default_dtype(torch.float64)
    warm_up = solve_case("warm-up", ti.problems.pendulum(horizon=10), 2)
    for device in {"cpu", args.device}:
        warm_up.run(device)
    print(HEADER.format(device=args.device), flush=True)
    rows = []
    for case in cases(args.quick):  # a row as soon as it is measured
        rows.append(measure(case, args.device))
        print(table_row(rows[-1]), flush=True)
    print(f"bounds: cost {COST_BOUND:.0e}, controls and gradients {SOLUTION_BOUND:.0e} "
          f"(tol = {TOL:.0e})")
    return 0 if all(r["ok"] for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())

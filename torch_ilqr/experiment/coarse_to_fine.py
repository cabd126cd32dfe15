"""Beyond the thesis: coarse-to-fine time grids (Sec. 2.4.2's suggestion), measured.

toy       eq. (2.26) with the bilinear coupling x_kᵀ D u_k (``QuadraticStateLinearControl(D=)``:
          as printed, (2.26) stalls after two passes and has no cascade), x⁺ = ½x² + u + xu,
          Q = 0, R = 0.1, Q_f = 1, x* = 2, x0 = 0: iterations from zero controls and from
          u = 0.01 against N, and coarse-to-fine from every coarse N.
pendulum  Sec. 4.1 (RK4, T = 1): an ODE's iteration count against N, and coarse-to-fine.
burgers   iLQR on the r = 5 ROMs and on the FOM, directly and on coarse_to_fine.horizons;
          the FOM costs of the ROM controllers (open loop and feedback) either way.

python experiments/coarse_to_fine.py      # results.json: toy, pendulum, burgers; c2f.md
"""

from __future__ import annotations

import torch
from omegaconf import DictConfig

import torch_ilqr as ti
from torch_ilqr import plotting
from torch_ilqr.control.coarse_to_fine import coarse_to_fine
from torch_ilqr.experiment.app import setup
from torch_ilqr.experiment.builders import (
    METHOD_NAMES,
    build_problem,
    log,
    make_solver,
    methods_of,
    solve,
)
from torch_ilqr.experiment.controllers import (
    controller_from,
    deploy,
    finite_or_inf,
    rom_problem,
)
from torch_ilqr.experiment.outputs import Outputs
from torch_ilqr.experiment.tables import cost_cell


def toy_solver(cfg: DictConfig):
    """N -> Algorithm 1 on the bilinear (2.26) toy with the app's tolerance."""
    toy = ti.systems.QuadraticStateLinearControl(torch.tensor([[0.5]]), torch.tensor([[1.0]]),
                                                 D=torch.tensor([[1.0]]))
    cost = ti.QuadraticCost(torch.zeros(1, 1), 0.1 * torch.eye(1), torch.eye(1),
                            target=torch.tensor([2.0]))
    c = cfg.coarse_to_fine
    return lambda N: ti.ILQR(toy, cost, tol=c.toy_tol, max_iter=c.toy_max_iter)


def _level(res: ti.ILQRResult) -> dict:
    return {"cost": finite_or_inf(res.cost)[0], "iterations": int(res.iterations),
            "status": res.statuses()[0].name.lower(), "wall_time_s": res.wall_time}


def toy(cfg: DictConfig) -> dict:
    make = toy_solver(cfg)
    x0 = torch.zeros(1)
    rows = {}
    for N in sorted(int(n) for n in cfg.coarse_to_fine.toy_horizons):
        zero = make(N).solve(x0, torch.zeros(N, 1))
        const = make(N).solve(x0, torch.full((N, 1), 0.01))
        moved = (zero.U[:, 0] != 0).nonzero()
        row = {"zero_start": _level(zero), "constant_start": _level(const),
               "first_nonzero_control": int(moved[0]) if moved.numel() else None}
        for Nc in sorted(int(n) for n in cfg.coarse_to_fine.toy_coarse):
            if Nc >= N:
                continue
            for mode in ("zoh", "linear"):
                c2f = coarse_to_fine(make, x0, (Nc, N), interpolation=mode)
                row[f"from_{Nc}_{mode}"] = {"levels": [_level(r) for r in c2f.levels],
                                            "total_iterations": int(c2f.iterations.sum())}
        rows[str(N)] = row
        log.info("toy N=%d: zero start %d it, u = 0.01 start %d it, first nonzero u_%s", N,
                 row["zero_start"]["iterations"], row["constant_start"]["iterations"],
                 row["first_nonzero_control"])
    return rows


def pendulum(cfg: DictConfig) -> dict:
    def make(N):
        return ti.problems.pendulum(dt=1.0 / N, horizon=N, method="rk4").solver(tol=1e-8)

    x0 = ti.problems.pendulum().x0
    horizons = sorted(int(n) for n in cfg.coarse_to_fine.pendulum_horizons)
    rows = {}
    for N in horizons:
        row = {"zero_start": _level(make(N).solve(x0, torch.zeros(N, 1)))}
        if N > horizons[0]:
            c2f = coarse_to_fine(make, x0, (horizons[0], N), interpolation="zoh")
            row["from_coarsest"] = {"levels": [_level(r) for r in c2f.levels],
                                    "work": int(c2f.work)}
        rows[str(N)] = row
    return rows


def burgers(cfg: DictConfig, out: Outputs) -> dict:
    """ROM (each method) and FOM iLQR, directly and coarse-to-fine on cfg's horizons."""
    dtype = torch.get_default_dtype()
    problem = build_problem(cfg.system, dtype)
    horizons = tuple(int(h) for h in cfg.coarse_to_fine.horizons)
    if horizons[-1] != problem.horizon:
        raise ValueError(f"coarse_to_fine.horizons must end at system.horizon = "
                         f"{problem.horizon}, got {list(horizons)}")
    mode = cfg.coarse_to_fine.interpolation
    results: dict = {"horizons": list(horizons), "interpolation": mode}
    histories = {}
    for method in methods_of(cfg):
        rom, red_time = rom_problem(problem, method, [int(cfg.rom.order)])
        solve(rom, cfg, max_iter=1)  # warm-up, so that neither timing below pays first calls
        entry = {}
        for name, res in (("direct", solve(rom, cfg)),
                          ("coarse_to_fine", _c2f(cfg, rom, horizons, mode))):
            levels = res.levels if hasattr(res, "levels") else (res,)
            ctrl = controller_from(cfg, problem, rom, levels[-1], red_time)
            entry[name] = {"levels": [_level(r) for r in levels],
                           **{k: finite_or_inf(v.cost)[0] for k, v in deploy(problem,
                                                                              ctrl).items()}}
        results[method] = entry
        log.info("%s: direct %s, coarse-to-fine %s", method,
                 [lv["iterations"] for lv in entry["direct"]["levels"]],
                 [lv["iterations"] for lv in entry["coarse_to_fine"]["levels"]])
    if cfg.coarse_to_fine.fom:
        direct = make_solver(problem, cfg.solver, max_iter=cfg.closed_loop.fom_max_iter).solve(
            problem.x0, problem.zero_controls())
        c2f = _c2f(cfg, problem, horizons, mode, max_iter=cfg.closed_loop.fom_max_iter)
        results["fom"] = {"direct": {"levels": [_level(direct)]},
                          "coarse_to_fine": {"levels": [_level(r) for r in c2f.levels]}}
        histories["FOM direct"] = direct.cost_history
        histories[f"FOM fine level after N = {horizons[0]}"] = c2f.result.cost_history
        log.info("FOM: direct %d it %.1f s; coarse-to-fine %s it %.1f s", int(direct.iterations),
                 direct.wall_time, c2f.iterations.tolist(), c2f.wall_time)
        out.figure(plotting.plot_cost_history(histories, title="FOM iLQR cost per iteration"),
                   "fig_c2f_fom_cost")
    return results


def _c2f(cfg: DictConfig, problem, horizons, mode: str, **overrides):
    def make(N):
        return make_solver(problem.regrid(N), cfg.solver, progress=False, **overrides)

    return coarse_to_fine(make, problem.x0, horizons, interpolation=mode)


def tables(results: dict) -> str:
    toy_rows, lines = results["toy"], []
    keys = sorted({k for row in toy_rows.values() for k in row if k.startswith("from_")})
    lines += ["| toy N | zero start: it (J) | u = 0.01 start: it | first nonzero u_k | "
              + " | ".join(f"{k[5:].replace('_', ' → N, ')}: coarse + fine it" for k in keys)
              + " |", "|---" * (4 + len(keys)) + "|"]
    for N, row in toy_rows.items():
        cells = []
        for k in keys:
            if k not in row:
                cells.append("–")
                continue
            lv = row[k]["levels"]
            text = " + ".join(str(v["iterations"]) for v in lv)
            cells.append(text + ("" if lv[-1]["status"] == "converged"
                                 else f" ({lv[-1]['status']})"))
        z = row["zero_start"]
        lines.append(f"| {N} | {z['iterations']} ({cost_cell(z['cost'])}) | "
                     f"{row['constant_start']['iterations']} | {row['first_nonzero_control']} | "
                     + " | ".join(cells) + " |")
    lines += ["", "| pendulum N | zero start: it | from the coarsest grid: coarse + fine it | "
              "work (it × N): zero start → coarse-to-fine |", "|---|---|---|---|"]
    for N, row in results["pendulum"].items():
        z = row["zero_start"]["iterations"]
        c = row.get("from_coarsest")
        its = " + ".join(str(v["iterations"]) for v in c["levels"]) if c else "–"
        work = f"{z * int(N)} → {c['work']}" if c else "–"
        lines.append(f"| {N} | {z} | {its} | {work} |")
    b = results["burgers"]
    lines += ["", f"| Burgers (grids {b['horizons']}, {b['interpolation']}) | direct: it, s | "
              "coarse-to-fine: it per level, s | FOM cost open loop / feedback: direct → "
              "coarse-to-fine |", "|---|---|---|---|"]
    for key in [k for k in ("bt", "lqgbt", "fom") if k in b]:
        d, c = b[key]["direct"], b[key]["coarse_to_fine"]
        name = METHOD_NAMES.get(key, "FOM iLQR")
        dt = sum(v["wall_time_s"] for v in d["levels"])
        ct = sum(v["wall_time_s"] for v in c["levels"])
        if "open_loop" in d:
            costs = (f"{cost_cell(d['open_loop'])} / {cost_cell(d['feedback'])} → "
                     f"{cost_cell(c['open_loop'])} / {cost_cell(c['feedback'])}")
        else:
            costs = (f"J = {cost_cell(d['levels'][-1]['cost'])} → "
                     f"{cost_cell(c['levels'][-1]['cost'])}")
        lines.append(f"| {name} | {d['levels'][-1]['iterations']}, {dt:.2f} | "
                     f"{' + '.join(str(v['iterations']) for v in c['levels'])}, {ct:.2f} | "
                     f"{costs} |")
    return "\n".join(lines) + "\n"


def run(cfg, out_dir):
    setup(cfg)
    out = Outputs(cfg, out_dir)
    results = {}
    for name, part in (("toy", toy), ("pendulum", pendulum)):
        with out.phase(name):
            results[name] = part(cfg)
    with out.phase("burgers"):
        results["burgers"] = burgers(cfg, out)
    toy_rows = results["toy"]
    series = {"zero start": {int(N): r["zero_start"]["iterations"] for N, r in toy_rows.items()},
              "u = 0.01 start": {int(N): r["constant_start"]["iterations"]
                                 for N, r in toy_rows.items()}}
    for Nc in cfg.coarse_to_fine.toy_coarse:
        key = f"from_{Nc}_zoh"
        series[f"coarse N = {Nc} + fine (zoh)"] = {
            int(N): (r[key]["total_iterations"] if r[key]["levels"][-1]["status"] == "converged"
                     else float("inf")) for N, r in toy_rows.items() if key in r}
    out.figure(plotting.plot_series(series, xlabel="horizon N", ylabel="iLQR iterations",
                           title="Eq. (2.26) with x D u: iterations to converge",
                           infinite="interpolated start overflows"),
               "fig_c2f_toy_iterations")
    pend = results["pendulum"]
    out.figure(plotting.plot_series({"zero start": {int(N): r["zero_start"]["iterations"]
                                           for N, r in pend.items()},
                            "fine level after the coarsest": {
                                int(N): r["from_coarsest"]["levels"][-1]["iterations"]
                                for N, r in pend.items() if "from_coarsest" in r}},
                           xlabel="horizon N", ylabel="iLQR iterations",
                           title="Pendulum (an ODE): iterations do not grow with N"),
               "fig_c2f_pendulum_iterations")
    for N, r in toy_rows.items():
        out.scalar("c2f/toy/zero_start_iterations", r["zero_start"]["iterations"], int(N))
    text = tables(results)
    (out.dir / "c2f.md").write_text(text)
    log.info("results (%s):\n%s", out.dir / "c2f.md", text)
    b = results["burgers"]
    metrics = {f"{k}_c2f_iterations": sum(v["iterations"] for v in b[k]["coarse_to_fine"]
                                          ["levels"]) for k in ("bt", "lqgbt", "fom") if k in b}
    out.finish(results, metrics)
    return results

"""Beyond the thesis: robustness of the r = 5 ROM controllers on the full Burgers model.

Three scenarios, each a batch of robustness.seeds draws shared by BT and LQG-BT:
  initial   z0 + a smooth periodic perturbation (RMS robustness.initial_scale),
  noise     i.i.d. actuator noise N(0, noise_scale²) on every input and step,
  mismatch  the FOM's viscosity ε·f with f log-uniform in robustness.viscosity_range (the ROM
            and its controller keep the nominal ε).
FOM cost distributions of open loop (the thesis), ROM-gain feedback and MPC.

python experiments/burgers_robustness.py
    results.json: <method> -> <scenario> -> <controller> -> costs, median, mean, p90, ...;
    robustness.md, fig_robustness_<method>.png, tb/
"""

from __future__ import annotations

import math

import torch
from omegaconf import DictConfig

import torch_ilqr as ti
from torch_ilqr.control.disturbances import smooth_periodic_fields
from torch_ilqr.experiment.builders import METHOD_NAMES, log
from torch_ilqr.experiment.controllers import (
    CONTROLLERS,
    LABELS,
    deploy,
    finite_or_inf,
    rom_controller,
    run_mpc,
    start,
)
from torch_ilqr.experiment.tables import cost_cell
from torch_ilqr.plotting import plot_distributions
from torch_ilqr.systems import ViscosityBatch

SCENARIOS = ("initial", "noise", "mismatch")


def disturbances(cfg: DictConfig, problem) -> dict[str, dict]:
    """Per scenario the keyword arguments of deploy/run_mpc: x0 (B, n), noise, or a plant."""
    rc = cfg.robustness
    unknown = set(rc.scenarios) - set(SCENARIOS)
    if unknown:
        raise ValueError(f"robustness.scenarios must be among {SCENARIOS}, got {sorted(unknown)}")
    if rc.seeds < 1:
        raise ValueError(f"robustness.seeds must be >= 1, got {rc.seeds}")
    lo, hi = (float(v) for v in rc.viscosity_range)
    if not 0 < lo <= hi:
        raise ValueError(f"robustness.viscosity_range must be [lo, hi] with 0 < lo <= hi, got "
                         f"{list(rc.viscosity_range)}")
    g = torch.Generator().manual_seed(int(cfg.seed))
    B, N, m = int(rc.seeds), problem.horizon, problem.dynamics.control_dim
    dtype = problem.x0.dtype
    out = {}
    if "initial" in rc.scenarios:
        fields = smooth_periodic_fields(problem.system.nodes, B, rc.initial_scale,
                                        rc.initial_modes, g)
        out["initial"] = {"x0": problem.x0 + fields}
    if "noise" in rc.scenarios:
        noise = rc.noise_scale * torch.randn(B, N, m, generator=g, dtype=dtype)
        out["noise"] = {"x0": problem.x0.expand(B, -1), "noise": noise}
    if "mismatch" in rc.scenarios:
        u = torch.rand(B, generator=g, dtype=dtype)
        factors = torch.exp(math.log(lo) + u * (math.log(hi) - math.log(lo)))
        plant = ti.discretize(ViscosityBatch(problem.system, factors), problem.dt,
                              problem.dynamics.method)
        out["mismatch"] = {"x0": problem.x0.expand(B, -1), "plant": plant,
                           "viscosity_factors": factors}
    return {k: out[k] for k in rc.scenarios}


def summary(costs: list[float]) -> dict:
    finite = torch.tensor([c for c in costs if math.isfinite(c)], dtype=torch.float64)
    if finite.numel() == 0:
        return {"costs": costs, "non_finite": len(costs)}
    q = torch.quantile(finite, torch.tensor([0.1, 0.5, 0.9], dtype=torch.float64)).tolist()
    return {"costs": costs, "non_finite": len(costs) - finite.numel(), "p10": q[0],
            "median": q[1], "p90": q[2], "mean": float(finite.mean()),
            "max": float(finite.max())}


def scenario_costs(cfg: DictConfig, problem, ctrl, kwargs: dict) -> dict[str, list[float]]:
    args = {k: kwargs[k] for k in ("x0", "noise", "plant") if k in kwargs}
    costs = {name: finite_or_inf(roll.cost) for name, roll in deploy(problem, ctrl,
                                                                       **args).items()}
    if cfg.mpc.enabled:
        costs["mpc"] = finite_or_inf(run_mpc(cfg, problem, ctrl, **args).cost)
    return costs


def table(results: dict, methods: list[str], scenarios: list[str]) -> str:
    names = [n for n in CONTROLLERS if n in results[methods[0]]["nominal"]]
    lines = ["| ROM, scenario | " + " | ".join(f"{LABELS[n]}: median (p10–p90)" for n in names)
             + " | feedback < open loop |", "|---" * (len(names) + 2) + "|"]
    for m in methods:
        nominal = results[m]["nominal"]
        lines.append(f"| {METHOD_NAMES[m]}, nominal | "
                     + " | ".join(cost_cell(nominal[n]) for n in names)
                     + " | – |")
        for s in scenarios:
            row = results[m][s]
            cells = []
            for n in names:
                st = row[n]
                text = (f"{cost_cell(st['median'])} ({cost_cell(st['p10'])}–{cost_cell(st['p90'])})"
                        if "median" in st else "–")
                cells.append(text + (f", {st['non_finite']} non-finite" if st["non_finite"]
                                     else ""))
            lines.append(f"| {METHOD_NAMES[m]}, {s} | " + " | ".join(cells)
                         + f" | {row['feedback_wins']} of {len(row['open_loop']['costs'])} |")
    return "\n".join(lines) + "\n"


def run(cfg, out_dir):
    out, problem, methods = start(cfg, out_dir)
    draws = disturbances(cfg, problem)
    results: dict = {"order": int(cfg.rom.order), "seeds": int(cfg.robustness.seeds)}
    if "mismatch" in draws:
        results["viscosity_factors"] = draws["mismatch"]["viscosity_factors"]
    for method in methods:
        with out.phase(f"{method}/rom_controller"):
            ctrl = rom_controller(cfg, problem, method, [int(cfg.rom.order)],
                                  logger=out.solver_logger(f"{method}/rom_cost"))
        entry = {"nominal": {k: v[0] for k, v in scenario_costs(cfg, problem, ctrl, {}).items()}}
        plots = {}
        for scenario, kwargs in draws.items():
            with out.phase(f"{method}/{scenario}"):
                costs = scenario_costs(cfg, problem, ctrl, kwargs)
            row = {name: summary(c) for name, c in costs.items()}
            row["feedback_wins"] = sum(f < o for f, o in zip(costs["feedback"],
                                                              costs["open_loop"], strict=True))
            entry[scenario] = row
            plots[scenario] = {LABELS[n]: c for n, c in costs.items()}
            for name, st in row.items():
                if isinstance(st, dict) and "median" in st:
                    out.scalar(f"robustness/{method}/{scenario}/{name}_median", st["median"])
            log.info("%s %s: median FOM cost %s", method, scenario,
                     {n: cost_cell(st.get("median", math.inf)) for n, st in row.items()
                      if isinstance(st, dict)})
        results[method] = entry
        title = (f"{METHOD_NAMES[method]} r = {cfg.rom.order}: FOM cost over "
                 f"{cfg.robustness.seeds} seeds")
        out.figure(plot_distributions(plots, title=title),
                   f"fig_robustness_{method}")
    text = table(results, methods, list(draws))
    (out.dir / "robustness.md").write_text(text)
    log.info("results (%s):\n%s", out.dir / "robustness.md", text)
    metrics = {f"{m}_{s}_{n}_median": results[m][s][n]["median"] for m in methods for s in draws
               for n in CONTROLLERS if n in results[m][s] and "median" in results[m][s][n]}
    out.finish(results, metrics)
    return results

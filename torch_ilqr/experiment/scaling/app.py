"""The scaling study: how iLQR's time and memory grow with n, N and B, on the FOM and
reduce-then-solve.

python experiments/scaling.py                          # one point: n = 101, N = 500 (1-2 min)
python experiments/scaling.py -m experiment=scaling_n  # n = 51 ... 801, N = 500 (hours)
python experiments/scaling.py -m experiment=scaling_n_rom    # n = 1601 ... , ROM paths only
python experiments/scaling.py -m experiment=scaling_N  # N = 125 ... 2000, n = 101
python experiments/scaling.py -m experiment=scaling_batch    # B = 1 ... 4096, r = 5 BT ROM
python experiments/scaling_report.py multirun/scaling/<dir> [<dir> ...]  # fits, figures, table

One job is one point (n = system.n, N = system.horizon, B = scaling.batch); each of its paths
(fom, and bt / lqgbt as rom.method says) runs in a fresh process
(``torch_ilqr.experiment.scaling.measure``) with ``threads`` BLAS/OpenMP threads, so its peak RSS
is its own.  The FOM path solves from x0 (one
member); the ROM paths solve B initial states as one batch.  results.json:

    point        n, N, B, r, dt, final_time
    environment  load averages, threads, cores, memory, torch version
    paths        fom / bt / lqgbt: status (ok, timeout, killed, failed), times, iteration
                 times, costs, peak_rss_gb; ``path_s`` = FOM solve, or set-up + projection +
                 ROM solve; ``complete`` = that ran to convergence within the time limit
"""

from __future__ import annotations

import os
import platform

import torch
from omegaconf import DictConfig, OmegaConf

from torch_ilqr.experiment.builders import log, methods_of
from torch_ilqr.experiment.outputs import Outputs
from torch_ilqr.experiment.scaling.runner import run_path
from torch_ilqr.experiment.tables import format_value


def rom_methods(cfg: DictConfig) -> list[str]:
    return [] if cfg.rom.method == "none" else methods_of(cfg)


def check(cfg: DictConfig) -> list[str]:
    """The paths of this job, after checking the scaling options; ValueError on bad ones."""
    sc = cfg.get("scaling")
    if sc is None:
        raise ValueError("cfg.scaling is missing: run with the scaling config (conf/scaling.yaml)")
    kinds = (["fom"] if sc.fom else []) + rom_methods(cfg)
    if not kinds:
        raise ValueError("nothing to measure: scaling.fom is false and rom.method is none")
    if kinds != ["fom"] and cfg.system.name != "burgers":
        raise ValueError(f"the ROM paths reduce the Burgers model; system.name is "
                         f"{cfg.system.name!r}")
    if kinds != ["fom"] and not 1 <= int(cfg.rom.order) <= int(cfg.system.n):
        raise ValueError(f"rom.order must be in [1, system.n = {cfg.system.n}], got "
                         f"{cfg.rom.order}")
    for key, least in (("batch", 1), ("repeats", 1), ("fom_max_iter", 1),
                       ("fom_eval_members", 0)):
        if int(sc[key]) < least:
            raise ValueError(f"scaling.{key} must be >= {least}, got {sc[key]}")
    for key in ("time_limit_s", "final_time"):
        if sc[key] is not None and not float(sc[key]) > 0:
            raise ValueError(f"scaling.{key} must be > 0, got {sc[key]}")
    if not float(sc.batch_spread) >= 0:
        raise ValueError(f"scaling.batch_spread must be >= 0, got {sc.batch_spread}")
    return kinds


def point_config(cfg: DictConfig) -> DictConfig:
    """cfg with system.dt = scaling.final_time / system.horizon (when final_time is set)."""
    if cfg.scaling.final_time is None:
        return cfg
    return OmegaConf.merge(cfg, {"system": {"dt": cfg.scaling.final_time / cfg.system.horizon}})


def environment(cfg: DictConfig) -> dict:
    meminfo = {}
    if os.path.exists("/proc/meminfo"):
        for line in open("/proc/meminfo"):
            key, _, value = line.partition(":")
            if key in ("MemTotal", "MemAvailable"):
                meminfo[key] = int(value.split()[0]) * 1024 / 1e9
    return {"load_average": os.getloadavg(), "threads": int(cfg.threads),
            "cpu_count": os.cpu_count(), "mem_total_gb": meminfo.get("MemTotal"),
            "mem_available_gb": meminfo.get("MemAvailable"), "torch": torch.__version__,
            "python": platform.python_version()}


def finish_record(kind: str, rec: dict) -> dict:
    """Add ``path_s`` and ``path_cpu_s`` (the path's own wall / CPU time, model assembly
    excluded: the FOM solve, or set-up + projection + ROM solve) and ``complete``."""
    stems = ("solve",) if kind == "fom" else ("setup", "project", "solve")
    for suffix in ("_s", "_cpu_s"):
        parts = [rec.get(stem + suffix) for stem in stems]
        rec["path" + suffix] = sum(parts) if all(p is not None for p in parts) else None
    rec["complete"] = bool(rec["status"] == "ok" and rec.get("converged"))
    return rec


def plot_time_to_cost(point: dict, paths: dict):
    """Cost against wall time: FOM iLQR (FOM cost), ROM iLQR after its set-up (ROM cost,
    dashed) and the FOM cost of the ROM's control (star)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4), layout="constrained")
    for kind, rec in paths.items():
        intervals = [rec.get("initial_s")] + list(rec.get("iteration_s") or [])
        costs = rec.get("cost_trace") or []
        if None in intervals or not costs:
            continue
        offset = 0.0 if kind == "fom" else (rec.get("setup_s") or 0) + (rec.get("project_s") or 0)
        t, acc = [], offset
        for dt in intervals[: len(costs)]:
            acc += dt
            t.append(acc)
        style = "-o" if kind == "fom" else "--o"
        line = ax.plot(t, costs, style, ms=3, label=f"{kind}: {'FOM' if kind == 'fom' else 'ROM'}"
                       " cost")[0]
        if kind != "fom" and rec.get("fom_cost") is not None:
            ax.plot([t[-1]], [rec["fom_cost"]], "*", ms=12, color=line.get_color(),
                    label=f"{kind}: FOM cost of its control")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("wall time [s] (ROM paths: after their set-up)")
    ax.set_ylabel("cost J")
    ax.set_title(f"n = {point['n']}, N = {point['N']}, B = {point['B']}: cost vs time")
    ax.legend(fontsize=8)
    return fig


def run(cfg, out_dir):
    kinds = check(cfg)
    out = Outputs(cfg, out_dir)
    pcfg = point_config(cfg)
    point = {"n": int(pcfg.system.n), "N": int(pcfg.system.horizon),
             "B": int(pcfg.scaling.batch), "r": int(pcfg.rom.order), "dt": float(pcfg.system.dt),
             "final_time": pcfg.scaling.final_time, "threads": int(pcfg.threads)}
    env = environment(cfg)
    log.info("point %s, load %s, threads %d", point, env["load_average"], cfg.threads)
    paths = {}
    for kind in kinds:
        rec = finish_record(kind, run_path(kind, pcfg, out.dir))
        paths[kind] = rec
        log.info("%s: %s, path %s s, per iteration %s s, %s iterations, cost %s, FOM cost %s, "
                 "peak %.2f GB, load %s", kind, rec["status"], format_value(rec.get("path_s")),
                 format_value(rec.get("per_iteration_s")), rec.get("iterations"),
                 format_value(rec.get("cost", rec.get("rom_cost"))),
                 format_value(rec.get("fom_cost")),
                 rec["peak_rss_gb"], rec["load_after"])
        if rec["status"] == "failed":
            log.error("%s failed:\n%s", kind, rec.get("error"))
        for i, (dt, c) in enumerate(zip(rec.get("iteration_s") or [], (rec.get("cost_trace")
                                                                        or [])[1:],
                                        strict=False), start=1):
            out.scalar(f"{kind}/iteration_s", dt, i)
            out.scalar(f"{kind}/cost", c, i)
    env["load_average_after"] = os.getloadavg()
    if cfg.logger.figures:
        out.figure(plot_time_to_cost(point, paths), "time_to_cost")
    metrics = {}
    for kind, rec in paths.items():
        for key in ("path_s", "per_iteration_s", "peak_rss_gb", "fom_cost"):
            if isinstance(rec.get(key), (int, float)):
                metrics[f"{kind}_{key}"] = rec[key]
    results = {"point": point, "environment": env, "paths": paths}
    out.finish(results, metrics)
    return results

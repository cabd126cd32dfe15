"""The large-scale study: reduce-then-solve on the mesh-consistent Burgers model,
one job per mesh size n, every phase timed and its peak memory measured.

Phases (names as in results.json's ``phases``): ``build`` (the sparse FOM), ``uncontrolled``
(the FOM rollout under u = 0), then for each method of rom.method (``bt``, ``lqgbt``):
``<method>/balance`` (Gramian factors by LR-ADI / RADI, the SVD of their product, the
projection basis), ``<method>/reduce`` (the ROM problem, O(n r²)), ``<method>/rom_ilqr`` (iLQR
on the r = rom.order ROM from zero controls), ``<method>/open_loop`` (the ROM control on the
FOM) and ``<method>/feedback`` (the ROM's time-varying LQR gains acting on restrict(x) on the
FOM, the gains' backward pass included); ``fom_ilqr`` (iLQR on the FOM, only with
large_scale.fom_ilqr and n <= large_scale.fom_max_n).

Each phase records wall seconds, CPU seconds of this process and its peak resident memory: the
largest of the RSS samples that a thread reads from /proc/self/statm every
large_scale.sample_ms during the phase, and of the process peak (getrusage) when that rose in
the phase (then the process peak was reached inside it).

python experiments/large_scale.py system.n=10000
    results.json: status ("running": rewritten after every phase; then "complete"), n,
                  horizon, dt, order, phases {name: {wall_s, cpu_s, peak_rss_gb, samples}},
                  bt / lqgbt {ranks, iterations, residuals, singular_values, error_bound,
                  num_exact, rom_cost, rom_iterations, fom_cost_open_loop, fom_cost_feedback,
                  max_abs_x_open_loop, max_abs_x_feedback, ...}, uncontrolled_cost,
                  uncontrolled_max_abs_x, fom_ilqr (when run), process_peak_rss_gb,
                  warmup_s, environment
"""

from __future__ import annotations

import gc
import math
import os
import platform
import threading
import time
from contextlib import contextmanager
from pathlib import Path

import torch
from omegaconf import DictConfig, OmegaConf
from torch import Tensor

import torch_ilqr as ti
from torch_ilqr.control.rollout import AffinePolicy, simulate
from torch_ilqr.experiment.app import setup
from torch_ilqr.experiment.builders import build_problem, log, make_solver, methods_of, solve
from torch_ilqr.experiment.outputs import Outputs, save_results
from torch_ilqr.experiment.scaling.measure import peak_rss_gb

STATM = Path("/proc/self/statm")
PAGE_BYTES = os.sysconf("SC_PAGE_SIZE") if hasattr(os, "sysconf") else 4096
LEADING_VALUES = 10      # singular values kept in results.json


# -- measuring -------------------------------------------------------------------------------
def current_rss_gb() -> float | None:
    """This process's resident set size now, GB (None where /proc/self/statm is missing)."""
    try:
        return int(STATM.read_text().split()[1]) * PAGE_BYTES / 1e9
    except (OSError, IndexError, ValueError):
        return None


class RssSampler:
    """A daemon thread recording the largest RSS seen every ``interval_s`` until ``stop()``."""

    def __init__(self, interval_s: float):
        self.interval_s = interval_s
        self.peak_gb = current_rss_gb() or 0.0
        self.samples = 1
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, daemon=True)
        self._thread.start()

    def _loop(self) -> None:
        while not self._stop.wait(self.interval_s):
            self._sample()

    def _sample(self) -> None:
        rss = current_rss_gb()
        if rss is not None:
            self.peak_gb = max(self.peak_gb, rss)
            self.samples += 1

    def stop(self) -> float:
        """Stop the thread; the peak RSS seen, GB (a last sample included)."""
        self._stop.set()
        self._thread.join()
        self._sample()
        return self.peak_gb


class PhaseMeter:
    """Wall and CPU time and peak memory of named phases: ``with meter.phase("build"): ...``.

    ``phases``: name -> {wall_s, cpu_s, peak_rss_gb, samples}, in the order run;
    ``on_phase()`` runs after each (e.g. to save what was measured so far).
    """

    def __init__(self, sample_ms: float = 10.0, *, verbose: bool = True, on_phase=None):
        if not sample_ms > 0:
            raise ValueError(f"sample_ms must be > 0, got {sample_ms!r}")
        self.interval_s = sample_ms / 1000.0
        self.verbose = verbose
        self.on_phase = on_phase  # called with no arguments after every phase
        self.phases: dict[str, dict] = {}

    @contextmanager
    def phase(self, name: str):
        gc.collect()  # what earlier phases freed does not count against this one
        process_peak = peak_rss_gb()
        sampler = RssSampler(self.interval_s)
        start, cpu = time.perf_counter(), time.process_time()
        try:
            yield
        finally:
            wall, cpu = time.perf_counter() - start, time.process_time() - cpu
            peak = sampler.stop()
            now_peak = peak_rss_gb()
            if now_peak > process_peak:  # the process peak was reached in this phase
                peak = max(peak, now_peak)
            self.phases[name] = {"wall_s": wall, "cpu_s": cpu, "peak_rss_gb": peak,
                                 "samples": sampler.samples}
            if self.verbose:
                log.info("phase %-18s %9.3f s wall %9.3f s CPU  peak RSS %.3f GB", name, wall,
                         cpu, peak)
            if self.on_phase is not None:
                self.on_phase()


def environment(cfg: DictConfig) -> dict:
    """Where the job ran: load average at its start, cores, threads, versions."""
    return {"load_average": list(os.getloadavg()), "cpu_count": os.cpu_count(),
            "torch_threads": torch.get_num_threads(),
            "omp_num_threads": os.environ.get("OMP_NUM_THREADS"),
            "torch": torch.__version__, "python": platform.python_version(),
            "threads_setting": int(cfg.threads)}


def warm_up(cfg: DictConfig, dtype: torch.dtype, methods: list[str]) -> float:
    """Run every phase once on a small model (n = reduction.LOW_RANK_MIN_STATES, so that the
    low-rank solvers run, N = 4): library loading and first calls out of the timed phases;
    its wall seconds."""
    start = time.perf_counter()
    small = {"n": ti.reduction.LOW_RANK_MIN_STATES, "horizon": 4}
    tiny = build_problem(OmegaConf.merge(cfg.system, small), dtype)
    for method in methods:
        rom = ti.problems.reduce(tiny, ti.problems.balance(tiny, method, 2))
        res = make_solver(rom, cfg.solver, max_iter=2, progress=False).solve(
            rom.x0, rom.zero_controls())
        deploy(tiny, rom, res, feedback=True, meter=PhaseMeter(verbose=False))
    return time.perf_counter() - start


# -- the phases' results ---------------------------------------------------------------------
def finite(value) -> float:
    """A scalar tensor or number as a float, inf when not finite (a blown-up rollout)."""
    v = float(value)
    return v if math.isfinite(v) else math.inf


def max_abs(X: Tensor) -> float:
    """max |x| over a trajectory without a copy of X (inf when X is not finite)."""
    lo, hi = torch.aminmax(X)
    return finite(torch.maximum(-lo, hi))


def fom_rollout(problem, policy: AffinePolicy, observe=None) -> tuple[float, float]:
    """``simulate`` the policy on the FOM from x0; (its FOM cost, max |x|), inf for a rollout
    that blew up (``QuadraticCost.evaluate`` sums a large trajectory in blocks of steps)."""
    roll = simulate(problem.dynamics, problem.x0, policy, observe=observe)
    if not bool(roll.finite.all()):
        return math.inf, math.inf
    return finite(problem.cost.evaluate(roll.X, roll.U).reshape(-1)[0]), max_abs(roll.X)


def reduction_summary(proj: ti.reduction.Projection, order: int) -> dict:
    """Factor ranks, solver iterations and residuals, leading values and error bound of a
    balancing; ``solver`` is "low_rank" (LR-ADI / RADI) or "dense" (no solver_info)."""
    info = proj.solver_info or {}
    return {"solver": "low_rank" if proj.solver_info else "dense",
            "ranks": list(proj.gramian_ranks), "iterations": list(info.get("iterations", ())),
            "residuals": list(info.get("residuals", ())),
            "singular_values": proj.singular_values[:LEADING_VALUES],
            "num_exact": int(proj.num_exact), "max_order": int(proj.max_order),
            "error_bound": proj.error_bound(order)}


def deploy(problem, rom, res: ti.ILQRResult, *, feedback: bool, meter: PhaseMeter | None = None,
           prefix: str = "") -> dict:
    """The ROM solution on the FOM: open loop, and (with ``feedback``) the ROM's LQR gains at
    (res.X, res.U) acting on rom.system.restrict(x); FOM costs and max |x|, each rollout freed
    before the next.  Phases ``<prefix>open_loop`` / ``<prefix>feedback`` when ``meter``."""
    meter = meter or PhaseMeter()
    out = {}
    with meter.phase(f"{prefix}open_loop"):
        out["fom_cost_open_loop"], out["max_abs_x_open_loop"] = fom_rollout(
            problem, AffinePolicy(res.U))
    if feedback:
        with meter.phase(f"{prefix}feedback"):
            policy = AffinePolicy.from_trajectory(rom.dynamics, rom.cost, res.X, res.U)
            out["fom_cost_feedback"], out["max_abs_x_feedback"] = fom_rollout(
                problem, policy, observe=rom.system.restrict)
    return out


def method_entry(cfg: DictConfig, problem, method: str, meter: PhaseMeter) -> dict:
    """Balance, reduce, solve the ROM and verify its control on the FOM, phase by phase."""
    order = int(cfg.rom.order)
    with meter.phase(f"{method}/balance"):
        proj = ti.problems.balance(problem, method, order)
    with meter.phase(f"{method}/reduce"):
        rom = ti.problems.reduce(problem, proj)
    with meter.phase(f"{method}/rom_ilqr"):
        res = solve(rom, cfg)
    entry = reduction_summary(proj, order)
    del proj
    entry.update(order=order, rom_cost=finite(res.cost), rom_iterations=int(res.iterations),
                 rom_status=res.statuses()[0].name.lower())
    entry.update(deploy(problem, rom, res, feedback=cfg.large_scale.feedback, meter=meter,
                        prefix=f"{method}/"))
    log.info("%s r=%d: ranks %s, iterations %s; ROM cost %.4g (%d it); FOM cost open loop "
             "%.4g, feedback %s", method, order, entry["ranks"], entry["iterations"],
             entry["rom_cost"], entry["rom_iterations"], entry["fom_cost_open_loop"],
             entry.get("fom_cost_feedback", "-"))
    return entry


def uncontrolled(problem, meter: PhaseMeter) -> dict:
    """The FOM under u = 0: its cost and max |x|."""
    with meter.phase("uncontrolled"):
        cost, peak = fom_rollout(problem, AffinePolicy(problem.zero_controls()))
    return {"uncontrolled_cost": cost, "uncontrolled_max_abs_x": peak}


def fom_reference(cfg: DictConfig, problem, meter: PhaseMeter) -> dict:
    """iLQR on the FOM itself from zero controls (the reference cost of small meshes)."""
    with meter.phase("fom_ilqr"):
        res = make_solver(problem, cfg.solver).solve(problem.x0, problem.zero_controls())
    return {"cost": finite(res.cost), "iterations": int(res.iterations),
            "status": res.statuses()[0].name.lower(), "max_abs_x": max_abs(res.X)}


def metrics_of(results: dict, methods: list[str]) -> dict[str, float]:
    """The finite FOM costs, for TensorBoard's hparams."""
    metrics = {"uncontrolled_cost": results["uncontrolled_cost"]}
    for m in methods:
        for key in ("fom_cost_open_loop", "fom_cost_feedback"):
            metrics[f"{m}_{key}"] = results[m].get(key, math.nan)
    return {k: v for k, v in metrics.items() if math.isfinite(v)}


def run(cfg: DictConfig, out_dir) -> dict:
    """One mesh size n = system.n: every phase, measured; writes results.json (see above)."""
    dtype = setup(cfg)
    out = Outputs(cfg, out_dir)
    methods = methods_of(cfg)
    results: dict = {"status": "running", "n": int(cfg.system.n),
                     "horizon": int(cfg.system.horizon), "dt": float(cfg.system.dt),
                     "order": int(cfg.rom.order), "methods": methods,
                     "warmup_s": warm_up(cfg, dtype, methods), "environment": environment(cfg)}

    def checkpoint() -> None:  # a job stopped mid-way leaves the phases it finished
        save_results(out.dir, dict(results, phases=meter.phases,
                                   process_peak_rss_gb=peak_rss_gb()))

    meter = PhaseMeter(cfg.large_scale.sample_ms, on_phase=checkpoint)
    with meter.phase("build"):
        problem = build_problem(cfg.system, dtype)
    n = problem.dynamics.state_dim
    results.update(n=n, horizon=problem.horizon, dt=problem.dt)
    log.info("large scale: n = %d, N = %d, dt = %g", n, problem.horizon, problem.dt)
    results.update(uncontrolled(problem, meter))
    for method in methods:
        results[method] = method_entry(cfg, problem, method, meter)
    if cfg.large_scale.fom_ilqr and n <= cfg.large_scale.fom_max_n:
        results["fom_ilqr"] = fom_reference(cfg, problem, meter)
    results.update(status="complete", phases=meter.phases, process_peak_rss_gb=peak_rss_gb())
    out.finish(results, metrics_of(results, methods))
    return results

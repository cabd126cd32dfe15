"""The measurements of the scaling study, one path of one point per process (the child).

``runner.run_path(kind, cfg, job_dir)`` starts

    python -m torch_ilqr.experiment.scaling.measure SPEC.json SNAPSHOT.json

in a fresh process.  The child measures one path (``fom``, ``bt`` or ``lqgbt``) and rewrites
SNAPSHOT.json after every phase (and every FOM iteration), so a path that is stopped or killed
still leaves what it measured.

Times are ``time.perf_counter`` wall seconds in the child; "initial" is the solver's input
handling plus the rollout of the initial guess, "iteration i" the wall time between the
solver's logger calls i-1 and i (linearize + backward pass + forward pass + cost).
"""

from __future__ import annotations

import json
import resource
import statistics
import sys
import time
from pathlib import Path

import torch
from omegaconf import DictConfig, OmegaConf

from torch_ilqr.experiment.app import setup
from torch_ilqr.experiment.builders import build_problem, make_solver, projection

KINDS = ("fom", "bt", "lqgbt")
# the functions whose cumulative time splits a profiled FOM solve into its phases
PROFILED = {
    "linearize": ("dynamics.py", "linearize"),
    "backward_pass": ("lqr.py", "_backward"),
    "forward_pass": ("solver.py", "_forward"),
    "initial_rollout": ("dynamics.py", "rollout"),
    "riccati_step": ("lqr.py", "augmented_riccati_step"),
    "implicit_step": ("dynamics.py", "_implicit_step"),
    "quadratic_jacobian": ("quadratic.py", "jacobian"),
    "linalg_solve": ("~", "<built-in method torch._C._linalg.linalg_solve>"),
}


def peak_rss_gb() -> float:
    """This process's peak resident set size so far, GB (Linux reports ru_maxrss in KiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024 / 1e9


def median(values) -> float | None:
    values = [float(v) for v in values]
    return statistics.median(values) if values else None


class Snapshot:
    """A dict rewritten atomically to ``path`` (with the peak RSS) on every ``update``."""

    def __init__(self, path: Path, **initial):
        self.path = Path(path)
        self.data = dict(initial)
        self.update()

    def update(self, **values) -> None:
        self.data.update(values, peak_rss_gb=peak_rss_gb())
        tmp = self.path.with_suffix(".tmp")
        tmp.write_text(json.dumps(self.data, indent=1))
        tmp.replace(self.path)


class IterationClock:
    """Solver logger: the wall time of the initial guess (it = 0) and of every iteration.

    ``arm()`` right before ``solve``.  ``intervals[0]`` is the wall time from ``arm`` to the
    solver's first logger call (input handling + initial rollout), ``intervals[i]`` the time
    between calls i-1 and i; ``cpu_intervals`` the same in this process's CPU time (with one
    thread, what the wall time would be on an idle core).  ``costs`` holds member 0's cost and
    ``active`` the number of members still iterating, per call.  ``on_tick(clock)`` runs after
    each call, outside the intervals (the next one starts when it returns).
    """

    def __init__(self, on_tick=None):
        self.on_tick = on_tick
        self.arm()

    def arm(self) -> None:
        self._last, self._last_cpu = time.perf_counter(), time.process_time()
        self.intervals: list[float] = []
        self.cpu_intervals: list[float] = []
        self.costs: list[float] = []
        self.active: list[int] = []

    def on_iteration(self, iteration: int, cost: torch.Tensor, info) -> None:
        self.intervals.append(time.perf_counter() - self._last)
        self.cpu_intervals.append(time.process_time() - self._last_cpu)
        self.costs.append(float(cost.reshape(-1)[0]))
        self.active.append(int(info.get("active", cost.numel())))
        if self.on_tick is not None:
            self.on_tick(self)
        self._last, self._last_cpu = time.perf_counter(), time.process_time()

    def on_finish(self, result) -> None:
        pass

    @property
    def initial_s(self) -> float | None:
        return self.intervals[0] if self.intervals else None

    @property
    def iteration_s(self) -> list[float]:
        return self.intervals[1:]

    def summary(self) -> dict:
        its, cpu = self.iteration_s, self.cpu_intervals[1:]
        return {"initial_s": self.initial_s, "iteration_s": its, "per_iteration_s": median(its),
                "iteration_cpu_s": cpu, "per_iteration_cpu_s": median(cpu),
                "iterations_done": len(its), "cost_trace": self.costs,
                "active_trace": self.active}


# -- the child ------------------------------------------------------------------------------
def timed_cpu(fn, *args, **kwargs):
    """(fn(*args, **kwargs), wall seconds, CPU seconds of this process)."""
    start, cpu = time.perf_counter(), time.process_time()
    out = fn(*args, **kwargs)
    return out, time.perf_counter() - start, time.process_time() - cpu


def _build(cfg: DictConfig, snap: Snapshot, method: str | None = None):
    """Seed and set threads, warm up, then assemble the full model (timed as ``build_s``).

    The warm-up (a 2-iteration solve of an n = 8, N = 4 model, and its reduction for a ROM
    path) takes the process's one-off costs (library loading, first-call initialization,
    about a second) out of every timed phase.
    """
    dtype = setup(cfg)
    start = time.perf_counter()
    tiny = build_problem(OmegaConf.merge(cfg.system, {"n": 8, "horizon": 4}), dtype)
    make_solver(tiny, cfg.solver, max_iter=2, progress=False).solve(tiny.x0, tiny.zero_controls())
    if method is not None:
        projection(tiny, method, 2)
    snap.update(warmup_s=time.perf_counter() - start, baseline_rss_gb=peak_rss_gb())
    problem, seconds, cpu = timed_cpu(build_problem, cfg.system, dtype)
    snap.update(build_s=seconds, build_cpu_s=cpu)
    return problem


def _profile_stats(profiler, total: float) -> dict:
    import pstats

    stats = pstats.Stats(profiler).stats  # (file, line, name) -> (cc, nc, tottime, cumtime, _)
    phases = {}
    for label, (file, name) in PROFILED.items():
        cum = sum(v[3] for k, v in stats.items() if k[2] == name and k[0].endswith(file))
        calls = sum(v[1] for k, v in stats.items() if k[2] == name and k[0].endswith(file))
        phases[label] = {"cumtime_s": cum, "share": cum / total if total > 0 else None,
                         "calls": calls}
    top = sorted(stats.items(), key=lambda kv: kv[1][2], reverse=True)[:10]
    return {"total_s": total, "phases": phases,
            "top_tottime": [{"function": f"{Path(k[0]).name}:{k[1]}({k[2]})", "tottime_s": v[2],
                             "calls": v[1]} for k, v in top]}


def measure_fom(cfg: DictConfig, snap: Snapshot) -> None:
    """iLQR on the full model from zero controls, at most ``scaling.fom_max_iter`` iterations."""
    problem = _build(cfg, snap)
    max_iter = min(int(cfg.solver.max_iter), int(cfg.scaling.fom_max_iter))
    clock = IterationClock(on_tick=lambda c: snap.update(**c.summary()))
    solver = make_solver(problem, cfg.solver, clock, max_iter=max_iter, progress=False)
    profiler = None
    if cfg.scaling.profile:
        import cProfile

        profiler = cProfile.Profile()
        profiler.enable()
    clock.arm()
    res, _, cpu = timed_cpu(solver.solve, problem.x0, problem.zero_controls())
    if profiler is not None:
        profiler.disable()
    snap.update(
        **clock.summary(), solve_cpu_s=cpu, iterations=int(res.iterations),
        converged=bool(res.converged),
        solver_status=res.statuses()[0].name.lower(), cost=float(res.cost), fom_cost=float(
            res.cost), solve_s=res.wall_time, max_iter=max_iter, profiled=profiler is not None,
        cost_history=[float(v) for v in res.cost_history.reshape(-1)],
        profile=None if profiler is None else _profile_stats(profiler, res.wall_time),
    )


def batch_initial_states(x0: torch.Tensor, batch: int, spread: float, seed: int) -> torch.Tensor:
    """(B, n): x0_b = (1 + spread ξ_b) x0 with ξ_0 = 0 and ξ_b ~ U[-1, 1] (seeded)."""
    g = torch.Generator().manual_seed(seed)
    xi = 2.0 * torch.rand(batch, generator=g, dtype=x0.dtype) - 1.0
    xi[0] = 0.0
    return (1.0 + spread * xi)[:, None] * x0


def measure_rom(cfg: DictConfig, snap: Snapshot, method: str) -> None:
    """Reduction set-up (repeated), projection, iLQR on the batch of ROM initial states
    (repeated), then member 0..k-1's controls applied open loop to the full model."""
    import torch_ilqr as ti

    sc = cfg.scaling
    problem = _build(cfg, snap, method)
    setup_s, setup_cpu, proj = [], [], None
    for _ in range(int(sc.repeats)):
        (proj, seconds), _, cpu = timed_cpu(projection, problem, method, int(cfg.rom.order))
        setup_s.append(seconds)
        setup_cpu.append(cpu)
        snap.update(setup_repeats_s=setup_s, setup_s=median(setup_s), setup_cpu_s=median(
            setup_cpu))
    rom, project_s, cpu = timed_cpu(ti.problems.reduce, problem, proj)
    snap.update(project_s=project_s, project_cpu_s=cpu, order=int(proj.order))
    X0 = batch_initial_states(problem.x0, int(sc.batch), float(sc.batch_spread), int(cfg.seed))
    x0r = rom.system.restrict(X0)
    solve_s, solve_cpu, per_it, per_it_cpu = [], [], [], []
    res, clock = None, IterationClock()
    solver = make_solver(rom, cfg.solver, clock, progress=False)
    for _ in range(int(sc.repeats)):
        clock.arm()
        res, _, cpu = timed_cpu(solver.solve, x0r, rom.zero_controls())
        solve_s.append(res.wall_time)
        solve_cpu.append(cpu)
        per_it.append(median(clock.iteration_s))
        per_it_cpu.append(median(clock.cpu_intervals[1:]))
        snap.update(solve_repeats_s=solve_s, solve_s=median(solve_s),
                    solve_cpu_s=median(solve_cpu), per_iteration_repeats_s=per_it,
                    per_iteration_s=median(per_it), per_iteration_cpu_s=median(per_it_cpu))
    iters = res.iterations.reshape(-1).double()
    snap.update(
        initial_s=clock.initial_s, iteration_s=clock.iteration_s,
        iteration_cpu_s=clock.cpu_intervals[1:], cost_trace=clock.costs,
        active_trace=clock.active, iterations=int(iters[0]),
        iterations_max=int(iters.max()), iterations_median=float(iters.median()),
        converged=bool(res.converged.reshape(-1)[0]),
        converged_fraction=float(res.converged.reshape(-1).double().mean()),
        rom_cost=float(res.cost.reshape(-1)[0]), rom_cost_mean=float(res.cost.mean()),
        cost_history=[float(v) for v in res.cost_history[:, 0]],
        singular_values=[float(v) for v in proj.singular_values[:12]],
    )
    k = min(int(sc.fom_eval_members), int(sc.batch))
    if k > 0:
        U = res.U.reshape(-1, *res.U.shape[-2:])[:k]

        def evaluate():
            X = problem.dynamics.rollout(X0[:k], U)
            return problem.cost.evaluate(X, U)

        J, seconds, cpu = timed_cpu(evaluate)
        snap.update(fom_eval_s=seconds, fom_eval_cpu_s=cpu, fom_eval_members=k,
                    fom_cost=float(J[0]), fom_costs=[float(v) for v in J])


def child_main(spec_path: str, snapshot_path: str) -> int:
    spec = json.loads(Path(spec_path).read_text())
    cfg = OmegaConf.create(spec["cfg"])
    kind = spec["kind"]
    snap = Snapshot(Path(snapshot_path), kind=kind, phase_started=time.time())
    if kind == "fom":
        measure_fom(cfg, snap)
    else:
        measure_rom(cfg, snap, kind)
    snap.update(finished=True)
    return 0


if __name__ == "__main__":
    sys.exit(child_main(*sys.argv[1:3]))

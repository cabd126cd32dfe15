"""One benchmark case (solver × problem × batch), meant to run in a fresh subprocess.

``python -m benchmarks.worker SPEC.json OUT.json`` reads a case spec, solves it and writes a
JSON result (the final controls go to OUT.npz beside it).  ``run_case(spec)`` does the same in
the calling process.  Spec keys: solver, problem, batch, quick, repeats, long_seconds, device,
threads, profile, idle (only import the solver's libraries, for the memory baseline).

Timing: one warm-up solve capped at 2 iterations (excluded), then up to ``repeats`` timed
solves, stopping early once one took longer than ``long_seconds``; the median is reported.
The timed region is the solver's solve call for the whole batch from zero controls (model
building, the rescore and the checks are outside it).
"""

from __future__ import annotations

import json
import os
import resource
import statistics
import sys
import time

import numpy as np

THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


def thread_env(threads: int | None) -> dict[str, str]:
    """Environment variables that cap BLAS/OpenMP threads (empty for the libraries' defaults)."""
    return {} if threads is None else {v: str(threads) for v in THREAD_VARS}


def peak_rss_mib() -> float:
    """Peak resident set size of this process so far, MiB (Linux reports KiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _set_torch_threads(threads: int | None) -> None:
    if threads is not None and "torch" in sys.modules:
        sys.modules["torch"].set_num_threads(threads)


def _profile(runner, top: int = 10) -> str:
    """Top functions by self and cumulative time (cProfile) of one more solve, and the top torch
    ops by self CPU time (torch.profiler) of another, when the runner uses torch."""
    import cProfile
    import io
    import pstats

    prof = cProfile.Profile()
    prof.enable()
    runner.solve()
    prof.disable()
    text = ""
    for key, restrict, title in (("tottime", (), "cProfile, sorted by tottime"),
                                 ("cumulative", ("torch_ilqr/",), "cProfile, torch_ilqr's "
                                  "functions sorted by cumulative time (the solve's phases)")):
        buf = io.StringIO()
        pstats.Stats(prof, stream=buf).sort_stats(key).print_stats(*restrict, top)
        body = buf.getvalue()
        text += f"{title}:\n" + body[body.index("ncalls"):].strip() + "\n\n"
    if "torch" in sys.modules and getattr(runner, "torch", None) is not None:
        from torch.profiler import profile

        with profile() as tp:
            runner.solve()
        table = tp.key_averages().table(sort_by="self_cpu_time_total", row_limit=top)
        text += "torch.profiler, sorted by self CPU time:\n" + table
    return text


def run_case(spec: dict) -> dict:
    """Run one case; returns a JSON-able dict (with ``U`` as an ndarray unless idle)."""
    from benchmarks import problems
    from benchmarks.solvers import adapter

    try:
        module, options = adapter(spec["solver"])
    except ImportError as exc:
        return {"error": f"not installed ({exc})"}
    why = module.available()
    if why is not None:
        return {"error": why}
    _set_torch_threads(spec.get("threads"))
    if spec.get("idle"):
        return {"peak_rss_mib": peak_rss_mib()}
    problem = problems.get(spec["problem"], quick_run=spec.get("quick", False))
    x0 = problem.initial_states(spec["batch"])
    if spec["solver"].startswith("torch_ilqr"):
        options["device"] = spec.get("device", "cpu")
        if spec.get("memory_budget_gib") is not None:
            options["memory_budget"] = spec["memory_budget_gib"] * 2**30
    runner = module.make(problem, x0, options)
    _set_torch_threads(spec.get("threads"))
    runner.solve(max_iter=2)  # warm-up: first-call and allocator costs, excluded
    times, out = [], None
    for _ in range(max(1, spec.get("repeats", 1))):
        t0 = time.perf_counter()
        out = runner.solve()
        times.append(time.perf_counter() - t0)
        if times[-1] > spec.get("long_seconds", 30.0):
            break
    result = {
        "times": times, "time": statistics.median(times), "U": out.U,
        "iterations": np.asarray(out.iterations).tolist(), "status": out.status,
        "own_cost": None if out.own_cost is None else np.asarray(out.own_cost).tolist(),
        "own_zero_cost": np.asarray(runner.own_zero_cost()).tolist(),
        "settings": runner.settings(), "extra": out.extra, "peak_rss_mib": peak_rss_mib(),
    }
    if spec.get("profile"):
        result["profile"] = _profile(runner)
    return result


def main(argv: list[str]) -> None:
    spec_path, out_path = argv
    with open(spec_path) as f:
        spec = json.load(f)
    result = run_case(spec)
    U = result.pop("U", None)
    if U is not None:
        np.save(os.path.splitext(out_path)[0] + ".npy", U)
    with open(out_path, "w") as f:
        json.dump(result, f)


if __name__ == "__main__":
    main(sys.argv[1:])

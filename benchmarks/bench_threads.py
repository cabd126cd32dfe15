"""A solve beside a CPU-bound neighbour: default intra-op threads vs one thread.

Each cell runs in a fresh subprocess (so OMP_NUM_THREADS and torch's thread pool are as a user
would get them): ``default`` removes the thread variables from the environment (torch then uses
one thread per core), ``1`` sets them to 1 and calls ``torch.set_num_threads(1)``.  The
neighbour is another process multiplying 256 x 256 matrices in a busy loop with its own
library defaults (what a second Hydra job or any other program does to the cores).
Timing: one warm-up solve, then the median of ``--repeats`` solves.

    OMP_NUM_THREADS=1 python benchmarks/bench_threads.py            # the table
    python benchmarks/bench_threads.py --cases pendulum --repeats 3
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")
CASES = {  # name: (problem, batch, time_parallel)
    "pendulum": ("pendulum", 1, False),
    "pendulum_tp": ("pendulum", 1, True),
    "rom5_b4": ("rom5", 4, False),
    "rom5_b4_tp": ("rom5", 4, True),
    "pendulum_b1024": ("pendulum", 1024, False),
}
NEIGHBOUR = ("import numpy as np\n"
             "a = np.random.rand(256, 256)\n"
             "while True:\n"
             "    a = a @ a\n"
             "    a /= np.abs(a).max()\n")


def _problem(name: str, batch: int):
    import torch

    import torch_ilqr as ti

    if name == "pendulum":
        p = ti.problems.pendulum()
    else:
        fom = ti.problems.burgers(n=101)
        p = ti.problems.reduce(fom, ti.problems.balance(fom, order=5))
    g = torch.Generator().manual_seed(0)
    x0 = p.x0 if batch == 1 else p.x0 + 0.01 * torch.randn(batch, p.x0.shape[-1], generator=g)
    return p, x0


def worker(case: str, repeats: int, threads: str) -> dict:
    """Time one case in this process; returns {"time": median seconds, "threads": n}."""
    import torch

    import torch_ilqr as ti

    if threads != "default":
        torch.set_num_threads(int(threads))
    torch.set_default_dtype(torch.float64)
    name, batch, tp = CASES[case]
    p, x0 = _problem(name, batch)
    solver = ti.ILQR(p.dynamics, p.cost, tol=1e-10, line_search=True, time_parallel=tp)
    res = solver.solve(x0, p.zero_controls())  # warm-up
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        res = solver.solve(x0, p.zero_controls())
        times.append(time.perf_counter() - t)
    return {"time": statistics.median(times), "threads": torch.get_num_threads(),
            "status": sorted({s.name for s in res.statuses()})}


def _env(threads: str) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in THREAD_VARS}
    if threads != "default":
        env.update({v: threads for v in THREAD_VARS})
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [REPO, env.get("PYTHONPATH")]))
    return env


def measure(case: str, repeats: int, threads: str, neighbour: bool) -> dict:
    """One cell, in a subprocess, with a neighbour process running beside it when asked."""
    other = None
    if neighbour:
        other = subprocess.Popen([sys.executable, "-c", NEIGHBOUR], env=_env("default"),
                                 stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        time.sleep(0.5)
    try:
        out = subprocess.run([sys.executable, __file__, "--worker", case, "--repeats",
                              str(repeats), "--threads", threads], env=_env(threads), cwd=REPO,
                             capture_output=True, text=True, check=False)
    finally:
        if other is not None:
            other.terminate()
            other.wait()
    if out.returncode != 0:
        return {"error": (out.stderr.strip().splitlines() or ["no output"])[-1]}
    return json.loads(out.stdout.strip().splitlines()[-1])


def _fmt(t: float) -> str:
    return f"{t * 1e3:.1f} ms" if t < 1 else f"{t:.2f} s"


def main(argv=None) -> list[dict]:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--cases", nargs="+", default=["pendulum", "pendulum_tp", "rom5_b4",
                                                   "rom5_b4_tp"], choices=sorted(CASES))
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--worker", help=argparse.SUPPRESS)
    ap.add_argument("--threads", default="default", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.worker:
        print(json.dumps(worker(args.worker, args.repeats, args.threads)))
        return []
    load = " ".join(f"{v:.2f}" for v in os.getloadavg())
    print(f"{os.cpu_count()} cores; load average at the start {load}\n")
    print("| case | threads | alone | beside a neighbour | slowdown | status |")
    print("|---|---|---|---|---|---|")
    rows = []
    for case in args.cases:
        for threads in ("default", "1"):
            alone = measure(case, args.repeats, threads, False)
            busy = measure(case, args.repeats, threads, True)
            if "error" in alone or "error" in busy:
                print(f"| {case} | {threads} | {alone.get('error', '')} | "
                      f"{busy.get('error', '')} | | |")
                continue
            rows.append({"case": case, "threads": alone["threads"], "alone": alone["time"],
                         "busy": busy["time"]})
            print(f"| {case} | {threads} ({alone['threads']}) | {_fmt(alone['time'])} | "
                  f"{_fmt(busy['time'])} | {busy['time'] / alone['time']:.1f}x | "
                  f"{','.join(alone['status'])} |", flush=True)
    print(f"\nload average at the end {' '.join(f'{v:.2f}' for v in os.getloadavg())}")
    return rows


if __name__ == "__main__":
    main()

"""torch_ilqr against mpc.pytorch and crocoddyl on the same problems, re-scored by one rollout.

Run from the repository root, in the benchmark environment (benchmarks/README.md):

    python -m benchmarks.bench_solvers --markdown results.md

Each (solver × problem × batch) case runs in a fresh subprocess (``benchmarks.worker``); its
final controls are re-scored by ``benchmarks.rescore`` (shared NumPy explicit-Euler rollout),
and its peak memory is the subprocess's peak RSS minus that of an import-only subprocess of the
same solver.  Peers that cannot be imported give "not installed" rows.  Problems:
``benchmarks.problems``; solver settings: ``benchmarks.solvers``.
"""

from __future__ import annotations

import argparse
import collections
import json
import math
import os
import subprocess
import sys
import tempfile

import numpy as np

from benchmarks import problems, report, rescore, worker
from benchmarks.solvers import SOLVERS

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
DEFAULT_CASES = (("pendulum", 1), ("pendulum", 1024), ("burgers5", 1), ("burgers5", 1024),
                 ("burgers101", 1))
QUICK_CASES = (("pendulum", 1), ("pendulum", 4), ("burgers5", 1), ("burgers5", 4),
               ("burgers101", 1))
SLOW = {"mpc.pytorch": 64, "crocoddyl": 64}  # --skip-slow: the largest batch still run
J0_TOLERANCE = 1e-10


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--device", default="cpu", help="torch_ilqr's device (cpu, cuda)")
    p.add_argument("--memory-budget", type=float, default=None, metavar="GIB",
                   help="torch_ilqr's ILQR(memory_budget=...) in GiB: chunked batch solves")
    p.add_argument("--problems", nargs="+", choices=sorted(problems.PROBLEMS))
    p.add_argument("--batches", nargs="+", type=int,
                   help="batch sizes for every chosen problem (default: the issue's cases)")
    p.add_argument("--solvers", nargs="+", default=list(SOLVERS), choices=list(SOLVERS))
    p.add_argument("--repeats", type=int, default=3, help="timed runs per case (median)")
    p.add_argument("--long-seconds", type=float, default=30.0,
                   help="no further repeats after a timed run longer than this")
    p.add_argument("--threads", type=int, default=1,
                   help="BLAS/OpenMP/torch threads per solver process (0: library default)")
    p.add_argument("--quick", action="store_true", help="N <= 20, batches 1 and 4 (smoke test)")
    p.add_argument("--skip-slow", action="store_true",
                   help="skip mpc.pytorch and crocoddyl above batch 64 and mpc.pytorch on "
                        "burgers101 (minutes each)")
    p.add_argument("--profile", action="store_true", help="profile torch_ilqr on each case")
    p.add_argument("--in-process", action="store_true",
                   help="run cases in this process (no memory column; for tests)")
    p.add_argument("--markdown", help="also write the report to this file")
    return p.parse_args(argv)


def cases(args) -> list[tuple[str, int]]:
    base = QUICK_CASES if args.quick else DEFAULT_CASES
    if args.problems:
        base = [c for c in base if c[0] in args.problems]
        names = list(dict.fromkeys(c[0] for c in base)) or args.problems
    else:
        names = list(dict.fromkeys(c[0] for c in base))
    if args.batches:
        return [(name, b) for name in names for b in args.batches]
    return list(base)


def skipped(solver: str, problem: str, batch: int, args) -> str | None:
    if not args.skip_slow:
        return None
    if solver in SLOW and batch > SLOW[solver]:
        return f"skipped (--skip-slow: batch > {SLOW[solver]})"
    if solver == "mpc.pytorch" and problem == "burgers101":
        return "skipped (--skip-slow: n = 101)"
    return None


def _subprocess(spec: dict, tmp: str, threads: int | None) -> dict:
    """Run ``benchmarks.worker`` on spec in a fresh interpreter; its JSON result (+ U)."""
    spec_path, out_path = os.path.join(tmp, "spec.json"), os.path.join(tmp, "out.json")
    with open(spec_path, "w") as f:
        json.dump(spec, f)
    env = dict(os.environ, **worker.thread_env(threads))
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [REPO, env.get("PYTHONPATH")]))
    proc = subprocess.run([sys.executable, "-m", "benchmarks.worker", spec_path, out_path],
                          cwd=REPO, env=env, capture_output=True, text=True, check=False)
    if proc.returncode != 0 or not os.path.exists(out_path):
        tail = (proc.stderr.strip().splitlines() or ["no output"])[-1]
        return {"error": f"worker failed (exit {proc.returncode}): {tail}"}
    with open(out_path) as f:
        result = json.load(f)
    U_path = os.path.splitext(out_path)[0] + ".npy"
    if os.path.exists(U_path):
        result["U"] = np.load(U_path)
        os.remove(U_path)
    os.remove(out_path)
    return result


class Runner:
    """Runs cases in subprocesses (or in this process) and caches idle memory baselines."""

    def __init__(self, args, tmp: str):
        self.args, self.tmp = args, tmp
        self.threads = args.threads or None
        self.baselines: dict[str, float] = {}

    def run(self, spec: dict) -> dict:
        spec = dict(spec, threads=self.threads)
        if self.args.in_process:
            result = worker.run_case(spec)
            result["memory_mib"] = math.nan
            return result
        result = _subprocess(spec, self.tmp, self.threads)
        if "error" not in result:
            result["memory_mib"] = result["peak_rss_mib"] - self.baseline(spec)
        return result

    def baseline(self, spec: dict) -> float:
        solver = spec["solver"]
        if solver not in self.baselines:
            idle = _subprocess(dict(spec, idle=True), self.tmp, self.threads)
            self.baselines[solver] = idle.get("peak_rss_mib", math.nan)
        return self.baselines[solver]


def _status_note(status: list[str]) -> str:
    counts = collections.Counter(status)
    if len(counts) == 1:
        word = next(iter(counts))
        return word if len(status) == 1 else f"{word} (all {len(status)})"
    return ", ".join(f"{w} {c}" for w, c in counts.most_common())


def make_row(problem: problems.Problem, name: str, batch: int, solver: str, result: dict) -> dict:
    """A table row from a worker result: re-score U, check the solver's own cost model."""
    row = {"problem": name, "batch": batch, "solver": solver}
    if "error" in result:
        row["notes"] = result["error"]
        return row
    x0 = problem.initial_states(batch)
    J = rescore.rescore(problem, x0, result["U"])
    J0 = rescore.rescore(problem, x0, problem.zero_controls(batch))
    check = float(np.max(np.abs(np.asarray(result["own_zero_cost"]) - J0) / np.abs(J0)))
    notes = [_status_note(result["status"])]
    notes.append(f"own J(U=0) vs rescore {check:.0e}" + (" MODEL MISMATCH" if check >
                                                         J0_TOLERANCE else ""))
    if result.get("own_cost") is not None:
        own = float(np.max(np.abs(np.asarray(result["own_cost"]) - J) / np.abs(J)))
        if own > J0_TOLERANCE:
            notes.append(f"own final J differs from rescore by {own:.0e}")
    n = len(result["times"])
    notes.append(f"median of {n} runs" if n > 1 else "1 timed run")
    for key, value in result.get("extra", {}).items():
        notes.append(f"{key} {value:.1f}")
    row.update(J=J, iterations=np.asarray(result["iterations"]), time=result["time"],
               memory_mib=result.get("memory_mib"), settings=result["settings"],
               profile=result.get("profile"))
    row["notes"] = "; ".join(notes)
    return row


def _flag_gaps(rows: list[dict], tol: float = 1e-8) -> None:
    for r in rows:
        if r.get("gap", 0.0) > tol:
            r["notes"] += f"; NOT the best optimum (gap > {tol:g})"


def render(rows: list[dict], header: list[str]) -> str:
    """Machine lines, the table, each solver's settings and any profiles, as markdown."""
    settings = {r["solver"]: r["settings"] for r in rows if "settings" in r}
    load = " ".join(f"{v:.2f}" for v in os.getloadavg())
    parts = ["Machine:", *header, f"- load average at the end: {load}", "",
             report.table(rows), "", "Solver settings:", *report.settings_lines(settings)]
    profiled = [r for r in rows if r.get("profile")]
    if profiled:
        parts += ["", "## Profile"]
        for r in profiled:
            parts += ["", f"### {r['solver']}, {r['problem']}, batch {r['batch']}", "",
                      "```", r["profile"].rstrip(), "```"]
    return "\n".join(parts) + "\n"


def main(argv=None) -> list[dict]:
    """Run the benchmark; prints (and optionally writes) the markdown report, returns rows."""
    args = parse_args(argv)
    header = report.machine_lines(args.threads or None)
    with tempfile.TemporaryDirectory(prefix="bench_solvers_") as tmp:
        rows = run_all(args, Runner(args, tmp))
    report.add_gaps(rows)
    _flag_gaps(rows)
    text = render(rows, header)
    print(text)
    if args.markdown:
        with open(args.markdown, "w") as f:
            f.write(text)
    return rows


def run_all(args, runner: Runner) -> list[dict]:
    """Rows of every selected (problem, batch, solver) case, in order."""
    rows = []
    for name, batch in cases(args):
        problem = problems.get(name, quick_run=args.quick)
        for solver in args.solvers:
            why = skipped(solver, name, batch, args)
            if why is not None:
                rows.append({"problem": name, "batch": batch, "solver": solver, "notes": why})
                continue
            spec = {"solver": solver, "problem": name, "batch": batch, "quick": args.quick,
                    "repeats": args.repeats, "long_seconds": args.long_seconds,
                    "device": args.device, "memory_budget_gib": args.memory_budget,
                    "profile": args.profile and solver.startswith("torch_ilqr")}
            rows.append(make_row(problem, name, batch, solver, runner.run(spec)))
            print(f"done: {name} batch {batch} {solver}: {rows[-1]['notes']}", file=sys.stderr,
                  flush=True)
    return rows


if __name__ == "__main__":
    main()

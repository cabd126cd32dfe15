"""Operator inference: torch_ilqr.reduction.operator_inference against PyPI ``opinf`` on the
same Burgers data (POD-projected FOM snapshots and their exact backward-Euler derivatives).

opinf is NOT a project dependency: install it into a venv of its own inside the repository
(ignored by .gitignore) and point --opinf-python at that venv's interpreter (default: the
interpreter running this script, which then needs opinf itself)

    python3 -m venv .venv-opinf && .venv-opinf/bin/pip install opinf
    python benchmarks/bench_opinf.py --opinf-python .venv-opinf/bin/python

Both solve min ||D Oᵀ - dX||² + ||Γ Oᵀ||², Γ = diag(λ_lin for A, B; λ_quad for G): ours by
``numpy.linalg.lstsq`` on the stacked system, opinf by its ``TikhonovSolver`` (scalar λ:
``L2Solver``). Printed per order r and λ: relative differences of A, B and of the fitted
right-hand sides over all samples (which compares G), the relative data misfit of each fit,
and the seconds of each fit (the opinf time excludes its interpreter start-up).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from omegaconf import OmegaConf

import torch_ilqr as ti
from torch_ilqr.experiment.config import RomComparisonJobConfig
from torch_ilqr.experiment.rom_families import training_data

OPINF_FIT = r"""
import json, sys, time
import numpy as np
import opinf
data = np.load(sys.argv[1])
out = {}
for key in data.files:
    if not key.startswith("S_"):
        continue
    tag = key[2:]
    S, D, U = data["S_" + tag], data["D_" + tag], data["U_" + tag]
    lin, quad = data["lam_" + tag]
    r, m = S.shape[1], U.shape[1]
    if lin == quad:
        solver = opinf.lstsq.L2Solver(regularizer=float(lin))
    else:
        q = r * (r + 1) // 2
        diag = np.concatenate([np.full(r, lin), np.full(q, quad), np.full(m, lin)])
        solver = opinf.lstsq.TikhonovSolver(regularizer=np.diag(diag))
    start = time.perf_counter()
    model = opinf.models.ContinuousModel("AHB", solver=solver).fit(S.T, D.T, U.T)
    seconds = time.perf_counter() - start
    A, H, B = model.operators
    rhs = (A.apply(S.T) + H.apply(S.T) + B.apply(None, U.T)).T
    np.save(sys.argv[2] + "_" + tag + "_rhs.npy", rhs)
    out[tag] = {"A": A.entries.tolist(), "B": B.entries.tolist(), "seconds": seconds}
json.dump(out, open(sys.argv[2] + ".json", "w"))
"""


def burgers_samples(orders):
    cfg = OmegaConf.structured(RomComparisonJobConfig)
    problem = ti.problems.burgers()
    data = training_data(cfg, problem)
    proj = ti.reduction.pod_projection(data.X, max(orders), E=problem.system.M.numpy())
    S, D, U = ti.reduction.trajectory_samples(data.X, data.U, problem.dt)
    return {r: (S @ proj.truncate(r).W, D @ proj.truncate(r).W, U) for r in orders}


def rel(a, b) -> float:
    return float(np.linalg.norm(a - b) / max(np.linalg.norm(b), 1e-300))


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--opinf-python", default=sys.executable,
                    help="a Python with opinf installed (default: this interpreter)")
    ap.add_argument("--orders", default="2,5,10,15,20,25")
    args = ap.parse_args()
    orders = [int(r) for r in args.orders.split(",")]
    lams = [(1e-8, 1e-8), (1e-2, 1e-2), (1e-2, 1e2), (1.0, 1e4)]
    samples = burgers_samples(orders)
    ours, arrays = {}, {}
    for r, (S, D, U) in samples.items():
        for i, lam in enumerate(lams):
            tag = f"{r}_{i}"
            start = time.perf_counter()
            ops = ti.reduction.operator_inference(S, D, U, lam)
            ours[tag] = (ops, time.perf_counter() - start)
            arrays.update({f"S_{tag}": S, f"D_{tag}": D, f"U_{tag}": U,
                           f"lam_{tag}": np.array(lam)})
    with tempfile.TemporaryDirectory() as tmp:
        npz = Path(tmp) / "data.npz"
        np.savez(npz, **arrays)
        stem = str(Path(tmp) / "opinf")
        subprocess.run([args.opinf_python, "-c", OPINF_FIT, str(npz), stem], check=True)
        theirs = json.loads(Path(stem + ".json").read_text())
        rhs = {tag: np.load(f"{stem}_{tag}_rhs.npy") for tag in theirs}
    print(f"{len(samples[orders[0]][0])} samples (n = 101 Burgers, POD basis, E = M)")
    print("| r | (λ_lin, λ_quad) | A rel. diff | B rel. diff | rhs rel. diff | misfit ours "
          "| misfit opinf | ours s | opinf s |")
    print("|---|---|---|---|---|---|---|---|---|")
    for r, (S, D, U) in samples.items():
        for i, lam in enumerate(lams):
            tag = f"{r}_{i}"
            ops, sec = ours[tag]
            mine = ops.rhs(S, U)
            t = theirs[tag]
            print(f"| {r} | ({lam[0]:g}, {lam[1]:g}) | {rel(ops.A, np.array(t['A'])):.1e} | "
                  f"{rel(ops.B, np.array(t['B'])):.1e} | {rel(mine, rhs[tag]):.1e} | "
                  f"{rel(mine, D):.3g} | {rel(rhs[tag], D):.3g} | {sec:.3f} | "
                  f"{t['seconds']:.3f} |")


if __name__ == "__main__":
    main()

"""Figs. 4.7-4.9 and the cost table: iLQR on the r = 5 ROMs, controls applied to the FOM,
and iLQR on the FOM itself as the baseline.

python experiments/burgers_closed_loop.py      # results.json keys "bt", "lqgbt", "fom_ilqr"
python experiments/burgers_closed_loop.py -m rom.method=bt,lqgbt rom.order=1,3,5 seed=0,1
"""

from _burgers import closed_loop
from _common import Outputs, build_problem, main, setup


def run(cfg, out_dir):
    dtype = setup(cfg)
    out = Outputs(cfg, out_dir)
    results = closed_loop(cfg, out, build_problem(cfg.system, dtype))
    metrics = {f"{m}_{k}": results[m][k] for m in ("bt", "lqgbt") if m in results
               for k in ("rom_cost", "fom_cost", "iterations")}
    if "fom_ilqr" in results:
        metrics["fom_ilqr_cost"] = results["fom_ilqr"]["cost"]
    out.finish(results, metrics)
    return results


if __name__ == "__main__":
    main("burgers_closed_loop", run)

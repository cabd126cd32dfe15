"""The main job: every Burgers result of Sec. 4.3 in one run, plus the reproduction table.

python experiments/burgers.py                   # writes outputs/burgers/<date>/...
    results.json, reproduction.md, fig4_3a ... fig4_9 PNGs, tb/ (TensorBoard)
"""

import time

from _burgers import closed_loop, hankel_values, open_loop
from _common import Outputs, build_problem, log, main, setup
from _report import reproduction_table
from omegaconf import OmegaConf


def run(cfg, out_dir):
    start = time.perf_counter()
    dtype = setup(cfg)
    out = Outputs(cfg, out_dir)
    problem = build_problem(cfg.system, dtype)
    results = {"hsv": hankel_values(cfg, out, problem), "open_loop": open_loop(cfg, out, problem)}
    closed_cfg = OmegaConf.merge(cfg, {"rom": {"orders": []}})
    results["closed_loop"] = closed_loop(closed_cfg, out, problem)
    ablation = OmegaConf.merge(closed_cfg, {"solver": {"linearization": "thesis"},
                                            "closed_loop": {"fom_baseline": False}})
    results["thesis_linearization"] = closed_loop(ablation, out, problem,
                                                  tag="thesis_linearization")
    results["wall_time_s"] = time.perf_counter() - start
    table = reproduction_table(results)
    (out.dir / "reproduction.md").write_text(table)
    log.info("reproduction table (%s):\n%s", out.dir / "reproduction.md", table)
    cl = results["closed_loop"]
    out.finish(results, {"bt_fom_cost": cl["bt"]["fom_cost"],
                         "lqgbt_fom_cost": cl["lqgbt"]["fom_cost"],
                         "wall_time_s": results["wall_time_s"]})
    return results


if __name__ == "__main__":
    main("burgers", run)

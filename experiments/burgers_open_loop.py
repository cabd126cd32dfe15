"""Figs. 4.4-4.6: open-loop FOM vs BT / LQG-BT ROMs of orders 1, 3, ..., 25 (one batch each).

python experiments/burgers_open_loop.py        # results.json key "errors"
"""

from _burgers import open_loop
from _common import Outputs, build_problem, main, setup


def run(cfg, out_dir):
    dtype = setup(cfg)
    out = Outputs(cfg, out_dir)
    results = open_loop(cfg, out, build_problem(cfg.system, dtype))
    metrics = {f"{m}_error_r{r}": e for m, by in results["errors"].items() for r, e in by.items()
               if int(r) == cfg.open_loop.figure_order}
    out.finish(results, metrics)
    return results


if __name__ == "__main__":
    main("burgers_open_loop", run)

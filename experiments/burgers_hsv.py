"""Fig. 4.3: normalized singular values of BT and LQG-BT for Burgers.

python experiments/burgers_hsv.py
"""

from _burgers import hankel_values
from _common import Outputs, build_problem, main, setup


def run(cfg, out_dir):
    dtype = setup(cfg)
    out = Outputs(cfg, out_dir)
    results = hankel_values(cfg, out, build_problem(cfg.system, dtype))
    out.finish(results, {"bt_sigma2_over_sigma1": float(results["bt"]["normalized"][1])})
    return results


if __name__ == "__main__":
    main("burgers_hsv", run)
